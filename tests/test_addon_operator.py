import subprocess
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, model_file, slerp_reference, synthetic_bvh, thin  # noqa: E402
import sar_addon  # noqa: E402
from sar_addon import batch  # noqa: E402
from sar_addon.blender.rig import Rig  # noqa: E402
from sar_addon.core import models, rotations as rot  # noqa: E402
from sar_addon.core.bvh import read_bvh  # noqa: E402
from sar_addon.core.models import load_model  # noqa: E402
from sar_addon.ui import operators  # noqa: E402

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    d = tmp_path_factory.mktemp("op")
    bvh = synthetic_bvh(d / "clip.bvh")
    return d / "clip.bvh", bvh, model_file(d / "model.pt", bvh)


@pytest.fixture
def registered():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sar_addon.register()
    yield
    sar_addon.unregister()


def test_register_unregister_twice():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    for _ in range(2):
        sar_addon.register()
        assert hasattr(bpy.ops.anim, "sar_fill") and hasattr(bpy.types, "VIEW3D_PT_sar")
        s = bpy.context.scene.sar
        assert s.graph.lower() == models.DEFAULT_GRAPH == "pairs"
        assert {i[0].lower() for i in operators.GRAPH_ITEMS} == set(models.FILL_GRAPHS)
        sar_addon.unregister()
        assert not hasattr(bpy.types, "VIEW3D_PT_sar")


def test_init_imports_no_bpy():
    code = "import sys, sar_addon, sar_addon.core.mapping; assert 'bpy' not in sys.modules and 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True)


def test_operator_fills_with_the_model(clip, registered):
    path, bvh, model = clip
    arm = import_bvh(path)
    thin(arm, [1, 31, 61])
    before = curves_co(arm)
    assert bpy.ops.anim.sar_fill(model_path=str(model), graph="PIPELINE",
                                 use_foot_lock=False) == {"FINISHED"}
    rig = Rig(arm, load_model(model))
    q, r = rig.pose(np.arange(1, 62.0))
    rq, rr = slerp_reference(bvh.rotations, bvh.positions[:, 1] * 0.01, [0, 30, 60])
    assert rot.quat_angle(q, rq).max() < 1e-4
    np.testing.assert_allclose(r, rr, atol=1e-5)
    after = curves_co(arm)
    for key, co in before.items():
        np.testing.assert_array_equal(after[key][np.isin(after[key][:, 0], co[:, 0])], co)


def test_poll_needs_an_armature(registered):
    assert not bpy.ops.anim.sar_fill.poll()
    with pytest.raises(RuntimeError, match="Select an armature"):
        bpy.ops.anim.sar_fill()


@pytest.mark.parametrize("kwargs, message", [
    ({"model_path": "/nonexistent/m.pt"}, "does not exist"),
    ({"range": "CUSTOM", "frame_start": 200, "frame_end": 300}, "no keyed frame inside frames 200..300"),
    ({"range": "CUSTOM", "frame_start": 0, "frame_end": 2_000_000}, "more than the 100000 allowed"),
])
def test_operator_reports_errors_and_changes_nothing(clip, registered, kwargs, message):
    arm = import_bvh(clip[0])
    thin(arm, [1, 31, 61])
    before = curves_co(arm)
    kwargs.setdefault("model_path", str(clip[2]))
    with pytest.raises(RuntimeError, match=message):  # bpy raises an operator's ERROR report
        bpy.ops.anim.sar_fill(**kwargs)
    after = curves_co(arm)
    assert all(np.array_equal(after[k], before[k]) for k in before)


@pytest.mark.parametrize("method", ["sar", "slerp", "bezier"])
def test_batch_bvh_to_bvh(clip, tmp_path, method):
    path, bvh, model = clip
    out = tmp_path / "out.bvh"
    assert batch.main([str(path), "--key-every", "30", "--method", method, "--model", str(model),
                       "--output", str(out)]) == 0
    got = read_bvh(out)
    assert got.names == bvh.names and len(got.rotations) == 61
    keys = [0, 30, 60]
    src = bvh.rotations  # BVH out keeps the input's own axes (sar_addon.blender.bvh_out)
    assert rot.quat_angle(got.rotations[keys], src[keys]).max() < 1e-4  # kept keys
    rq, _ = slerp_reference(src, bvh.positions[:, 1], keys)
    err = rot.quat_angle(got.rotations, rq).max()
    assert err < 1e-3 if method != "bezier" else err > 1e-3


def test_batch_blend_output_and_errors(clip, tmp_path, capsys):
    out = tmp_path / "out.blend"
    assert batch.main([str(clip[0]), "--keys", "1,21,61", "--method", "slerp", "--output", str(out)]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    arm = bpy.data.objects["clip"]
    co = curves_co(arm)['pose.bones["Head"].rotation_euler', 0]
    assert co[:, 0].tolist() == list(range(1, 62))
    assert batch.main([str(clip[0]), "--keys", "1", "--method", "slerp", "--output", str(out)]) == 1
    assert "error: --keys '1' names one frame" in capsys.readouterr().err
    assert batch.main(["/nonexistent.bvh", "--output", str(out)]) == 1


def test_batch_cli_exit_codes(clip, tmp_path):
    out = tmp_path / "o.bvh"
    ok = subprocess.run([sys.executable, "-m", "sar_addon.batch", str(clip[0]), "--key-every", "30",
                         "--method", "slerp", "--output", str(out)], cwd=ROOT, capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    bad = subprocess.run([sys.executable, "sar_addon/batch.py", "--", str(clip[0]), "--frames", "5", "--method", "slerp",
                          "--output", str(out)], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 1 and "--frames '5' must be START:END" in bad.stderr
