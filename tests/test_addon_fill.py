import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, model_file, slerp_reference, synthetic_bvh, thin  # noqa: E402
from sar_addon.blender import fcurves, fill  # noqa: E402
from sar_addon.blender.fcurves import channelbag  # noqa: E402
from sar_addon.blender.rig import Rig  # noqa: E402
from sar_addon.core import rotations as rot, sequence  # noqa: E402
from sar_addon.core.errors import FillError  # noqa: E402
from sar_addon.core.frames import among  # noqa: E402
from sar_addon.core.models import SlerpModel, load_model  # noqa: E402

KEYS = [1, 31, 61]  # Blender frames; the clip's frame 0 is frame 1


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    d = tmp_path_factory.mktemp("clip")
    bvh = synthetic_bvh(d / "clip.bvh")
    return d / "clip.bvh", bvh, load_model(model_file(d / "model.pt", bvh))


@pytest.fixture
def arm(clip):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return import_bvh(clip[0])


def canonical(obj, model, frames):
    rig = Rig(obj, model)
    return rig.pose(np.asarray(frames, dtype=np.float64))


def test_import_maps_exactly_to_the_bvh(clip, arm):
    _, bvh, model = clip
    q, r = canonical(arm, model, np.arange(1, 62))
    assert rot.quat_angle(q, bvh.rotations).max() < 1e-5
    np.testing.assert_allclose(r, bvh.positions[:, 1] * 0.01, atol=1e-6)


def set_rotation_mode(obj, mode, keys):
    """Re-key every bone at `keys` in `mode`, with the same poses."""
    rig = Rig(obj, SlerpModel())
    quats, root = rig.pose(np.asarray(keys, dtype=np.float64))
    cbag = channelbag(obj)
    for fc in [fc for fc in cbag.fcurves if "rotation" in fc.data_path]:
        cbag.fcurves.remove(fc)
    for pb in obj.pose.bones:
        pb.rotation_mode = mode
    rig = Rig(obj, SlerpModel())
    new = rig.from_canonical(quats, root, [np.r_[1.0, 0, 0, 0, 0, 0, 0][:len(b.curves)] for b in rig.bones],
                             keys)
    for b, v in zip(rig.bones, new):
        for c, (path, i, _, _) in enumerate(b.curves):
            if "rotation" in path:
                fc = cbag.fcurves.new(path, index=i)
                fc.keyframe_points.add(len(keys))
                fc.keyframe_points.foreach_set("co", np.c_[keys, v[:, c]].ravel())
                fc.update()


@pytest.mark.parametrize("mode", ["QUATERNION", "AXIS_ANGLE", "XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_every_rotation_mode_fills_slerp(clip, arm, mode):
    _, bvh, model = clip
    thin(arm, KEYS)
    set_rotation_mode(arm, mode, KEYS)
    before = curves_co(arm)
    result = fill.fill_action(arm, model=SlerpModel())
    assert result.keys == KEYS and result.written == 58
    q, r = canonical(arm, model, np.arange(1, 62))
    rq, rr = slerp_reference(bvh.rotations, bvh.positions[:, 1] * 0.01, [0, 30, 60])
    assert rot.quat_angle(q, rq).max() < 1e-4
    np.testing.assert_allclose(r, rr, atol=1e-5)
    after = curves_co(arm)
    for key, co in before.items():  # the user's keys are untouched, bit for bit
        np.testing.assert_array_equal(after[key][np.isin(after[key][:, 0], co[:, 0])], co)
        written = "rotation" in key[0] or key[0] == 'pose.bones["Hips"].location'
        assert len(after[key]) == (61 if written else 3)  # other bones' locations are untouched
    if mode in ("QUATERNION", "AXIS_ANGLE"):
        return
    for key, co in after.items():  # Euler continuity: no jump of more than a few degrees per frame
        if "rotation_euler" in key[0]:
            assert np.abs(np.diff(co[:, 1])).max() < 0.2


def test_model_fills_windows_and_leaves_the_rest(clip, tmp_path):
    path, bvh, model = clip
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = import_bvh(path)
    keys = [1, 11, 21, 26, 41, 61]
    thin(arm, keys)
    before = curves_co(arm)
    shares = []
    result = fill.fill_action(arm, model=model, frame_range=(1, 41), step=2, graph="pipeline",
                              progress=shares.append)
    assert result.windows == 4 and result.keys == [1, 11, 21, 26, 41]
    # one model call per window length: the gaps of 5, 10 (twice) and 15 frames, then their
    # second windows, 16 frames (gaps 1..11 and 21..26) and 21 (11..21, 26..41): eight in all
    assert shares == pytest.approx([1 / 8, 3 / 8, 4 / 8, 6 / 8, 1.0])
    after = curves_co(arm)
    for key, co in before.items():
        frames = after[key][:, 0]
        np.testing.assert_array_equal(after[key][np.isin(frames, co[:, 0])], co)
        if "rotation" in key[0]:
            assert set(frames) - set(co[:, 0]) == {f for f in range(3, 41, 2) if f not in keys}
    q, r = canonical(arm, model, [3, 13, 29])
    rq, rr = slerp_reference(bvh.rotations, bvh.positions[:, 1] * 0.01, [0, 10, 20, 25, 40])
    assert rot.quat_angle(q, rq[[2, 12, 28]]).max() < 1e-4
    np.testing.assert_allclose(r, rr[[2, 12, 28]], atol=1e-5)


def test_keyframe_sets(clip, arm):
    rig = Rig(arm, clip[2])
    assert fill.key_frames(rig, keyframes="EVERY", key_every=25).tolist() == [1, 26, 51]
    assert fill.key_frames(rig, keyframes="MARKERS", markers=[5, 9, 90]).tolist() == [5, 9]
    thin(arm, KEYS)
    for fc in channelbag(arm).fcurves:
        for kp in fc.keyframe_points:
            kp.select_control_point = kp.co[0] != 31
    assert fill.key_frames(rig, keyframes="SELECTED").tolist() == [1, 61]
    assert fill.key_frames(rig, frame_range=(20, 70)).tolist() == [31, 61]


def test_undo_restores_the_action(clip, arm):
    thin(arm, KEYS)
    before = curves_co(arm)
    bpy.ops.ed.undo_push(message="before fill")
    fill.fill_action(arm, model=SlerpModel())
    bpy.ops.ed.undo_push(message="Fill with SAR")  # what the operator's UNDO flag does
    assert len(curves_co(arm)['pose.bones["Head"].rotation_euler', 0]) == 61
    name = arm.name
    bpy.ops.ed.undo()
    after = curves_co(bpy.data.objects[name])
    assert after.keys() == before.keys()
    for key in before:
        np.testing.assert_array_equal(after[key], before[key])


def set_key(obj, bone, frame, value, path="rotation_euler", index=0):
    fc = channelbag(obj).fcurves.find(f'pose.bones["{bone}"].{path}', index=index)
    fc.keyframe_points.insert(frame, value)


@pytest.mark.parametrize("prepare, kwargs, message", [
    (lambda a: thin(a, [1]), {}, r"only one keyed frame \(frame 1\) inside frames 1..1"),
    (lambda a: thin(a, KEYS), {"frame_range": (100, 200)}, "no keyed frame inside frames 100..200"),
    (lambda a: thin(a, KEYS), {"frame_range": (0, 1_000_000)}, "more than the 100000 allowed"),
    (lambda a: thin(a, [1, 2, 3]), {}, "consecutive frames; there is nothing between them"),
    (lambda a: (thin(a, KEYS), set_key(a, "Spine", 12.5, 0.1)), {}, "key at frame 12.5, between whole"),
    (lambda a: (thin(a, KEYS), set_key(a, "Head", 31, float("nan"))), {}, "bone 'Head' has a NaN .* frame 31"),
    (lambda a: thin(a, KEYS), {"graph": "spline"}, "graph must be one of pipeline"),
    (lambda a: thin(a, KEYS), {"step": 0}, "step must be at least 1"),
    (lambda a: thin(a, KEYS), {"keyframes": "EVERY", "key_every": 0}, "key_every must be at least 1"),
    (lambda a: setattr(a.animation_data, "action", None), {}, "has no action; key at least two"),
    (lambda a: setattr(a.data.bones["Spine"], "name", "Bone"), {}, r"core joint\(s\) Spine"),
])
def test_bad_input_changes_nothing(clip, arm, prepare, kwargs, message):
    prepare(arm)
    before = curves_co(arm) if arm.animation_data.action else None
    with pytest.raises(FillError, match=message):
        fill.fill_action(arm, model=clip[2], **kwargs)
    if before is not None:
        after = curves_co(arm)
        assert after.keys() == before.keys()
        for key in before:
            np.testing.assert_array_equal(after[key], before[key])


def test_linked_action_is_refused(clip, arm, tmp_path):
    lib = tmp_path / "lib.blend"
    bpy.data.libraries.write(str(lib), {arm.animation_data.action})
    with bpy.data.libraries.load(str(lib), link=True) as (src, dst):
        dst.actions = list(src.actions)
    linked = dst.actions[0]
    slot = arm.animation_data.action_slot
    arm.animation_data.action = linked
    if hasattr(arm.animation_data, "action_slot") and linked.slots:
        arm.animation_data.action_slot = linked.slots[0]
    del slot
    with pytest.raises(FillError, match="is linked from .*lib.blend; make it local"):
        fill.fill_action(arm, model=clip[2])


@pytest.mark.parametrize("content, message", [
    (None, "does not exist; set the model path"),
    (b"not a zip", "is not a TorchScript model"),
])
def test_bad_model_file(tmp_path, content, message):
    path = tmp_path / "m.pt"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(FillError, match=message):
        load_model(path)


def test_missing_torch(monkeypatch, tmp_path):
    import sys
    monkeypatch.setitem(sys.modules, "torch", None)
    with pytest.raises(FillError, match="PyTorch is not installed"):
        load_model(tmp_path / "m.pt")


@pytest.mark.parametrize("fps, keys", [(24, [1, 25, 49]), (60, [1, 31, 61])])
def test_other_frame_rates_run_on_the_model_grid_and_come_back_on_scene_frames(clip, arm, fps, keys):
    """Keys 24 (or 30) scene frames apart are 30 (or 15) model frames apart at 30 fps. The
    untrained model is SLERP on its grid; read back at the scene's frames through a cubic
    (sequence.resample) it is SLERP there too, but within one model frame of a key between two
    gaps, whose corner the cubic rounds (the speed carries through it)."""
    _, bvh, model = clip
    thin(arm, keys)
    bpy.context.scene.render.fps, bpy.context.scene.render.fps_base = fps, 1.0
    before = curves_co(arm)
    result = fill.fill_action(arm, model=model)
    assert result.keys == keys and result.written == keys[-1] - keys[0] - len(keys) + 1
    frames = [f for f in range(keys[0], keys[-1] + 1) if f not in keys]
    q, r = canonical(arm, model, frames)
    rq, rr = slerp_reference(bvh.rotations, bvh.positions[:, 1] * 0.01, [k - 1 for k in keys])
    step = 30.0 / fps  # model frames a scene frame
    corner = np.abs(np.array(frames) - keys[1]) * step < 1  # beside the middle key
    angle = rot.quat_angle(q, rq[[f - 1 for f in frames]]).max(-1)
    assert angle[~corner].max() < 1e-4 and (angle[corner] < 0.02).all()
    np.testing.assert_allclose(r[~corner], rr[[f - 1 for f in frames]][~corner], atol=1e-5)
    after = curves_co(arm)
    for key, co in before.items():  # the keys themselves are never rewritten
        np.testing.assert_array_equal(after[key][np.isin(after[key][:, 0], co[:, 0])], co)


def test_keys_closer_than_one_model_frame_are_refused(clip, arm):
    thin(arm, [1, 2, 31])
    bpy.context.scene.render.fps = 60  # frames 1 and 2 are half a model frame apart
    before = curves_co(arm)
    with pytest.raises(FillError, match="closer than one model frame"):
        fill.fill_action(arm, model=clip[2])
    assert all(np.array_equal(before[k], v) for k, v in curves_co(arm).items())


def test_context_frames_are_the_animation_beside_the_chosen_keys():
    keyed = np.r_[1, 31, 61, 91, 200]
    assert fill.context_frames(keyed, [31, 61], 1.0).tolist() == [1, 91]  # the keys beyond
    assert fill.context_frames(keyed, [61, 91], 1.0).tolist() == [31]  # 200: further than 30
    assert fill.context_frames(keyed, [1, 200], 1.0).tolist() == []
    dense = np.arange(1, 400)  # filled before, a key on every frame
    assert fill.context_frames(dense, [101, 131], 1.0).tolist() == [96, 97, 98, 99, 100,
                                                                     132, 133, 134, 135, 136]
    # at 120 fps, one per model frame, four scene frames apart, 5 model frames out
    got = fill.context_frames(dense, [101, 221], 0.25)
    assert got.tolist() == [81, 85, 89, 93, 97, 225, 229, 233, 237, 241]
    seen = np.union1d(got, [101, 221])
    assert len(set(sequence.model_grid(seen, 0.25))) == len(seen)
    assert fill.context_frames(np.r_[100, 101, 221], [101, 221], 0.25).tolist() == []


def test_a_range_fill_sees_the_keys_beside_it_and_writes_only_inside(tmp_path):
    """With a spline base (which reads the keys beyond each gap) the middle gap alone fills as
    it does in a fill of the whole action, and the keys outside it are left as they were."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bvh = synthetic_bvh(tmp_path / "long.bvh", n_frames=91)
    model = load_model(model_file(tmp_path / "spline.pt", bvh, base="spline"))
    keys = [1, 31, 61, 91]
    arm = import_bvh(tmp_path / "long.bvh")
    thin(arm, keys)
    fill.fill_action(arm, model=model)
    whole = canonical(arm, model, np.arange(32, 61))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = import_bvh(tmp_path / "long.bvh")
    thin(arm, keys)
    before = curves_co(arm)
    result = fill.fill_action(arm, model=model, frame_range=(31, 61))
    assert result.keys == [31, 61] and result.written == 29
    q, r = canonical(arm, model, np.arange(32, 61))
    assert rot.quat_angle(q, whole[0]).max() < 1e-4
    np.testing.assert_allclose(r, whole[1], atol=1e-5)
    # not SLERP between the two keys alone, which is what the gap gets without its neighbours
    rq, _ = slerp_reference(bvh.rotations, bvh.positions[:, 1] * 0.01, [30, 60])
    assert rot.quat_angle(q, rq[31:60]).max() > 1e-2
    for key, co in curves_co(arm).items():
        outside = (co[:, 0] < 31) | (co[:, 0] > 61)
        old = before[key]
        np.testing.assert_array_equal(co[outside], old[(old[:, 0] < 31) | (old[:, 0] > 61)])


@pytest.mark.parametrize("seed", range(6))
def test_frame_membership_is_numpys_isin(seed):
    """frames.among, the write path's faster np.isin for frame numbers."""
    rng = np.random.default_rng(seed)
    a = np.round(rng.uniform(-5, 60, size=rng.integers(0, 40))).astype(np.float32)
    b = rng.integers(-5, 60, size=rng.integers(0, 12))
    got = among(a, b)
    assert got.dtype == bool and np.array_equal(got, np.isin(a, b))
    assert np.array_equal(among(a, list(b)), np.isin(a, b))


def test_rests_read_at_once_are_each_bones_own(arm):
    from sar_addon.blender import rig as rigging
    from sar_addon.core.channels import rigid
    names = [b.name for b in arm.data.bones][::-1]
    each = np.stack([rigid(arm.data.bones[n].matrix_local) for n in names])
    assert np.array_equal(rigging.rigids(arm.data.bones, names), each)


def test_a_rig_opened_again_gets_the_same_fit_and_a_moved_one_a_new_one(clip, arm):
    from sar_addon.blender import rig as rigging
    model = clip[2]
    first = Rig(arm, model)
    first.align[:] = 0.0  # a caller's own copy: the kept fit must not change with it
    again = Rig(arm, model)
    rigging.FITTED.clear()
    fresh = Rig(arm, model)
    assert np.array_equal(again.align, fresh.align) and again.scale == fresh.scale
    assert np.abs(fresh.align).max() > 0.5
    bpy.ops.object.mode_set(mode="EDIT")
    arm.data.edit_bones["LowerLeg_L"].head.y -= 5.0
    bpy.ops.object.mode_set(mode="OBJECT")
    moved = Rig(arm, model)
    assert not np.array_equal(moved.align, fresh.align)


@pytest.mark.parametrize("seed", range(3))
def test_curve_values_at_frames_are_what_evaluate_gives(seed):
    """fcurves.values_at, which reads a key's own value on its frame instead of calling
    FCurve.evaluate there: the same number to the bit, for every interpolation, handle type and
    extrapolation, between keys, on a curve with a modifier and on one with two keys on a frame."""
    from sar_addon.blender.fcurves import values_at
    rng = np.random.default_rng(seed)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = bpy.data.objects.new("e", None)
    bpy.context.scene.collection.objects.link(obj)
    for j in range(3):
        obj.keyframe_insert("location", index=j, frame=1)
    curves = list(channelbag(obj).fcurves)
    for n, fc in enumerate(curves):
        times = np.unique(rng.integers(1, 400, 60)).astype(np.float32)
        if n == 2:
            times[5] = times[4]  # two keys on one frame
        kp = fc.keyframe_points
        kp.add(len(times) - len(kp))
        kp.foreach_set("co", np.stack([times, rng.normal(size=len(times)) * 50], -1)
                       .astype(np.float32).ravel())
        for i, k in enumerate(kp):
            k.interpolation = ("BEZIER", "LINEAR", "CONSTANT", "BACK", "ELASTIC")[i % 5]
            k.handle_left_type = k.handle_right_type = ("AUTO_CLAMPED", "AUTO", "VECTOR")[i % 3]
        fc.extrapolation = ("CONSTANT", "LINEAR", "CONSTANT")[n]
        if n == 1:
            fc.modifiers.new("NOISE")
        fc.update()
        frames = np.concatenate([fcurves.key_co(kp)[:, 0], rng.uniform(-20, 420, 40),
                                 rng.integers(-20, 420, 40)])
        want = np.array([fc.evaluate(float(f)) for f in frames])
        assert np.array_equal(values_at(fc, frames, keys=fcurves.key_co(kp).T), want)
        assert np.array_equal(values_at(fc, frames), want)
    assert np.array_equal(values_at(None, [1.0, 2.0], 0.25), [0.25, 0.25])
