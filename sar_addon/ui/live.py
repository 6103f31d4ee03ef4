"""Live Fill: while the panel's toggle is on, a change to the active armature's keys (a key pose
set in the viewport, a key dragged in the Dope Sheet or the Graph Editor, moved in time or in
value) refills the gaps that read it (refill.refill_action) once the edit is released. While a
transform runs (a drag of one key, or of a bone of a keyed pose in the viewport, whose pose
stands for its key until it is keyed) the gaps beside that key are drafted about once a frame
(blender.draft, written in place so as not to fight the transform); on release they get the
final fill. Nothing runs during playback, a render or an editor's other drags, nor on the keys
a fill writes. It pushes no undo step of its own, so one undo takes back the edit and the
refills together (Blender saved the step before the edit; a redo brings back the edit, and
Live Fill refills it again). An error turns Live Fill off with the reason in the panel.
"""
import time

import bpy
import numpy as np
from bpy.app.handlers import persistent
from bpy.props import BoolProperty, StringProperty

from ..blender import background, draft, refill
from ..blender.fcurves import channelbag, fingerprint, is_generated, key_co, key_times, selected_keys
from . import operators

RETRY = 0.2  # seconds between looks while an edit is still running
FRAME = 1 / 30  # seconds between a drag's drafts: about a frame
DRAG = ("TRANSFORM_OT",)  # modal operators that move keys or bones: drafted while they run
# modal operators that are an edit in progress: transforms, and the editors' own drags
EDITING = DRAG + ("ACTION_OT", "GRAPH_OT", "ANIM_OT", "POSE_OT")
_seen = {}     # action name -> fingerprint of its keys when Live Fill last looked
_posed = {}    # action name -> the pose that stood for a key when Live Fill last filled (pose_print)
_owed = set()  # action names with drafted gaps that the final fill has yet to refill
_state = {"busy": False, "waiting": False, "drafted": 0.0, "cost": 0.0}  # drafted: the last draft's end


def busy():
    """What Blender is doing that Live Fill waits for: "drag" (a transform, drafted meanwhile),
    "edit" (an editor's other drags), "playback", "render", or ''."""
    if bpy.app.is_job_running('RENDER'):
        return "render"
    for w in bpy.context.window_manager.windows:
        if w.screen is not None and w.screen.is_animation_playing:
            return "playback"
        running = [op.bl_idname for op in getattr(w, "modal_operators", ())]
        if any(name.startswith(DRAG) for name in running):
            return "drag"
        if any(name.startswith(EDITING) for name in running):
            return "edit"
    return ""


def plan(doing, changed, posed, owed):
    """What a look does, given what Blender is doing (busy()) and whether the keys `changed`, the
    pose standing for a key changed (`posed`), or a draft is `owed` its final fill: "draft" the
    gaps beside the moving key during a drag, "final" once Blender is free, "" nothing yet."""
    if doing == "drag":
        return "draft" if changed or posed else ""
    if doing:
        return ""
    return "final" if changed or posed or owed else ""


def draft_due(now, drafted, cost):
    """Whether a drag's next draft may run at `now`: a frame after the last one ended
    (`drafted`), and no sooner than it took (`cost`), so that drafts take at most half of
    Blender's time while the animator drags and the transform keeps up."""
    return now - drafted >= max(FRAME, cost)


def look(scene, obj, doing=""):
    """Live Fill's look at obj while Blender is doing `doing` (busy()): fills as `plan` decides
    with the scene's settings. Returns the FillResult of a refill, the (first, last) keys of
    the gaps a draft or a pose's fill wrote, or None. An error turns Live Fill off, its message
    kept in the panel."""
    now = fingerprint(obj)
    if now is None:
        return None
    name = obj.animation_data.action.name
    pose = pose_print(obj, scene.frame_current) if obj.mode == 'POSE' else None
    changed = _seen.get(name) != now
    todo = plan(doing, changed, _posed.get(name) != pose, name in _owed)
    start = time.perf_counter()
    if not todo or (todo == "draft" and not draft_due(start, _state["drafted"], _state["cost"])):
        return None  # nothing to do, or a draft too soon after the last: the timer looks again
    if not _fillable(obj):  # a first key, or keys side by side: nothing to fill yet
        _seen[name] = now
        return None
    s = scene.sar
    try:
        _state["busy"] = True
        try:
            # keys changed once a drag is over: a refill of what changed (Blender's own
            # evaluation of the edited action has put the pose back on its keys)
            posed = pose is not None and not (changed and todo == "final")
            result = fill_now(obj, s, todo, pose[0] if posed else None)
        finally:
            _state["busy"] = False
    except Exception as e:  # stop on any error rather than fail again on every edit
        s.live_message = f"Live Fill stopped: {e}"
        s.live_fill = False
        return None
    if todo == "draft":
        if result is None:  # nothing drafted (keys on several frames move): the final on release
            return None
        _state["drafted"] = time.perf_counter()
        _state["cost"] = _state["drafted"] - start
        _owed.add(name)
    else:
        _owed.discard(name)
    _seen[name], _posed[name] = fingerprint(obj), pose
    s.live_message = ""
    return result


def fill_now(obj, settings, todo, frame):
    """The fill `plan` chose: "draft", the draft of the gaps beside the moving key, or "final",
    at the panel's Quality, a refill of what changed; `frame`: the keyed frame whose pose
    stands for its key (its gaps are filled in place, which keeps the pose), or None."""
    tier = "draft" if todo == "draft" else None
    model = operators.fill_model(settings, tier)
    kwargs = operators.fill_kwargs(settings, tier)
    del kwargs["keyframes"], kwargs["seed"]  # each gap keeps the seed stored for it
    if todo == "final" and frame is None:
        return refill.refill_action(obj, model=model, **kwargs)
    key = moving_key(obj) if frame is None else frame
    if key is None:  # keys on several frames move: refilled on release
        return None
    return draft.fill_beside(obj, key, model=model, pose=frame is not None, **kwargs)


def moving_key(obj):
    """The frame of the animator's selected keys where they all lie on one frame (the key a
    transform in the Dope Sheet or Graph Editor moves), else None."""
    frames = set()
    for fc in channelbag(obj).fcurves:
        if fc.data_path.startswith("pose.bones["):
            mine = selected_keys(fc) & ~is_generated(fc)
            frames.update(np.round(key_co(fc.keyframe_points)[mine, 0]).astype(int).tolist())
    return frames.pop() if len(frames) == 1 else None


def pose_print(obj, frame):
    """(frame, channel values) of obj's pose bones keyed at `frame` where the pose differs from
    those keys (a pose set in the viewport, not keyed yet), else None."""
    values, differs = [], False
    for fc in channelbag(obj).fcurves:
        if not fc.data_path.startswith("pose.bones["):
            continue
        co = key_co(fc.keyframe_points)
        mine = ~is_generated(fc) & (np.round(co[:, 0]) == frame)
        if not mine.any():
            continue
        try:
            now = obj.path_resolve(fc.data_path)[fc.array_index]
        except (ValueError, IndexError, TypeError):  # a channel no pose bone has
            continue
        values.append(float(now))
        differs |= abs(now - float(co[mine][-1, 1])) > 1e-5
    return (frame, tuple(values)) if differs else None


def _fillable(obj):
    """Whether obj's action has two keys of the animator's with a frame between them."""
    times = [key_times(fc) for fc in channelbag(obj).fcurves]
    frames = np.unique(np.round(np.concatenate(times))) if times else np.zeros(0)
    return len(frames) >= 2 and frames[-1] - frames[0] + 1 > len(frames)


def _look():
    """Live Fill's look at the active armature, and a later one (the timer) while Blender is
    busy: about a frame later during a drag, RETRY seconds otherwise."""
    scene, obj = bpy.context.scene, bpy.context.view_layer.objects.active
    if not scene.sar.live_fill or obj is None or obj.type != 'ARMATURE' or obj.animation_data is None:
        return
    doing = busy()
    look(scene, obj, doing)
    if doing and not _state["waiting"]:
        _state["waiting"] = True
        bpy.app.timers.register(retry, first_interval=FRAME if doing == "drag" else RETRY)


def retry():
    """The timer's look (it registers the next while Blender is still busy)."""
    _state["waiting"] = False
    _look()
    return None


@persistent
def on_depsgraph(scene, depsgraph):
    if _state["busy"] or background.running() or not scene.sar.live_fill:
        return  # a background fill writes its own keys, and owns the model meanwhile
    obj = bpy.context.view_layer.objects.active
    posing = obj is not None and obj.mode == 'POSE' and depsgraph.id_type_updated('OBJECT')
    if depsgraph.id_type_updated('ACTION') or posing:  # keys, or a bone moved in the viewport
        _look()


@persistent
def on_frame(scene, depsgraph=None):
    """A frame change puts a pose that stood for a key, unkeyed, back on the keys: its gaps are
    then refilled from the keys (a frame change runs no depsgraph_update_post)."""
    if not _state["busy"] and scene.sar.live_fill and any(_posed.values()):
        _look()


def _toggled(settings, context):
    for memory in (_seen, _posed, _owed):
        memory.clear()  # on: fill what changed since the last fill
    if settings.live_fill:
        settings.live_message = ""
        _look()


def settings():
    """The panel's Live Fill properties (SARSettings)."""
    return {
        "live_fill": BoolProperty(name="Live Fill", description="Refill the gaps beside a key "
                                  "whenever you change it: drafted while you drag it, the final "
                                  "fill once you let go", default=False,
                                  update=_toggled),
        "live_message": StringProperty(name="Live Fill Message", default=""),
    }


HANDLERS = (("depsgraph_update_post", on_depsgraph), ("frame_change_post", on_frame))


def register():
    for kind, handler in HANDLERS:
        getattr(bpy.app.handlers, kind).append(handler)


def unregister():
    for kind, handler in HANDLERS:
        if handler in getattr(bpy.app.handlers, kind):
            getattr(bpy.app.handlers, kind).remove(handler)
    for memory in (_seen, _posed, _owed):
        memory.clear()
