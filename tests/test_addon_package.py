"""The packaged extension: Blender's own tool builds and validates it, and it installs and fills."""
import os
import subprocess
import sys
import tomllib
import zipfile

import numpy as np
import pytest

pytest.importorskip("bpy")  # build.py runs the extension tool bundled in the bpy wheel

import build  # noqa: E402
from addon_clip import model_file, slerp_reference, synthetic_bvh  # noqa: E402
from addon_install import install_and_fill  # noqa: E402
from sar_addon.core import rotations as rot  # noqa: E402


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    d = tmp_path_factory.mktemp("package")
    bvh = synthetic_bvh(d / "clip.bvh")
    model = model_file(d / "model.pt", bvh)
    return build.build_extension(d / "dist", model=model), model, d / "clip.bvh", bvh


def test_zip_is_the_addon_package_with_the_model(built):
    zip_path, model, *_ = built
    assert zip_path.name == f"sar_inbetween-{build.manifest_version()}.zip"
    with zipfile.ZipFile(zip_path) as z:
        names = set(z.namelist())
        assert z.read("sar_model.pt") == model.read_bytes()
        manifest = tomllib.loads(z.read("blender_manifest.toml").decode())
    assert "network" in manifest["permissions"]  # for the Install PyTorch button
    assert "wheels" not in manifest and "platforms" not in manifest
    assert not [n for n in names if n.endswith(".whl")]
    assert {"blender_manifest.toml", "__init__.py", "blender/fill.py", "ui/operators.py",
            "ui/panels.py", "core/rotations.py", "core/bvh.py"} <= names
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
    zip_path, _, bvh_path, bvh = built
    out = install_and_fill(sys.executable, zip_path, bvh_path, tmp_path)
    assert out["enabled"] and out["result"] == ["FINISHED"]
    assert not out["outside"] and not out["repo_importable"]
    assert {"bl_ext.user_default.sar_inbetween.blender.fill", "bl_ext.user_default.sar_inbetween.batch",
            "bl_ext.user_default.sar_inbetween.core.rotations"} <= set(out["modules"])
    assert out["package_dir"].startswith(str(tmp_path))
    assert out["model"] == os.path.join(out["package_dir"], "sar_model.pt")
    # torch is this Python's own: the small zip carries none, and keeps the Install button
    assert not out["bundled"] and not out["torch_file"].startswith(str(tmp_path))
    assert out["found"]["source"] == "from Blender's Python"
    assert out["found"]["folder"] == os.path.dirname(os.path.dirname(out["torch_file"]))
    rotations = [k for k in out["keys"] if ".rotation_" in k]
    assert len(rotations) == 22 * 3  # every bone's Euler channels
    for k, keys in out["keys"].items():
        if k in rotations or k.startswith('pose.bones["Hips"].location'):
            assert [f for f, _ in keys] == list(range(1, 62)), k
        assert [c for c in keys if c[0] in (1, 31, 61)] == out["kept"][k], k  # keys kept exactly
    rq, rr = slerp_reference(bvh.rotations, bvh.positions[:, 1] * 0.01, [0, 30, 60])
    assert rot.quat_angle(np.array(out["quats"]), rq).max() < 1e-4  # the untrained model is SLERP
    np.testing.assert_allclose(out["root"], rr, atol=1e-5)
