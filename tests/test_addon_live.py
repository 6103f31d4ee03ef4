"""Live Fill (sar_addon.ui.live), headless: keys edited through the API as each editor edits them
(a pose keyed in the viewport, a key dragged in value in the Graph Editor, a column moved in time
in the Dope Sheet) refill the gaps that read them and nothing else; one undo takes back the edit
and the refill; nothing runs while Blender is busy, on the fill's own keys, or after an error.
A drag is a look told that a transform runs (live.look's `doing`, what busy() reads from the
window manager's modal operators, which bpy as a module has none of): the gaps beside the moving
key hold the draft's fill of the keys as they are, or of the pose standing for a key in the
viewport, and on release the final fill."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, model_file, synthetic_bvh, thin  # noqa: E402
from sar_addon.blender import fill, refill  # noqa: E402
from sar_addon.blender.fcurves import channelbag, restore, snapshot  # noqa: E402
from sar_addon.ui import live, operators  # noqa: E402

KEYS = [1, 11, 21, 31, 41, 51, 61]


@pytest.fixture(scope="module")
def paths(tmp_path_factory):
    d = tmp_path_factory.mktemp("live")
    bvh = synthetic_bvh(d / "clip.bvh")
    return d / "clip.bvh", model_file(d / "model.pt", bvh, base="spline")


@pytest.fixture
def arm(paths):
    import sar_addon
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sar_addon.register()
    obj = import_bvh(paths[0])
    thin(obj, KEYS)
    bpy.context.view_layer.objects.active = obj
    s = bpy.context.scene.sar
    s.model_path, s.use_foot_lock = str(paths[1]), False
    s.live_fill = True  # fills every gap at once
    yield obj
    sar_addon.unregister()


def rotation_curves(obj, bone="UpperArm_L"):
    return [fc for fc in channelbag(obj).fcurves
            if f'"{bone}"' in fc.data_path and "rotation" in fc.data_path]


def changed(a, b):
    return sorted({int(f) for k in a if len(a[k]) == len(b[k])
                   for f in a[k][:, 0][np.any(a[k] != b[k], axis=1)]} |
                  {int(f) for k in a if len(a[k]) != len(b[k])
                   for f in np.setxor1d(a[k][:, 0], b[k][:, 0])})


def graph_editor_drag(obj, frame=31, delta=0.3):
    for fc in rotation_curves(obj):
        for k in fc.keyframe_points:
            if round(k.co[0]) == frame:
                k.co[1] += delta
        fc.update()


def viewport_key(obj, frame=31):
    pb = obj.pose.bones["UpperArm_L"]
    bpy.context.scene.frame_set(frame)
    pb.rotation_euler = (0.5, 0.2, -0.3)
    pb.keyframe_insert("rotation_euler", frame=frame)


def dope_sheet_move(obj, frame=31, to=34):
    """Every key at `frame` moved to `to`, the generated key there replaced, as a transform does."""
    for fc in channelbag(obj).fcurves:
        kp = fc.keyframe_points
        for i in reversed(range(len(kp))):
            if round(kp[i].co[0]) == to:
                kp.remove(kp[i], fast=True)
        for k in kp:
            if round(k.co[0]) == frame:
                k.co[0] = to
                k.handle_left[0] += to - frame
                k.handle_right[0] += to - frame
        fc.update()


@pytest.mark.parametrize("edit,region", [(graph_editor_drag, range(12, 51)),
                                         (viewport_key, range(12, 51)),
                                         (dope_sheet_move, range(12, 51))])
def test_an_edit_refills_the_gaps_that_read_it_and_one_undo_takes_both_back(arm, edit, region):
    name = arm.name
    assert all(len(fc.keyframe_points) == 61 for fc in rotation_curves(arm))  # filled when on
    bpy.ops.ed.undo_push(message="filled")
    before = curves_co(arm)
    edit(arm)
    bpy.ops.ed.undo_push(message="edit")  # as Blender pushes the edit's step when it ends
    bpy.context.view_layer.update()  # the depsgraph update after the edit runs Live Fill
    after = curves_co(arm)
    moved = changed(before, after)
    assert moved and set(moved) <= set(region) and {29, 33} <= set(moved)
    assert live.look(bpy.context.scene, arm) is None  # its own keys start nothing
    bpy.ops.ed.undo()
    arm = bpy.data.objects[name]
    back = curves_co(arm)
    assert all(np.array_equal(before[k], back[k]) for k in before)


def test_nothing_runs_while_blender_is_busy_and_it_catches_up_after(arm, monkeypatch):
    before = curves_co(arm)
    monkeypatch.setattr(live, "busy", lambda: "playback")
    monkeypatch.setattr(bpy.app.timers, "register", lambda fn, first_interval: None)
    graph_editor_drag(arm)
    bpy.context.view_layer.update()
    edited = curves_co(arm)
    assert changed(before, edited) == [31]  # the edit alone
    monkeypatch.setattr(live, "busy", lambda: "")
    live.retry()  # the timer's next look, once playback stopped
    assert set(changed(before, curves_co(arm))) > {31}


def test_an_error_turns_live_fill_off_and_says_why(arm, tmp_path):
    s = bpy.context.scene.sar
    s.model_path = str(tmp_path / "missing.pt")
    graph_editor_drag(arm)
    bpy.context.view_layer.update()
    assert not s.live_fill and "missing.pt" in s.live_message and "does not exist" in s.live_message
    graph_editor_drag(arm)  # off: edits no longer refill
    before = curves_co(arm)
    bpy.context.view_layer.update()
    assert changed(before, curves_co(arm)) == []


def test_the_fills_own_keys_start_no_refill(arm, monkeypatch):
    calls = []
    real = refill.refill_action
    monkeypatch.setattr(refill, "refill_action", lambda *a, **k: calls.append(1) or real(*a, **k))
    graph_editor_drag(arm)
    bpy.context.view_layer.update()
    bpy.context.view_layer.update()
    arm.animation_data.action.update_tag()
    bpy.context.view_layer.update()
    assert calls == [1]


def test_a_first_key_is_no_error(arm):
    s = bpy.context.scene.sar
    for fc in channelbag(arm).fcurves:  # the animator starts again: one key left
        kp = fc.keyframe_points
        for i in reversed(range(1, len(kp))):
            kp.remove(kp[i], fast=True)
        fc.update()
    bpy.context.view_layer.update()
    assert s.live_fill and s.live_message == ""
    assert all(len(fc.keyframe_points) == 1 for fc in channelbag(arm).fcurves)


def test_the_plan_drafts_during_a_drag_and_fills_once_blender_is_free():
    assert live.plan("drag", changed=True, posed=False, owed=False) == "draft"
    assert live.plan("drag", changed=False, posed=True, owed=True) == "draft"
    assert live.plan("drag", changed=False, posed=False, owed=True) == ""  # nothing moved since
    assert live.plan("edit", changed=True, posed=True, owed=True) == ""
    assert live.plan("playback", changed=True, posed=False, owed=False) == ""
    assert live.plan("", changed=False, posed=False, owed=True) == "final"  # the release
    assert live.plan("", changed=True, posed=False, owed=False) == "final"
    assert live.plan("", changed=False, posed=False, owed=False) == ""
    assert not live.draft_due(1.0, 1.0 - live.FRAME / 2, 0.0)  # at most one draft a frame
    assert live.draft_due(1.0, 1.0 - 1.5 * live.FRAME, 0.0)
    assert not live.draft_due(1.0, 0.9, 0.2)  # nor more often than one takes


def gap_values(obj, frames):
    """{curve: values at `frames`} of obj's rotation and location curves."""
    return {k: co[np.isin(co[:, 0], frames), 1] for k, co in curves_co(obj).items()}


def expected(obj, tier, pose=None, span=(21, 41), skip=(31,)):
    """What the plain fill function writes over `span` at `tier` (but at frames `skip`), the keys
    as they are (and `pose` (bone, channel values) keyed at frame 31), the action put back."""
    s = bpy.context.scene.sar
    kwargs = operators.fill_kwargs(s, tier)
    del kwargs["keyframes"], kwargs["seed"]
    saved = snapshot(channelbag(obj))
    if pose is not None:
        obj.pose.bones[pose[0]].rotation_euler = pose[1]
        obj.pose.bones[pose[0]].keyframe_insert("rotation_euler", frame=31)
    fill.fill_action(obj, model=operators.fill_model(s, tier), frame_range=span, **kwargs)
    got = gap_values(obj, np.setdiff1d(np.arange(span[0] + 1, span[1]), skip))
    restore(channelbag(obj), saved)
    return got


def select_key(obj, frame):
    for fc in channelbag(obj).fcurves:
        for k in fc.keyframe_points:
            k.select_control_point = round(k.co[0]) == frame and k.type != 'GENERATED'


def test_a_drag_drafts_the_gaps_beside_the_key_and_the_release_fills_them_final(arm, monkeypatch):
    scene, name = bpy.context.scene, arm.name
    bpy.ops.ed.undo_push(message="filled")
    before = curves_co(arm)
    select_key(arm, 31)
    graph_editor_drag(arm)  # the transform has moved the key; Live Fill looks mid-drag
    draft = expected(arm, "draft")
    assert live.look(scene, arm, "drag") == (21, 41)
    inside = np.setdiff1d(np.arange(22, 41), [31])  # the gaps' generated frames
    assert all(np.array_equal(v, draft[k]) for k, v in gap_values(arm, inside).items())
    assert changed(before, curves_co(arm)) and set(changed(before, curves_co(arm))) <= set(range(22, 41))
    assert live.look(scene, arm, "drag") is None  # nothing moved since: nothing drafted
    graph_editor_drag(arm, delta=0.1)  # the drag goes on
    monkeypatch.setattr(live, "draft_due", lambda *times: True)  # a frame later
    assert live.look(scene, arm, "drag") == (21, 41)
    bpy.ops.ed.undo_push(message="edit")  # the transform's step, as its release pushes it
    bpy.context.view_layer.update()  # released: the depsgraph update runs the final fill
    assert live.look(scene, arm, "") is None and scene.sar.live_message == ""  # nothing owed
    final = curves_co(arm)
    assert {12, 29, 33, 50} <= set(changed(before, final)) <= set(range(12, 51))
    bpy.ops.ed.undo()  # one undo: as before the drag
    arm = bpy.data.objects[name]
    assert all(np.array_equal(before[k], v) for k, v in curves_co(arm).items())
    graph_editor_drag(arm)  # the same edit, released without a draft
    graph_editor_drag(arm, delta=0.1)
    bpy.context.view_layer.update()
    assert all(np.array_equal(final[k], v) for k, v in curves_co(arm).items())


def test_a_bone_dragged_in_the_viewport_drafts_with_its_pose_and_keeps_it(arm):
    scene, name = bpy.context.scene, arm.name
    bpy.ops.object.mode_set(mode='POSE')
    scene.frame_set(31)
    bpy.ops.ed.undo_push(message="filled")
    before = curves_co(arm)
    pose = ("UpperArm_L", (0.5, 0.2, -0.3))
    draft, final = expected(arm, "draft", pose), expected(arm, "final", pose)
    bpy.context.view_layer.update()
    pb = arm.pose.bones[pose[0]]
    pb.rotation_euler = pose[1]  # moved, not keyed
    assert live.look(scene, arm, "drag") == (21, 41)
    inside = np.setdiff1d(np.arange(22, 41), [31])  # the gaps' generated frames
    assert all(np.array_equal(v, draft[k]) for k, v in gap_values(arm, inside).items())
    assert set(changed(before, curves_co(arm))) <= set(inside)
    assert all(np.array_equal(before[k][before[k][:, 0] == 31], co[co[:, 0] == 31])
               for k, co in curves_co(arm).items())  # the key itself as it was
    bpy.context.view_layer.update()
    assert np.allclose(pb.rotation_euler, pose[1])  # the pose stays: the draft did not fight it
    bpy.ops.ed.undo_push(message="Rotate")
    bpy.context.view_layer.update()  # released: the final fill, with the pose
    assert all(np.array_equal(v, final[k]) for k, v in gap_values(arm, inside).items())
    bpy.context.view_layer.update()
    assert np.allclose(pb.rotation_euler, pose[1])
    bpy.ops.ed.undo()
    assert all(np.array_equal(before[k], v) for k, v in curves_co(bpy.data.objects[name]).items())


def test_a_pose_left_unkeyed_gives_its_gaps_back_to_the_keys_at_a_frame_change(arm):
    scene = bpy.context.scene
    bpy.ops.object.mode_set(mode='POSE')
    scene.frame_set(31)
    before = curves_co(arm)
    arm.pose.bones["UpperArm_L"].rotation_euler = (0.5, 0.2, -0.3)  # set, never keyed
    assert live.look(scene, arm) == (21, 41)  # the final fill with the pose
    moved = changed(before, curves_co(arm))
    assert moved and set(moved) <= set(range(22, 41)) - {31}
    scene.frame_set(21)  # the pose is gone: the gaps are filled from the keys again
    after = curves_co(arm)
    assert all(np.allclose(before[k], v, atol=1e-5) for k, v in after.items())


def test_a_key_dragged_in_time_drafts_the_gaps_it_now_parts(arm):
    scene = bpy.context.scene
    before = curves_co(arm)
    select_key(arm, 31)
    dope_sheet_move(arm)  # 31 -> 34, mid-drag
    draft = expected(arm, "draft", skip=(31, 34))
    assert live.look(scene, arm, "drag") == (21, 41)
    inside = np.setdiff1d(np.arange(22, 41), [31, 34])  # 31 has no key left to write
    assert all(np.array_equal(v, draft[k]) for k, v in gap_values(arm, inside).items())
    assert set(changed(before, curves_co(arm))) <= set(range(22, 41))
    live.look(scene, arm, "")  # released
    drafted_then_final = curves_co(arm)
    assert refill.refill_action(arm, model=operators.fill_model(scene.sar), **{
        k: v for k, v in operators.fill_kwargs(scene.sar).items()
        if k not in ("keyframes", "seed")}).windows == 0  # nothing left to refill
    assert all(np.array_equal(drafted_then_final[k], v) for k, v in curves_co(arm).items())
