"""Install an extension zip as a user would, in a fresh Python process, and fill a clip there.

The process gets HOME in a temporary folder, so the install lands in a throwaway user repository
and this process's bpy is untouched, and no way to the network: pip has no index and every proxy
is a closed port. The repo is not on its sys.path: the extension has to work from its own files.
"""
import json
import os
import subprocess

SCRIPT = r'''
import importlib, importlib.util, json, pkgutil, sys
import numpy as np
zip_path, bvh_path = sys.argv[1:]
torch_before = importlib.util.find_spec("torch") is not None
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
curves = list(pkg.blender.fcurves.channelbag(arm).fcurves)
for fc in curves:
    for i in reversed(range(len(fc.keyframe_points))):
        if round(fc.keyframe_points[i].co[0]) not in (1, 31, 61):
            fc.keyframe_points.remove(fc.keyframe_points[i], fast=True)
    fc.update()
kept = {f"{fc.data_path}[{fc.array_index}]": [list(k.co) for k in fc.keyframe_points] for fc in curves}
result = bpy.ops.anim.sar_fill()  # no model path: the model bundled in the extension
model = pkg.core.models.load_model(pkg.core.models.DEFAULT_MODEL)
quats, root = pkg.blender.rig.Rig(arm, model).pose(np.arange(1, 62, dtype=np.float64))
torch = sys.modules["torch"]
found = pkg.ui.preferences.torch_found()
print(json.dumps({
    "torch_before": torch_before,
    "enabled": name in bpy.context.preferences.addons,
    "result": sorted(result),
    "modules": modules,
    "outside": [m for m in sys.modules if m.split(".")[0] == "sar_addon"],
    "repo_importable": importlib.util.find_spec("sar_addon") is not None,
    "model": str(pkg.core.models.DEFAULT_MODEL),
    "package_dir": pkg.__path__[0],
    "wheels_site": bpy.utils.user_resource("EXTENSIONS", path=".local/lib/python3.11/site-packages"),
    "torch_file": torch.__file__,
    "torch_version": torch.__version__,
    "typing_extensions_file": sys.modules["typing_extensions"].__file__,
    "importable": {m: importlib.util.find_spec(m) is not None
                   for m in ("sympy", "mpmath", "networkx", "jinja2", "fsspec", "filelock")},
    "found": found._asdict() if found else None,
    "bundled": pkg.ui.preferences.bundled(),
    "install_button": bpy.ops.preferences.sar_install_torch.poll(),
    "status": pkg.ui.panels.status_lines(arm, ""),
    "kept": kept,
    "keys": {f"{fc.data_path}[{fc.array_index}]": [list(k.co) for k in fc.keyframe_points]
             for fc in curves},
    "quats": quats.tolist(),
    "root": root.tolist(),
}))
'''


def install_and_fill(python, zip_path, bvh_path, home):
    """Run SCRIPT in `python` with HOME=`home`; its findings as a dict."""
    env = {k: v for k, v in os.environ.items()
           if k != "PYTHONPATH" and not k.startswith(("BLENDER_", "XDG_", "PIP_"))
           and not k.lower().endswith("_proxy")}
    closed = "http://127.0.0.1:9"
    env.update(HOME=str(home), PIP_NO_INDEX="1", PIP_CONFIG_FILE=os.devnull,
               http_proxy=closed, https_proxy=closed, HTTP_PROXY=closed, HTTPS_PROXY=closed)
    done = subprocess.run([str(python), "-c", SCRIPT, str(zip_path), str(bvh_path)], cwd=home,
                          env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])
