"""The "Fill with SAR" operator, which reads its options, calls `fill.fill_action` and reports;
and "Auto-Map Bones", which saves an editable bone mapping on the armature."""
from pathlib import Path

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty

from . import fill, mapping, rig

DEFAULT_MODEL = Path(__file__).resolve().parent / "sar_model.pt"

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
    ("PIPELINE", "Pipeline", "Coarse-to-fine generation (the paper's default)"),
    ("BINARY", "Binary", "Midpoints first, recursively"),
    ("AR", "Autoregressive", "Left to right, frame by frame"),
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


# Every stored property of a key, (name, values per key, dtype): what a failed fill puts back.
_KEY_STATE = (("co", 2, np.float32), ("handle_left", 2, np.float32), ("handle_right", 2, np.float32),
              ("interpolation", 1, np.int32), ("handle_left_type", 1, np.int32),
              ("handle_right_type", 1, np.int32), ("easing", 1, np.int32), ("type", 1, np.int32),
              ("back", 1, np.float32), ("amplitude", 1, np.float32), ("period", 1, np.float32),
              ("select_control_point", 1, bool), ("select_left_handle", 1, bool),
              ("select_right_handle", 1, bool))


def snapshot(cbag):
    """The action's curves and groups, key by key, as `restore` needs them."""
    curves = {}
    for fc in cbag.fcurves:
        n = len(fc.keyframe_points)
        state = []
        for name, width, dtype in _KEY_STATE:
            values = np.empty(n * width, dtype=dtype)
            fc.keyframe_points.foreach_get(name, values)
            state.append((name, values))
        curves[fc.data_path, fc.array_index] = (n, state)
    return curves, {g.name for g in cbag.groups}


def restore(cbag, saved):
    """Put the action back exactly as `snapshot` saw it: a fill that fails, at any point, leaves
    no trace (curves it created are removed, keys it added, moved or changed are reset)."""
    curves, groups = saved
    for fc in list(cbag.fcurves):
        if (fc.data_path, fc.array_index) not in curves:
            cbag.fcurves.remove(fc)
            continue
        n, state = curves[fc.data_path, fc.array_index]
        kp = fc.keyframe_points
        for i in reversed(range(n, len(kp))):
            kp.remove(kp[i], fast=True)
        kp.add(n - len(kp))
        for name, values in state:
            kp.foreach_set(name, values)
        fc.update()
    for g in [g for g in cbag.groups if g.name not in groups]:
        cbag.groups.remove(g)


def armature_poll(cls, context, message):
    ob = context.active_object
    if ob is None or ob.type != 'ARMATURE':
        cls.poll_message_set(message)
        return False
    return True


def graph_name(graph, smooth):
    if graph == "PIPELINE":
        return "pipeline" if smooth else "pipeline_nosmooth"
    return graph.lower()


class ANIM_OT_sar_fill(bpy.types.Operator):
    """Generate the frames between the armature's keys with the SAR model"""
    bl_idname = "anim.sar_fill"
    bl_label = "Fill with SAR"
    bl_options = {'REGISTER', 'UNDO'}

    keyframes: EnumProperty(name="Keyframes", items=KEYFRAME_ITEMS, default="KEYED")
    range: EnumProperty(name="Range", items=RANGE_ITEMS, default="KEYS")
    frame_start: IntProperty(name="Frame Start", default=1)
    frame_end: IntProperty(name="Frame End", default=250)
    key_every: IntProperty(name="Key Every", description="Frames between keys for Every Nth Frame",
                           default=10, min=1)
    spacing: IntProperty(name="Keyframe Spacing",
                         description="Frames between the pipeline's first-stage keyframes",
                         default=8, min=1, max=64)
    smooth: BoolProperty(name="Smooth", description="Run the smoothing pass after generation",
                         default=True)
    graph: EnumProperty(name="Graph", items=GRAPH_ITEMS, default="PIPELINE")
    step: IntProperty(name="Step", description="Key every Nth generated frame", default=1, min=1)
    model_path: StringProperty(name="Model", description="TorchScript model; empty for the bundled one",
                               subtype='FILE_PATH', default="")

    @classmethod
    def poll(cls, context):
        return armature_poll(cls, context, "Select an armature with an action")

    def execute(self, context):
        scene = context.scene
        wm = context.window_manager
        try:
            cbag = rig.channelbag(context.active_object)
        except fill.FillError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        saved = snapshot(cbag)
        wm.progress_begin(0.0, 1.0)
        try:
            model = fill.load_model(bpy.path.abspath(self.model_path) if self.model_path
                                    else DEFAULT_MODEL)
            result = fill.fill_action(
                context.active_object, model=model, keyframes=self.keyframes,
                frame_range=frame_range(scene, self.range, self.frame_start, self.frame_end),
                key_every=self.key_every, step=self.step, graph=graph_name(self.graph, self.smooth),
                spacing=self.spacing, progress=wm.progress_update,
                markers=[m.frame for m in scene.timeline_markers])
        except Exception as e:  # a FillError is expected; anything else is a bug, still undone
            restore(cbag, saved)
            self.report({'ERROR'}, str(e) if isinstance(e, fill.FillError) else
                        f"the fill failed ({type(e).__name__}: {e}); the action is unchanged. "
                        f"Please report this")
            return {'CANCELLED'}
        finally:
            wm.progress_end()
        self.report({'INFO'}, f"Filled {result.written} frames between {len(result.keys)} keys "
                              f"on {result.bones} bones")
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
