"""The packaged extension: Blender's own tool builds and validates it, and it installs and fills."""
import json
import os
import subprocess
import sys
import zipfile

import pytest

pytest.importorskip("bpy")  # build.py runs the extension tool bundled in the bpy wheel

import build  # noqa: E402
from addon_clip import model_file, synthetic_bvh  # noqa: E402

# Runs in a fresh Python with HOME in tmp_path, so the install lands in a throwaway user
# repository and this process's bpy is untouched. The repo is not on sys.path there: the
# extension has to work from its own files, with relative imports only.
INSTALL_AND_FILL = r'''
import importlib, importlib.util, json, pkgutil, sys
zip_path, bvh_path = sys.argv[1:]
import bpy
import addon_utils
bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                         enable_on_install=True)
name = "bl_ext.user_default.sar_inbetween"
pkg = sys.modules[name]
modules = [m.name for m in pkgutil.walk_packages(pkg.__path__, name + ".")]
for m in modules:
    importlib.import_module(m)
addon_utils.enable("io_anim_bvh", default_set=True)
bpy.ops.import_anim.bvh(filepath=bvh_path, rotate_mode="NATIVE", frame_start=1, use_fps_scale=False, update_scene_fps=True)
arm = bpy.context.object
curves = list(pkg.fill.channelbag(arm).fcurves)
for fc in curves:
    for i in reversed(range(len(fc.keyframe_points))):
        if round(fc.keyframe_points[i].co[0]) not in (1, 31, 61):
            fc.keyframe_points.remove(fc.keyframe_points[i], fast=True)
    fc.update()
kept = {f"{fc.data_path}[{fc.array_index}]": [list(k.co) for k in fc.keyframe_points] for fc in curves}
result = bpy.ops.anim.sar_fill()  # no model path: the model bundled in the extension
print(json.dumps({
    "enabled": name in bpy.context.preferences.addons,
    "result": sorted(result),
    "modules": modules,
    "outside": [m for m in sys.modules if m.split(".")[0] == "sar_addon"],
    "repo_importable": importlib.util.find_spec("sar_addon") is not None,
    "model": str(pkg.operators.DEFAULT_MODEL),
    "package_dir": pkg.__path__[0],
    "kept": kept,
    "keys": {f"{fc.data_path}[{fc.array_index}]": [list(k.co) for k in fc.keyframe_points]
             for fc in curves},
}))
'''


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    d = tmp_path_factory.mktemp("package")
    bvh = synthetic_bvh(d / "clip.bvh")
    model = model_file(d / "model.pt", bvh)
    return build.build_extension(d / "dist", model=model), model, d / "clip.bvh"


def test_zip_is_the_addon_package_with_the_model(built):
    zip_path, model, _ = built
    assert zip_path.name == f"sar_inbetween-{build.manifest_version()}.zip"
    with zipfile.ZipFile(zip_path) as z:
        names = set(z.namelist())
        assert z.read("sar_model.pt") == model.read_bytes()
    assert {"blender_manifest.toml", "__init__.py", "fill.py", "operators.py", "ui.py",
            "motion/rotations.py", "motion/bvh.py"} <= names
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]


def test_validate_rejects_a_zip_without_manifest(built, tmp_path):
    bad = tmp_path / "bad.zip"
    with zipfile.ZipFile(built[0]) as src, zipfile.ZipFile(bad, "w") as dst:
        for n in src.namelist():
            if n != "blender_manifest.toml":
                dst.writestr(n, src.read(n))
    done = subprocess.run([sys.executable, str(build.blender_ext()), "validate", str(bad)],
                          capture_output=True, text=True)
    assert done.returncode != 0 and "manifest" in (done.stdout + done.stderr).lower()


def test_missing_model_names_the_export_command(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nope\.pt is missing; create it with "
                                                r"`python3 build\.py export`"):
        build.build_extension(tmp_path, model=tmp_path / "nope.pt")


def test_installed_extension_fills_with_its_bundled_model(built, tmp_path):
    zip_path, _, bvh = built
    env = {k: v for k, v in os.environ.items()
           if k != "PYTHONPATH" and not k.startswith(("BLENDER_", "XDG_"))}
    env["HOME"] = str(tmp_path)
    done = subprocess.run([sys.executable, "-c", INSTALL_AND_FILL, str(zip_path), str(bvh)],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["enabled"] and out["result"] == ["FINISHED"]
    assert not out["outside"] and not out["repo_importable"]
    assert {"bl_ext.user_default.sar_inbetween.fill", "bl_ext.user_default.sar_inbetween.batch",
            "bl_ext.user_default.sar_inbetween.motion.rotations"} <= set(out["modules"])
    assert out["package_dir"].startswith(str(tmp_path))
    assert out["model"] == os.path.join(out["package_dir"], "sar_model.pt")
    rotations = [k for k in out["keys"] if ".rotation_" in k]
    assert len(rotations) == 22 * 3  # every bone's Euler channels
    for k, keys in out["keys"].items():
        if k in rotations or k.startswith('pose.bones["Hips"].location'):
            assert [f for f, _ in keys] == list(range(1, 62)), k
        assert [c for c in keys if c[0] in (1, 31, 61)] == out["kept"][k], k  # keys kept exactly
