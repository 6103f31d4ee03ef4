"""The "Fill with SAR" operator, which reads its options, calls `fill.fill_action` and reports;
and "Auto-Map Bones", which saves an editable bone mapping on the armature."""
import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from ..blender import background, fill, keyreduce, refill, rig
from ..blender.fcurves import restore, snapshot
from ..core import mapping, quality
from ..core.errors import FillError
from ..core.models import DEFAULT_GRAPH, DEFAULT_MODEL, load_model
from .menus import selected_bones, selected_gap

KEYFRAME_ITEMS = (
    ("KEYED", "Keyed Frames", "Every frame with a key on a mapped bone"),
    ("SELECTED", "Selected Keys", "Frames of the selected keys"),
    ("MARKERS", "Markers", "Frames of the scene's timeline markers"),
    ("EVERY", "Every Nth Frame", "The pose every Key Every frames, from the range start"),
)
RANGE_ITEMS = (
    ("KEYS", "Keys", "From the first to the last key"),
    ("SCENE", "Scene", "The scene's frame range"),
    ("PREVIEW", "Preview", "The scene's preview range"),
    ("CUSTOM", "Custom", "Frame Start to Frame End below"),
)
GRAPH_ITEMS = (
    ("PAIRS", "Two Frames a Step", "The pipeline's order, two frames generated at each step: "
     "half the steps, as accurate"),
    ("PIPELINE", "Pipeline", "Coarse-to-fine generation, a frame a step (the paper's)"),
    ("BINARY", "Binary", "Midpoints first, recursively"),
    ("AR", "Autoregressive", "Left to right, frame by frame"),
)
QUALITY_ITEMS = (
    ("FINAL", "Final", "SAR's generation, step by step over the graph: the best fill"),
    ("DRAFT", "Draft", "One pass of the network over each gap (core.quality): a fill in a few "
     "milliseconds, what Live Fill shows while a key is dragged"),
)


def frame_range(scene, kind, start, end):
    """(start, end) inclusive for a RANGE_ITEMS choice; None means the keys' own span."""
    if kind == "SCENE":
        return scene.frame_start, scene.frame_end
    if kind == "PREVIEW":
        return scene.frame_preview_start, scene.frame_preview_end
    if kind == "CUSTOM":
        return start, end
    return None


def armature_poll(cls, context, message):
    ob = context.active_object
    if ob is None or ob.type != 'ARMATURE':
        cls.poll_message_set(message)
        return False
    return True


def options(flags=frozenset()):
    """The fill's options, defined once: the scene's settings (the panel) and the operator's
    properties, which override a setting only where a caller sets them (`flags`: the operator's
    SKIP_SAVE, so that an unset property always means "the scene's setting")."""
    f = {"options": set(flags)}
    percent = dict(subtype='PERCENTAGE', min=0.0, max=100.0, default=100.0, precision=0, **f)
    return {
        "keyframes": EnumProperty(name="Keyframes", items=KEYFRAME_ITEMS, default="KEYED", **f),
        "range": EnumProperty(name="Range", items=RANGE_ITEMS, default="KEYS", **f),
        "frame_start": IntProperty(name="Start", default=1, **f),
        "frame_end": IntProperty(name="End", default=250, **f),
        "key_every": IntProperty(name="Key Every", description="Frames between keys for Every "
                                 "Nth Frame", default=10, min=1, **f),
        "spacing": IntProperty(name="Keyframe Spacing", description="Frames between the "
                               "pipeline's first-stage keyframes", default=8, min=1, max=64, **f),
        "graph": EnumProperty(name="Graph", items=GRAPH_ITEMS, default=DEFAULT_GRAPH.upper(), **f),
        "quality": EnumProperty(name="Quality", items=QUALITY_ITEMS, default="FINAL", **f),
        "seed": IntProperty(name="Variation Seed", description="Which of the plausible fills of "
                            "the same keys: 0 is the one fill, each other seed another "
                            "(Next Variation counts them up)", default=0, min=0, **f),
        "step": IntProperty(name="Step", description="Key every Nth generated frame", default=1,
                            min=1, **f),
        "model_path": StringProperty(name="Model", description="TorchScript model; empty for the "
                                     "bundled one", subtype='FILE_PATH', default="", **f),
        "use_key_reduction": BoolProperty(
            name="Key Reduction", description="Write as few Bezier keys as keep every joint and "
            "channel within the tolerance of the fill, rather than a key on every frame",
            default=False, **f),
        "tolerance_degrees": FloatProperty(
            name="Angle Tolerance", description="Largest change of a rotation channel Key "
            "Reduction allows, in degrees", default=keyreduce.DEGREES, min=0.001, soft_max=5.0, **f),
        "tolerance_mm": FloatProperty(
            name="Distance Tolerance", description="Farthest any joint may land from where the "
            "fill puts it with Key Reduction, in millimetres (on a rig filled through its "
            "controls, a share of it bounds each location channel)", default=keyreduce.MILLIMETRES,
            min=0.001, soft_max=50.0, **f),
        "use_foot_lock": BoolProperty(
            name="Foot Lock", description="Pin planted feet in the filled frames with two-bone IK "
            "on the legs, blended in and out; the keys' own contacts are the anchors",
            default=True, **f),
        "use_bake": BoolProperty(
            name="Bake to Deform Bones", description="Key the mapped deform bones even where "
            "constraints or drivers move them (a rig without a control table); the keys show "
            "once those constraints are muted", default=False, **f),
        **{f"strength_{part}": FloatProperty(
            name=label, description=f"How much of the fill the {label.lower()} take: 0% leaves "
            "them as Blender interpolates their keys", **percent)
           for part, label in STRENGTH_LABELS.items()},
    }


STRENGTH_LABELS = {"root": "Root", "spine": "Spine and Head", "arm_l": "Left Arm",
                   "arm_r": "Right Arm", "leg_l": "Left Leg", "leg_r": "Right Leg"}


def fill_kwargs(o, tier=None):
    """fill_action's keyword arguments from an object carrying the options (settings or op), at
    its Quality or at `tier` ("final", "draft"): a draft fills on the draft's graph."""
    graph = quality.choose(tier or o.quality.lower(), None, o.graph.lower())[1]
    return {"keyframes": o.keyframes, "key_every": o.key_every, "step": o.step,
            "graph": graph, "spacing": o.spacing, "seed": o.seed,
            "tolerance": (o.tolerance_degrees, o.tolerance_mm) if o.use_key_reduction else None,
            "foot_lock": o.use_foot_lock, "bake": o.use_bake,
            "strength": {p: getattr(o, f"strength_{p}") / 100.0 for p in STRENGTH_LABELS}}


def fill_model(o, tier=None):
    """The model the options `o` fill with at their Quality (or `tier`), loaded: the draft's
    network may be another file (core.quality)."""
    path = bpy.path.abspath(o.model_path) if o.model_path else DEFAULT_MODEL
    return load_model(quality.choose(tier or o.quality.lower(), path, None)[0])


def undo_name(label, seed, tier):
    """The name of a fill's undo step: it says which variation (and a draft) it wrote, so that
    the history tells the choices apart (Edit > Undo History)."""
    return f"{label} ({'draft, ' if tier == 'draft' else ''}seed {seed})"



def restoring(op, obj, run):
    """run()'s result, or None with `op` reporting why in one line and `obj`'s action put back
    exactly as it was: a FillError is expected, anything else is a bug, still undone."""
    try:
        cbag = rig.channelbag(obj)
    except FillError as e:
        op.report({'ERROR'}, str(e))
        return None
    saved = snapshot(cbag)
    try:
        return run()
    except Exception as e:
        restore(cbag, saved)
        op.report({'ERROR'}, str(e) if isinstance(e, FillError) else
                  f"the fill failed ({type(e).__name__}: {e}); the action is unchanged. "
                  f"Please report this")
        return None

class _Options:
    """Each option: the operator's property where the caller set it, else the scene's setting."""

    def __init__(self, op, settings):
        self.op, self.settings = op, settings

    def __getattr__(self, name):
        src = self.op if self.op.properties.is_property_set(name) else self.settings
        return getattr(src, name)


class ANIM_OT_sar_fill(bpy.types.Operator):
    """Generate the frames between the armature's keys with the SAR model"""
    bl_idname = "anim.sar_fill"
    bl_label = "Fill with SAR"
    # no 'UNDO': Blender would name the step bl_label; `finished` pushes it, named with the seed
    bl_options = {'REGISTER'}
    __annotations__ = {
        **options({'SKIP_SAVE'}),
        "selected_gap": BoolProperty(name="Selected Gap", description="Fill only between the two "
                                     "selected keys", default=False, options={'SKIP_SAVE'}),
        "selected_bones": BoolProperty(
            name="Selected Bones", description="Fill only the selected bones; every other bone "
            "keeps its keys and curves, and the fill follows its motion", default=False,
            options={'SKIP_SAVE'}),
    }

    @classmethod
    def poll(cls, context):
        if background.running():
            cls.poll_message_set("A fill is running; wait for it, or press Esc to cancel it")
            return False
        return armature_poll(cls, context, "Select an armature with an action")

    def steps(self, context):
        """A function of `progress` that makes the fill's steps (fill.fill_steps, or
        refill.refill_steps for the whole action), the model loaded and the options read now."""
        scene, obj = context.scene, context.active_object
        o = _Options(self, scene.sar)
        model = fill_model(o)
        kwargs = fill_kwargs(o)
        span = frame_range(scene, o.range, o.frame_start, o.frame_end)
        if self.selected_gap:
            kwargs["keyframes"], span = "SELECTED", selected_gap(obj)
        if self.selected_bones:
            kwargs["only"] = selected_bones(obj)
        if span is None and kwargs["keyframes"] == "KEYED":  # the whole action: what changed
            del kwargs["keyframes"]
            return lambda progress: refill.refill_steps(obj, model=model, progress=progress,
                                                        **kwargs)
        markers = [m.frame for m in scene.timeline_markers]
        return lambda progress: fill.fill_steps(obj, model=model, frame_range=span,
                                                progress=progress, markers=markers, **kwargs)

    def execute(self, context):
        wm = context.window_manager
        wm.progress_begin(0.0, 1.0)
        try:
            result = restoring(self, context.active_object,
                               lambda: fill.run_steps(self.steps(context)(wm.progress_update)))
        finally:
            wm.progress_end()
        return {'CANCELLED'} if result is None else self.finished(context, result)

    def invoke(self, context, event):
        """From the UI: the fill in the background (blender.background), Esc cancels it."""
        if context.window is None:  # no event loop (bpy as a module): at once
            return self.execute(context)
        try:
            rig.channelbag(context.active_object)
            self.job = background.FillJob(context.active_object, self.steps(context))
        except FillError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        wm = context.window_manager
        self.timer = wm.event_timer_add(background.TICK, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0.0, 1.0)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        job = self.job
        if event.type == 'ESC' and event.value == 'PRESS':
            job.cancel()
        elif event.type != 'TIMER':  # Blender's own while the model runs; held while writing
            return {'RUNNING_MODAL'} if job.writing else {'PASS_THROUGH'}
        elif not job.tick():
            context.window_manager.progress_update(job.share)
            context.workspace.status_text_set(
                f"Fill with SAR: {100 * job.share:.0f}%   Esc to cancel")
            return {'RUNNING_MODAL'}
        self.cancel(context)
        if job.state == "done":
            return self.finished(context, job.result)
        self.report({'ERROR'} if job.state == "failed" else {'WARNING'}, job.message)
        return {'CANCELLED'}

    def cancel(self, context):
        """The operator ends (or Blender ends it, as when another file is opened)."""
        self.job.drop("Blender stopped the fill")
        context.window_manager.event_timer_remove(self.timer)
        context.window_manager.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)

    def finished(self, context, result):
        o = _Options(self, context.scene.sar)
        bpy.ops.ed.undo_push(message=undo_name(self.bl_label, o.seed, o.quality.lower()))
        baked = "; keys baked on the deform bones show once their constraints are muted" \
            if o.use_bake else ""
        self.report({'INFO'}, f"Filled {result.written} frames between {len(result.keys)} keys "
                              f"on {result.bones} bones{baked}")
        return {'FINISHED'}


class ANIM_OT_sar_map_bones(bpy.types.Operator):
    """Map the armature's bones to the model's joints by name and structure, as a list saved with the armature that the Bone Mapping panel edits"""
    bl_idname = "anim.sar_map_bones"
    bl_label = "Auto-Map Bones"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return armature_poll(cls, context, "Select an armature")

    def execute(self, context):
        arm = context.active_object.data
        found, why = rig.auto_map(context.active_object)
        rig.store_bone_map(arm, found, why)
        have, total = mapping.coverage(found)
        by_name = sum(r == "name" for r in why.values())
        self.report({'INFO'}, f"Mapped {have}/{total} joints ({by_name} by name, {have - by_name} by "
                              f"structure); edit them in Bone Mapping")
        return {'FINISHED'}


classes = (ANIM_OT_sar_fill, ANIM_OT_sar_map_bones)
register, unregister = bpy.utils.register_classes_factory(classes)
