"""Foot Lock in the add-on: the fill's canonical poses are locked by the numpy module, written
through the rig's channels, in the operator (the scene's setting) and the batch command."""
import zipfile
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, thin  # noqa: E402
import sar_addon  # noqa: E402
from sar_addon import batch  # noqa: E402
from sar_addon.blender import fcurves, fill  # noqa: E402
from sar_addon.blender.fcurves import channelbag  # noqa: E402
from sar_addon.blender.rig import Rig  # noqa: E402
from sar_addon.core import footlock, rotations as rot  # noqa: E402
from sar_addon.core.mapping import CANONICAL  # noqa: E402
from sar_addon.core.models import load_model  # noqa: E402
from sar_addon.core.pipeline import skeleton_of  # noqa: E402
from sar_addon.core.skeleton import forward_kinematics  # noqa: E402

CLIP = "data/dataset-1_walk_normal_001.bvh"  # a held-out walk
KEYS = [1, 31, 61, 91]
TOES = [CANONICAL.index("Toes_L"), CANONICAL.index("Toes_R")]


@pytest.fixture(scope="module")
def walk(bandai_dir, tmp_path_factory):
    d = tmp_path_factory.mktemp("walk")
    with zipfile.ZipFile(bandai_dir / "dataset-1" / "data.zip") as z:
        (d / "walk.bvh").write_bytes(z.read(CLIP))
    # the shipped model: an untrained one is SLERP, whose feet glide through every step
    return d / "walk.bvh", load_model(Path(sar_addon.__file__).parent / "sar_model.pt")


def skating(model, quats, root, known):
    """The toes' sliding on the floor the keys stand on (the fill's keys are the capture's)."""
    from model.eval import metrics
    from model.tools.canonical import skeleton
    pos = forward_kinematics(quats, root, skeleton())[1][None]
    floor = metrics.capture_floor(pos, known[None], TOES)
    return metrics.floor_skating(pos, known[None], TOES, floor)


def test_fill_locks_feet_in_canonical_space(walk):
    path, model = walk
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = import_bvh(path)
    thin(arm, KEYS)
    cbag = channelbag(arm)
    saved, before = fcurves.snapshot(cbag), curves_co(arm)
    frames = np.arange(KEYS[0], KEYS[-1] + 1, dtype=np.float64)
    known = np.isin(frames, KEYS)
    fill.fill_action(arm, model=model)
    q0, r0 = Rig(arm, model).pose(frames)
    fcurves.restore(cbag, saved)
    fill.fill_action(arm, model=model, foot_lock=True)
    q1, r1 = Rig(arm, model).pose(frames)
    ref_q, ref_r = footlock.lock_feet(q0, r0, known, skeleton_of(model), 30)
    assert rot.quat_angle(q1, ref_q).max() < 1e-4  # what the numpy module gives, through the rig
    np.testing.assert_allclose(r1, ref_r, atol=1e-5)
    assert rot.quat_angle(q1, q0).max() > 0.05  # it did lock something
    assert skating(model, q1, r1, known) < skating(model, q0, r0, known)
    after = curves_co(arm)
    for key, co in before.items():  # the keys stay
        np.testing.assert_array_equal(after[key][np.isin(after[key][:, 0], co[:, 0])], co)


def test_operator_reads_foot_lock_from_the_scene(walk):
    path, model = walk
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sar_addon.register()
    try:
        arm = import_bvh(path)
        thin(arm, KEYS)
        s = bpy.context.scene.sar
        assert s.use_foot_lock  # on by default: it measures better (docs/RESULTS.md)
        s.model_path = model.path
        name, before = arm.name, curves_co(arm)
        bpy.ops.ed.undo_push(message="before")
        assert bpy.ops.anim.sar_fill('EXEC_DEFAULT', True) == {"FINISHED"}
        locked = curves_co(bpy.data.objects[name])
        bpy.ops.ed.undo()  # one undo takes the fill back
        undone = curves_co(bpy.data.objects[name])
        assert all(np.array_equal(undone[k], before[k]) for k in before)
        assert bpy.ops.anim.sar_fill(use_foot_lock=False) == {"FINISHED"}
        plain = curves_co(bpy.data.objects[name])
        leg = 'pose.bones["UpperLeg_L"].rotation_euler', 0
        spine = 'pose.bones["Spine"].rotation_euler', 0
        assert np.abs(locked[leg][:, 1] - plain[leg][:, 1]).max() > 1e-3
        np.testing.assert_array_equal(locked[spine], plain[spine])
    finally:
        sar_addon.unregister()


def test_batch_foot_lock(walk, tmp_path, capsys):
    from sar_addon.core.bvh import read_bvh
    path, model = walk
    outs = {}
    for flag in ("--foot-lock", "--no-foot-lock", None):  # None: the default, on with sar
        outs[flag] = tmp_path / f"{flag or 'default'}.bvh"
        assert batch.main([str(path), "--keys", ",".join(map(str, KEYS)), "--frames", "1:91",
                           "--model", model.path, *([flag] if flag else []),
                           "--output", str(outs[flag])]) == 0
    a, b, default = (read_bvh(outs[f]) for f in outs)
    np.testing.assert_array_equal(default.rotations, a.rotations)
    legs = [a.names.index(n) for leg in footlock.LEGS for n in leg[:3]]
    others = [j for j in range(len(a.names)) if j not in legs]
    assert rot.quat_angle(a.rotations[:, legs], b.rotations[:, legs]).max() > 0.05
    assert rot.quat_angle(a.rotations[:, others], b.rotations[:, others]).max() < 1e-6
    assert batch.main([str(path), "--method", "slerp", "--foot-lock", "--output",
                       str(tmp_path / "x.bvh")]) == 1
    assert "--foot-lock needs --method sar" in capsys.readouterr().err
    assert not (tmp_path / "x.bvh").exists()
    assert batch.main([str(path), "--method", "slerp", "--keys", "1,31", "--frames", "1:31",
                       "--output", str(tmp_path / "x.bvh")]) == 0  # off by default without sar
