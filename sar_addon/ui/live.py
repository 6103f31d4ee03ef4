"""Live Fill: while the panel's toggle is on, a change to the active armature's keys (a key pose
set in the viewport, a key dragged in the Dope Sheet or the Graph Editor, moved in time or in
value) refills the gaps that read it (refill.refill_action) once the edit is released: never
while a transform or another edit in an animation editor is still running, during playback or
while rendering, and not on the keys a fill itself writes. The refill pushes no undo step of its
own, so one undo takes back the edit and the refill together (Blender saved the step before the
fill ran; a redo brings back the edit, and Live Fill refills it again). An error turns Live Fill
off with the reason in the panel.
"""
import bpy
import numpy as np
from bpy.app.handlers import persistent
from bpy.props import BoolProperty, StringProperty

from ..blender import refill
from ..blender import background
from ..blender.fcurves import channelbag, fingerprint, key_times
from ..core.errors import FillError
from ..core.models import load_model
from . import operators

RETRY = 0.2  # seconds between looks while an edit is still running
# modal operators that are an edit in progress: transforms, and the editors' own drags
EDITING = ("TRANSFORM_OT", "ACTION_OT", "GRAPH_OT", "ANIM_OT", "POSE_OT")
_seen = {}        # action name -> fingerprint of its keys when Live Fill last looked
_state = {"busy": False, "waiting": False}


def busy():
    """Why Live Fill waits now (an edit running, playback, a render), or ''."""
    if bpy.app.is_job_running('RENDER'):
        return "render"
    for w in bpy.context.window_manager.windows:
        if w.screen is not None and w.screen.is_animation_playing:
            return "playback"
        if any(op.bl_idname.startswith(EDITING) for op in getattr(w, "modal_operators", ())):
            return "edit"
    return ""


def live_fill(scene, obj):
    """Refill obj's changed gaps with the scene's settings if its keys changed since Live Fill
    last looked; returns the FillResult, or None when nothing changed. An error turns Live Fill
    off, its message kept in the panel."""
    now = fingerprint(obj)
    name = obj.animation_data.action.name if now is not None else None
    if now is None or _seen.get(name) == now:
        return None
    if not _fillable(obj):  # a first key, or keys side by side: nothing to fill yet
        _seen[name] = now
        return None
    s = scene.sar
    try:
        model = load_model(bpy.path.abspath(s.model_path) if s.model_path
                                else operators.DEFAULT_MODEL)
        kwargs = operators.fill_kwargs(s)
        kwargs.pop("keyframes")
        kwargs.pop("seed")  # each gap keeps the seed stored for it (refill.refill_steps)
        _state["busy"] = True
        try:
            result = refill.refill_action(obj, model=model, **kwargs)
        finally:
            _state["busy"] = False
    except Exception as e:  # stop on any error rather than fail again on every edit
        s.live_message = f"Live Fill stopped: {e}"
        s.live_fill = False
        return None
    _seen[name] = fingerprint(obj)
    s.live_message = ""
    return result


def _fillable(obj):
    """Whether obj's action has two keys of the animator's with a frame between them."""
    times = [key_times(fc) for fc in channelbag(obj).fcurves]
    frames = np.unique(np.round(np.concatenate(times))) if times else np.zeros(0)
    return len(frames) >= 2 and frames[-1] - frames[0] + 1 > len(frames)


def _look():
    """Live Fill's look at the active armature, or a later one while Blender is busy."""
    scene, obj = bpy.context.scene, bpy.context.view_layer.objects.active
    if not scene.sar.live_fill or obj is None or obj.type != 'ARMATURE' or obj.animation_data is None:
        return None
    if busy():
        if not _state["waiting"]:
            _state["waiting"] = True
            bpy.app.timers.register(retry, first_interval=RETRY)
        return None
    return live_fill(scene, obj)


def retry():
    """The timer's look once Blender is free (a transform, playback or a render over): again
    in RETRY seconds while it is not."""
    if busy():
        return RETRY
    _state["waiting"] = False
    _look()
    return None


@persistent
def on_depsgraph(scene, depsgraph):
    if (_state["busy"] or background.running() or not scene.sar.live_fill
            or not depsgraph.id_type_updated('ACTION')):
        return  # a background fill writes its own keys, and owns the model meanwhile
    _look()


def _toggled(settings, context):
    _seen.clear()  # on: fill what changed since the last fill
    if settings.live_fill:
        settings.live_message = ""
        _look()


def settings():
    """The panel's Live Fill properties (SARSettings)."""
    return {
        "live_fill": BoolProperty(name="Live Fill", description="Refill the gaps beside a key "
                                  "whenever you change it, once the edit is released", default=False,
                                  update=_toggled),
        "live_message": StringProperty(name="Live Fill Message", default=""),
    }


def register():
    bpy.app.handlers.depsgraph_update_post.append(on_depsgraph)


def unregister():
    if on_depsgraph in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.remove(on_depsgraph)
    _seen.clear()
