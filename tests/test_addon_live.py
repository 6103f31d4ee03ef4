"""Live Fill (sar_addon.ui.live), headless: keys edited through the API as each editor edits them
(a pose keyed in the viewport, a key dragged in value in the Graph Editor, a column moved in time
in the Dope Sheet) refill the gaps that read them and nothing else; one undo takes back the edit
and the refill; nothing runs while Blender is busy, on the fill's own keys, or after an error."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, model_file, synthetic_bvh, thin  # noqa: E402
from sar_addon.blender import refill  # noqa: E402
from sar_addon.blender.fcurves import channelbag  # noqa: E402
from sar_addon.ui import live  # noqa: E402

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
    assert live.live_fill(bpy.context.scene, arm) is None  # its own keys start nothing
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
