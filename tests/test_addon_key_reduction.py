"""Key Reduction: few Bezier keys that Blender's own F-curve evaluation keeps within the tolerance
of the dense fill on every frame, every rotation channel within the angle and every joint (as
Blender poses the rig) within the distance; the user's keys stay exactly as they were."""
import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, model_file, synthetic_bvh, thin  # noqa: E402
from model.tools import bench_keys  # noqa: E402
from sar_addon.blender import fcurves, fill, keyreduce, strength  # noqa: E402
from sar_addon.blender.fcurves import channelbag, new_curve  # noqa: E402
from sar_addon.blender.rig import Rig  # noqa: E402
from sar_addon.core import jointbound, rotations as rot  # noqa: E402
from sar_addon.core.models import SlerpModel, load_model  # noqa: E402

KEYS = [1, 31, 61, 91, 121]
TOL = (0.5, 2.0)


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    d = tmp_path_factory.mktemp("kr")
    bvh = synthetic_bvh(d / "clip.bvh", n_frames=121)
    return d / "clip.bvh", load_model(model_file(d / "model.pt", bvh))


def key_state(obj):
    """{(path, index): {frame: (every stored property but the auto handles)}} of obj's keys."""
    out = {}
    for fc in channelbag(obj).fcurves:
        keys = {}
        for k in fc.keyframe_points:
            auto = {"AUTO", "AUTO_CLAMPED", "VECTOR"}
            keys[round(k.co[0])] = (tuple(k.co), k.interpolation, k.handle_left_type,
                                    k.handle_right_type, k.easing, k.type,
                                    None if k.handle_left_type in auto else tuple(k.handle_left),
                                    None if k.handle_right_type in auto else tuple(k.handle_right))
        out[fc.data_path, fc.array_index] = keys
    return out


def dense_and_reduced(path, model, keys, tol=TOL, **kwargs):
    """(dense {channel: (frames, values)}, the armature filled with Key Reduction, the result,
    the user's keys before, the dense fill's joints on the filled frames): one import, filled
    densely, put back, filled again reduced."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = import_bvh(path)
    thin(arm, keys)
    cbag = channelbag(arm)
    saved, user = fcurves.snapshot(cbag), key_state(arm)
    fill.fill_action(arm, model=model, **kwargs)
    filled = [f for f in range(keys[0], keys[-1] + 1) if f not in keys]
    dense = {}
    for fc in cbag.fcurves:
        co = curves_co(arm)[fc.data_path, fc.array_index]
        inside = np.isin(co[:, 0], filled)
        if inside.any():
            dense[fc.data_path, fc.array_index] = co[inside].T
    joints = bench_keys.joint_positions(arm, filled)
    fcurves.restore(cbag, saved)
    result = fill.fill_action(arm, model=model, tolerance=tol, **kwargs)
    return dense, arm, result, user, joints


def check(dense, arm, result, user, joints, keys, model, tol=TOL):
    """Every channel within its tolerance, every joint within the distance, the user's keys
    unchanged; returns (keys per channel and filled frame, the worst channel's error over its
    tolerance, each joint's distance from the dense fill (F, B) in metres)."""
    rig = Rig(arm, model)
    cbag = channelbag(arm)
    filled = keys[-1] - keys[0] + 1 - len(keys)
    n_keys, worst = 0, 0.0
    metres = rig.scale if model.offsets is not None else 1.0
    for (path, index), (frames, values) in dense.items():
        fc = cbag.fcurves.find(path, index=index)
        limit = keyreduce.channel_tolerance(path, *tol, metres)
        got = np.array([fc.evaluate(f) for f in frames])
        err = np.abs(got - values).max()
        assert err <= limit, f"{path}[{index}] off by {err:.3g} > {limit:.3g}"
        worst = max(worst, err / limit)
        n_keys += np.isin(curves_co(arm)[path, index][:, 0], frames).sum()
    assert n_keys == result.generated_keys and result.written == filled
    after = key_state(arm)
    for channel, keys_before in user.items():  # the user's keys, property by property
        assert {f: after[channel][f] for f in keys_before} == keys_before
    frames = [f for f in range(keys[0], keys[-1] + 1) if f not in keys]
    off = np.linalg.norm(bench_keys.joint_positions(arm, frames) - joints, axis=-1) * metres
    assert off.max() <= tol[1] / 1000 * (1 + 1e-4), f"a joint {off.max() * 1000:.3g} mm off"
    return n_keys / (len(dense) * filled), worst, off


def test_slerp_fill_is_few_keys_within_tolerance(clip):
    dense, arm, result, user, joints = dense_and_reduced(clip[0], SlerpModel(), KEYS)
    per_frame, worst, _ = check(dense, arm, result, user, joints, KEYS, SlerpModel())
    assert per_frame <= 0.25 and 0 < worst <= 1


def test_model_fill_with_context_is_few_keys_within_tolerance(clip):
    dense, arm, result, user, joints = dense_and_reduced(clip[0], clip[1], [1, 21, 26, 61, 121])
    per_frame, _, _ = check(dense, arm, result, user, joints, [1, 21, 26, 61, 121], clip[1])
    assert per_frame <= 0.25


@pytest.mark.parametrize("interp, handle", [("BEZIER", "AUTO_CLAMPED"), ("BEZIER", "VECTOR"),
                                            ("BEZIER", "FREE"), ("LINEAR", "AUTO"),
                                            ("CONSTANT", "AUTO"), ("ELASTIC", "AUTO_CLAMPED")])
def test_wiggly_curve_around_any_user_key(interp, handle):
    """A curve far from any Bezier piece, between user keys of every interpolation and handle
    type: Blender's evaluation stays within the tolerance and the user's keys do not move."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    action = bpy.data.actions.new("a")
    fc = new_curve(strength.new_channelbag(action), 'pose.bones["B"].rotation_euler', 0, "B")
    user = [(0, 0.3), (40, -0.2), (100, 0.5)]
    fc.keyframe_points.add(len(user))
    fc.keyframe_points.foreach_set("co", np.ravel(user).astype(np.float32))
    for k in fc.keyframe_points:
        k.interpolation, k.handle_left_type, k.handle_right_type = interp, handle, handle
    fc.keyframe_points[1].handle_right = (50.0, 0.4)
    fc.update()
    frames = np.array([f for f in range(0, 101) if f not in (0, 40, 100)])
    values = 0.3 * np.sin(frames / 7.0) + 0.1 * np.cos(frames / 2.3) + 0.002 * frames
    tol = math.radians(0.5)
    before = [(tuple(k.co), k.interpolation, k.handle_left_type) for k in fc.keyframe_points]
    free = tuple(fc.keyframe_points[1].handle_right)
    knots = keyreduce.reduce_curve(fc, frames, values, tol)
    err = np.abs(np.array([fc.evaluate(float(f)) for f in frames]) - values)
    assert err.max() <= tol
    assert len(knots) < len(frames) / 2  # a wiggle of 14 frames: a key in 2 to 3 frames
    kept = [(tuple(k.co), k.interpolation, k.handle_left_type) for k in fc.keyframe_points
            if round(k.co[0]) in (0, 40, 100)]
    assert kept == before
    if handle == "FREE":
        k = next(k for k in fc.keyframe_points if round(k.co[0]) == 40)
        assert tuple(k.handle_right) == free


def test_fitted_keys_are_editable_bezier():
    """Fitted keys are Bezier with aligned handles a third of the way to each neighbour."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    fc = new_curve(strength.new_channelbag(bpy.data.actions.new("a")), 'pose.bones["B"].location', 1, "B")
    fc.keyframe_points.add(2)
    fc.keyframe_points.foreach_set("co", np.array([0, 0, 60, 1], dtype=np.float32))
    fc.update()
    frames = np.arange(1, 60)
    values = np.sin(frames / 60 * 2 * np.pi) + frames / 60
    knots = keyreduce.reduce_curve(fc, frames, values, 0.001)
    ks = [k for k in fc.keyframe_points if round(k.co[0]) in knots]
    assert ks and all(k.interpolation == "BEZIER" and k.handle_left_type == "ALIGNED" for k in ks)
    xs = [k.co[0] for k in fc.keyframe_points]
    for i, k in enumerate(fc.keyframe_points):
        if k in ks:
            assert k.handle_left[0] == pytest.approx(k.co[0] - (xs[i] - xs[i - 1]) / 3, abs=1e-4)
            assert k.handle_right[0] == pytest.approx(k.co[0] + (xs[i + 1] - xs[i]) / 3, abs=1e-4)
            left = np.subtract(k.co, k.handle_left)
            right = np.subtract(k.handle_right, k.co)
            assert left[1] / left[0] == pytest.approx(right[1] / right[0], rel=1e-4, abs=1e-6)


def test_tolerance_per_channel():
    deg = math.radians(0.5)
    assert keyreduce.channel_tolerance('pose.bones["a"].rotation_euler', 0.5, 2, 0.01) == deg
    assert keyreduce.channel_tolerance('pose.bones["a"].rotation_quaternion', 0.5, 2, 0.01) == deg / 2
    assert keyreduce.channel_tolerance('pose.bones["a"].location', 0.5, 2, 0.01) == pytest.approx(0.2)


def test_batch_tolerance(clip, tmp_path, capsys):
    from sar_addon import batch
    from sar_addon.core.bvh import read_bvh
    path = clip[0]
    runs = {}
    for name, extra in (("dense", []), ("reduced", ["--tolerance", "1,15"])):
        for suffix in (".bvh", ".blend"):
            out = tmp_path / f"{name}{suffix}"
            assert batch.main([str(path), "--key-every", "30", "--model", clip[1].path, *extra,
                               "--output", str(out)]) == 0
            runs[name, suffix] = out
    dense, reduced = read_bvh(runs["dense", ".bvh"]), read_bvh(runs["reduced", ".bvh"])
    angle = np.degrees(rot.quat_angle(dense.rotations, reduced.rotations))
    assert 0 < angle.max() <= 3 * 1.0 + 1e-3  # each of three Euler channels within 1 degree
    hips = np.abs(dense.positions[:, 1] - reduced.positions[:, 1])
    assert 0 < hips.max() <= 1.5 + 1e-4  # centimetres: every joint within 15 mm, the hips too
    bpy.ops.wm.open_mainfile(filepath=str(runs["reduced", ".blend"]))
    co = curves_co(bpy.data.objects["clip"])
    filled = set(range(2, 121)) - {31, 61, 91}
    per = [np.isin(c[:, 0], list(filled)).sum() / len(filled) for c in co.values()]
    assert max(per) <= 0.25
    for bad, message in (("x", "must be DEGREES or DEGREES,MM"), ("0,2", "above 0 degrees"),
                         ("1,2,3", "must be DEGREES or DEGREES,MM")):
        assert batch.main([str(path), "--key-every", "30", "--method", "slerp", "--tolerance", bad,
                           "--output", str(tmp_path / "x.bvh")]) == 1
        assert message in capsys.readouterr().err
        assert not (tmp_path / "x.bvh").exists()


def test_held_out_walk_with_the_shipped_model(bandai_dir, tmp_path):
    """The issue's measure: a held-out walk, a key every 30 frames, the shipped model and the
    default tolerance: every joint within 1.5 cm of the dense fill and 0.3 cm on average (per
    channel at 0.5 degrees and 2 mm they landed up to 2.0 cm away, 0.68 cm on average), at
    most one key per 4 filled frames; a tighter distance keeps them closer with more keys."""
    import zipfile
    from pathlib import Path
    import sar_addon
    with zipfile.ZipFile(bandai_dir / "dataset-1" / "data.zip") as z:
        (tmp_path / "walk.bvh").write_bytes(z.read("data/dataset-1_walk_normal_001.bvh"))
    model = load_model(Path(sar_addon.__file__).parent / "sar_model.pt")
    keys = list(range(1, 152, 30))
    runs = {}
    for mm in (keyreduce.MILLIMETRES, 5.0):
        tol = keyreduce.DEGREES, mm
        dense, arm, result, user, joints = dense_and_reduced(tmp_path / "walk.bvh", model, keys,
                                                             tol=tol)
        runs[mm] = check(dense, arm, result, user, joints, keys, model, tol=tol)
    per_frame, worst, off = runs[keyreduce.MILLIMETRES]
    assert keyreduce.MILLIMETRES <= 15 and per_frame <= 0.25 and worst <= 1
    assert off.max() <= 0.015 and off.mean() <= 0.003
    tight, _, tight_off = runs[5.0]
    assert tight > per_frame and tight_off.max() <= 0.005 < off.max()


def test_bench_figures_on_the_demo_rig():
    """model.tools.bench_keys at the default on the bench's demo rig and the shipped model: the
    joints (read from Blender's own pose) within the bound and 0.3 cm on average, at most a key
    per 4 filled frames; per channel at 0.5 degrees and 2 mm they were 1.4 cm and 0.37 cm."""
    from sar_addon.core.models import DEFAULT_MODEL
    got = bench_keys.key_reduction(load_model(DEFAULT_MODEL), frames=150)
    assert got["max_cm"] <= keyreduce.MILLIMETRES / 10 and got["mean_cm"] <= 0.3
    assert 0 < got["keys_per_filled_frame"] <= 0.25 and got["seconds"] > 0


def test_the_joint_check_keys_what_the_first_tolerances_leave_too_far(clip, monkeypatch):
    """With first tolerances four times as loose, the bones' errors add up past the distance on
    some frames; the check by the rig's kinematics of Blender's curves brings every joint back
    within it, with more keys."""
    monkeypatch.setattr(jointbound, "SHARE", 4 * jointbound.SHARE)
    tol, keys = (keyreduce.DEGREES, keyreduce.MILLIMETRES), [1, 31, 61, 91, 121]
    checked = check(*dense_and_reduced(clip[0], clip[1], keys, tol=tol), keys, clip[1], tol=tol)
    monkeypatch.setattr(keyreduce.Reduction, "bound_joints", lambda self: iter(()))
    dense, arm, result, user, joints = dense_and_reduced(clip[0], clip[1], keys, tol=tol)
    with pytest.raises(AssertionError, match="a joint"):
        check(dense, arm, result, user, joints, keys, clip[1], tol=tol)
    first = result.generated_keys / (len(dense) * (keys[-1] - keys[0] + 1 - len(keys)))
    assert checked[0] > first and checked[2].max() <= tol[1] / 1000


def test_budget_and_culprits_on_a_straight_chain():
    """core.jointbound on four bones 10 cm apart along x: each bone's reach is the distance to
    the tip; the first tolerances share the bound by it; a tip 2 cm off is blamed on the bone
    whose error moves it most there, or on the location when that moves it more."""
    parents = [-1, 0, 1, 2]
    dense = np.array([[[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0]]])
    np.testing.assert_allclose(jointbound.reach(dense, parents), [0.3, 0.2, 0.1, 0.0])
    cap = math.radians(2)
    np.testing.assert_allclose(jointbound.first_radians([0.3, 0.2, 0.1, 0.0], 0.015, cap),
                               [jointbound.SHARE * 0.05, jointbound.SHARE * 0.075, cap, cap])
    got = dense.copy()
    got[0, 3, 1] = 0.02
    angles = np.array([[0.02, 0.0, 0.1, 0.0]])  # at the tip: bone 0 0.6 cm, bone 2 1 cm
    for shift, bone, location in ((0.0, 2, False), (0.011, 0, True)):
        f, b, loc = jointbound.culprits(dense, got, angles, np.array([shift]), parents, 0, 0.015)
        assert (f.tolist(), b.tolist(), loc.tolist()) == ([0], [bone], [location])
    turned = jointbound.rotation_angles(np.eye(3)[None], rot.axis_matrix(2, 0.3)[None])
    np.testing.assert_allclose(turned, [0.3])
