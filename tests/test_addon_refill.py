"""sar_addon.blender.refill: a fill remembers per gap what it read, and the next one recomputes only
the gaps whose keys changed, leaving the others bit for bit, and fills them as a fill of the
whole action would; the keys it writes are typed GENERATED, and a generated frame the animator
re-posed becomes a key."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, model_file, synthetic_bvh, thin  # noqa: E402
from sar_addon.blender import fcurves, fill, refill  # noqa: E402
from sar_addon.blender.fcurves import GENERATED, channelbag  # noqa: E402
from sar_addon.core.models import load_model  # noqa: E402

KEYS = [1, 11, 21, 31, 41, 51, 61]


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    d = tmp_path_factory.mktemp("refill")
    bvh = synthetic_bvh(d / "clip.bvh")
    # the spline base reads the keys beyond each gap: a gap's fill depends on its neighbours
    return d / "clip.bvh", load_model(model_file(d / "model.pt", bvh, base="spline"))


def keyed(path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = import_bvh(path)
    thin(arm, KEYS)
    return arm


def edit_key(arm, frame, delta=0.3):
    """Change every rotation channel of the left upper arm at `frame`, as a drag would."""
    for fc in channelbag(arm).fcurves:
        if "UpperArm_L" in fc.data_path and "rotation" in fc.data_path:
            for k in fc.keyframe_points:
                if round(k.co[0]) == frame:
                    k.co[1] += delta
            fc.update()


def changed_frames(a, b):
    return sorted({int(f) for key in a for f, y0, y1 in zip(a[key][:, 0], a[key][:, 1], b[key][:, 1])
                   if y0 != y1})


def test_a_refill_recomputes_only_the_gaps_that_read_the_edited_key(clip):
    path, model = clip
    arm = keyed(path)
    first = refill.refill_action(arm, model=model)
    assert first.windows == 6 and first.written == 54
    before = curves_co(arm)
    again = refill.refill_action(arm, model=model)  # nothing changed: nothing filled
    assert again.windows == 0 and again.written == 0
    assert all(np.array_equal(before[k], v) for k, v in curves_co(arm).items())
    edit_key(arm, 31)
    spent = {}
    res = refill.refill_action(arm, model=model, timings=spent)
    # the gaps beside the key and the next ones out, whose second pass reads those gaps' first
    # fill: 11..21, 21..31, 31..41, 41..51
    assert res.windows == 4 and res.written == 36 and set(spent) >= {"check", "model", "write"}
    after = curves_co(arm)
    moved = changed_frames(before, after)
    assert set(moved) <= set(range(12, 51)) and {30, 32} <= set(moved)
    # what a fill of the whole action gives, the same edit made before it
    fresh = keyed(path)
    edit_key(fresh, 31)
    fill.fill_action(fresh, model=model)
    whole = curves_co(fresh)
    for key, co in after.items():
        np.testing.assert_allclose(co, whole[key], atol=1e-5)


def test_filled_keys_are_typed_generated_and_the_animators_stay_as_they_were(clip):
    path, model = clip
    arm = keyed(path)
    user = {k: co.copy() for k, co in curves_co(arm).items()}
    refill.refill_action(arm, model=model)
    for fc in channelbag(arm).fcurves:
        co = curves_co(arm)[fc.data_path, fc.array_index]
        gen = fcurves.is_generated(fc)
        np.testing.assert_array_equal(np.round(co[~gen, 0]), KEYS)
        np.testing.assert_array_equal(co[~gen], user[fc.data_path, fc.array_index])
        assert all(k.type == 'GENERATED' for k, g in zip(fc.keyframe_points, gen) if g)
    # a plain fill in Keyed Frames reads the animator's keys alone, not the generated ones
    assert fill.fill_action(arm, model=model).keys == KEYS


def test_a_generated_frame_posed_again_becomes_a_key(clip):
    path, model = clip
    arm = keyed(path)
    refill.refill_action(arm, model=model)
    pb = arm.pose.bones["UpperArm_L"]
    bpy.context.scene.frame_set(26)
    pb.rotation_quaternion = (0.9, 0.3, 0.2, 0.1) if pb.rotation_mode == 'QUATERNION' else pb.rotation_quaternion
    pb.rotation_euler = (0.5, 0.2, -0.3)
    pb.keyframe_insert("rotation_quaternion" if pb.rotation_mode == 'QUATERNION' else "rotation_euler",
                       frame=26)
    posed = {k: co[np.round(co[:, 0]) == 26] for k, co in curves_co(arm).items()}
    fcs = [fc for fc in channelbag(arm).fcurves if "UpperArm_L" in fc.data_path
           and "rotation" in fc.data_path]
    assert all(fc.keyframe_points[25].type == 'GENERATED' for fc in fcs)  # as Blender leaves it
    res = refill.refill_action(arm, model=model)
    assert res.keys == sorted(KEYS + [26]) and res.windows == 4  # 11..21 to 31..41, split at 26
    for k, co in curves_co(arm).items():
        np.testing.assert_array_equal(co[np.round(co[:, 0]) == 26], posed[k])
    assert all(fc.keyframe_points[25].type == 'KEYFRAME' for fc in fcs)


def test_the_memory_survives_saving_and_a_changed_option_fills_everything(clip, tmp_path):
    path, model = clip
    arm = keyed(path)
    refill.refill_action(arm, model=model)
    assert set(arm.animation_data.action[refill.MEMORY].keys()) == {
        f"{a}:{b}" for a, b in zip(KEYS[:-1], KEYS[1:])}
    name = arm.name
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "filled.blend"))
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "filled.blend"))
    arm = bpy.data.objects[name]
    assert refill.refill_action(arm, model=model).windows == 0
    assert refill.refill_action(arm, model=model, spacing=4).windows == 6


def test_a_missing_generated_key_fills_its_gap_again(clip):
    path, model = clip
    arm = keyed(path)
    refill.refill_action(arm, model=model)
    fc = next(fc for fc in channelbag(arm).fcurves if "rotation" in fc.data_path)
    kp = fc.keyframe_points
    kp.remove(kp[45], fast=True)  # frame 46, in 41..51
    fc.update()
    res = refill.refill_action(arm, model=model)
    assert res.windows == 1 and 46 in np.round(curves_co(arm)[fc.data_path, fc.array_index][:, 0])
    assert fcurves.is_generated(fc).sum() == len(kp) - len(KEYS)
    assert GENERATED == 5


def key_fields(obj):
    """{(data_path, index): {field: (K, width) array}} of every key's frame, value, handles and
    types, as the write path leaves them."""
    out = {}
    for fc in channelbag(obj).fcurves:
        kp, got = fc.keyframe_points, {}
        for name, width, dtype in fcurves.KEY_FIELDS:
            values = np.empty(len(kp) * width, dtype=dtype)
            kp.foreach_get(name, values)
            got[name] = values.reshape(len(kp), width)
        out[fc.data_path, fc.array_index] = got
    return out


LONG = list(range(1, 802, 10))  # 80 gaps: a refill's 4 gaps are few of each curve's keys


def test_a_refill_of_a_long_action_writes_the_changed_gaps_alone_as_a_whole_fill_would(clip, tmp_path):
    _, model = clip
    path = tmp_path / "long.bvh"
    synthetic_bvh(path, n_frames=801)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = import_bvh(path)
    thin(arm, LONG)
    refill.refill_action(arm, model=model)
    for fc in list(channelbag(arm).fcurves)[::2]:  # no smoothing: handles read neighbours alone
        fc.auto_smoothing = 'NONE'
        fc.update()
    smoothing = {(fc.data_path, fc.array_index): fc.auto_smoothing for fc in channelbag(arm).fcurves}
    before = key_fields(arm)
    edit_key(arm, 401)
    edited = key_fields(arm)  # the edit's own update() recalculates the handles
    res = refill.refill_action(arm, model=model)
    assert res.windows == 4  # 381..391 to 411..421
    after = key_fields(arm)
    frames = np.arange(370.0, 432.0, 0.25)
    shown = {(fc.data_path, fc.array_index): [fc.evaluate(f) for f in frames]
             for fc in channelbag(arm).fcurves}
    # a fill of the whole action, the same edit made before it
    bpy.ops.wm.read_factory_settings(use_empty=True)
    fresh = import_bvh(path)
    thin(fresh, LONG)
    for fc in channelbag(fresh).fcurves:
        fc.auto_smoothing = smoothing[fc.data_path, fc.array_index]
    edit_key(fresh, 401)
    fill.fill_action(fresh, model=model)
    whole = key_fields(fresh)
    for fc in channelbag(fresh).fcurves:
        key = fc.data_path, fc.array_index
        for name in ("co", "handle_left", "handle_right", "handle_left_type", "interpolation", "type"):
            # a range's fill and the whole action's differ by float rounding (the bulk write's
            # equality, bit for bit, is the test below)
            np.testing.assert_allclose(after[key][name], whole[key][name], rtol=1e-6, atol=1e-4,
                                       err_msg=name)
        np.testing.assert_allclose(shown[key], [fc.evaluate(f) for f in frames], rtol=1e-6,
                                   atol=1e-4)
        # outside the refilled gaps every key is as it was, and without smoothing its handles too
        frame = before[key]["co"][:, 0]
        outside = (frame < 381) | (frame > 421)
        near = (frame < 380) | (frame > 422)  # one key further: handles read their neighbours
        for name, _, _ in fcurves.KEY_FIELDS:
            keep = near if name.startswith("handle_") and smoothing[key] == 'NONE' else outside
            if not name.startswith("handle_") or smoothing[key] == 'NONE':
                np.testing.assert_array_equal(after[key][name][keep], edited[key][name][keep],
                                              err_msg=f"{key} {name}")


@pytest.mark.parametrize("count", [30, 120])  # one by one, and in one bulk write
def test_the_write_of_some_keys_of_a_long_curve_equals_a_whole_rewrite(count):
    """write_curve's path for keys that all exist (a refill's) against a rewrite of every key in
    bulk and F-Curve.update(): the same values, types and handles, bit for bit, and the keys it
    was not given untouched (their handles too, without auto smoothing)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = bpy.data.objects.new("E", None)
    bpy.context.scene.collection.objects.link(obj)
    obj.keyframe_insert("location", frame=1)
    obj.keyframe_insert("rotation_euler", index=0, frame=1)
    fcs = list(channelbag(obj).fcurves)
    frames = np.arange(1, 3001)
    for fc, smoothing in zip(fcs, ("CONT_ACCEL", "CONT_ACCEL", "NONE", "NONE")):
        fc.auto_smoothing = smoothing
        fcurves.write_curve(fc, frames, np.sin(frames / 40.0), set(), frames)
        fc.keyframe_points[1410].type = 'KEYFRAME'  # a key the write types GENERATED again
    some = np.arange(1400, 1400 + count)
    new = np.sin(some / 40.0) + 0.01 * np.cos(some)
    for one, bulk in (fcs[:2], fcs[2:]):
        was = {name: v.copy() for name, v in key_fields(obj)[one.data_path, one.array_index].items()}
        fcurves.write_curve(one, some, new, set(), some)
        co = fcurves.key_co(bulk.keyframe_points)
        co[some - 1, 1] = new
        bulk.keyframe_points.foreach_set("co", co.ravel())
        bulk.keyframe_points[1410].type = 'GENERATED'
        bulk.update()
        got = key_fields(obj)
        for name, _, _ in fcurves.KEY_FIELDS:
            np.testing.assert_array_equal(got[one.data_path, one.array_index][name],
                                          got[bulk.data_path, bulk.array_index][name], err_msg=name)
        far = (frames < some[0] - 2) | (frames > some[-1] + 2)
        for name, _, _ in fcurves.KEY_FIELDS:
            if one.auto_smoothing == 'NONE' or not name.startswith("handle"):
                np.testing.assert_array_equal(got[one.data_path, one.array_index][name][far],
                                              was[name][far], err_msg=name)


def test_handles_computed_from_the_keys_equal_blenders_only_without_smoothing():
    """Why the write leaves the handles to Blender (fcurves.set_keys): AUTO_CLAMPED handles
    computed from the keys alone (model/tools/refill_write) are Blender's bit for bit without
    auto smoothing, and not with Continuous Acceleration, the default, where each key's handles
    read its whole run of keys."""
    from model.tools.refill_write import auto_clamped
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = bpy.data.objects.new("E", None)
    bpy.context.scene.collection.objects.link(obj)
    obj.keyframe_insert("location", frame=1)
    frames = np.arange(1, 301)
    worst = {}
    for fc, smoothing in zip(channelbag(obj).fcurves, ("NONE", "CONT_ACCEL")):
        fc.auto_smoothing = smoothing
        fcurves.write_curve(fc, frames, np.sin(frames / 17.0) + 0.1 * np.cos(frames / 3.0), set(),
                            frames)
        got = key_fields(obj)[fc.data_path, fc.array_index]
        x, y = got["co"].T
        left, right = auto_clamped(x, y, np.arange(len(x)))
        worst[smoothing] = max(np.abs(left - got["handle_left"]).max(),
                               np.abs(right - got["handle_right"]).max())
    assert worst["NONE"] == 0.0 and worst["CONT_ACCEL"] > 1e-4
