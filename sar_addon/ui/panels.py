"""The SAR tab of the 3D Viewport's sidebar: fill options, the button, what is found, and the
bone mapping, which is saved with the armature once edited."""
import os

import bpy
from bpy.props import CollectionProperty, PointerProperty, StringProperty

from ..blender import controls, rig
from ..core import mapping
from ..core.errors import FillError
from ..core.models import load_model
from . import live, operators, preferences


class SARSettings(bpy.types.PropertyGroup):
    # the fill's options, which the operator reads, and Live Fill's
    __annotations__ = {**operators.options(), **live.settings()}


STATUS = {}  # (what the lines depend on) -> lines: computed once per change, not per redraw


def cached_status(obj, model_path):
    """status_lines, recomputed only when the torch found, the model file (path and time), the
    object, its bones or its saved mapping change."""
    path = bpy.path.abspath(model_path) if model_path else str(operators.DEFAULT_MODEL)
    try:
        mtime = os.stat(path).st_mtime
    except OSError:
        mtime = None
    key = (id(preferences.torch_found()), path, mtime)
    if obj is not None and obj.type == 'ARMATURE':
        bones = tuple((b.name, b.parent and b.parent.name) for b in obj.data.bones)
        saved = tuple((r.joint, r.bone) for r in getattr(obj.data, "sar_bone_map", ()))
        key += (obj.name, obj.data.name, bones, saved)
    if key not in STATUS:
        STATUS.clear()
        STATUS[key] = status_lines(obj, model_path)
    return STATUS[key]


def status_lines(obj, model_path):
    """Lines for the panel: torch, model and bone mapping, each found or not and why."""
    lines = []
    torch = preferences.torch_found()
    if torch is None:
        lines.append(("ERROR", preferences.missing_text()))
    else:
        lines.append(("CHECKMARK", torch.label))
        try:
            model = load_model(bpy.path.abspath(model_path) if model_path else operators.DEFAULT_MODEL)
            lines.append(("CHECKMARK", f"Model {model.version}"))
        except FillError as e:
            lines.append(("ERROR", str(e)))
    if obj is not None and obj.type == 'ARMATURE':
        try:
            table = controls.find_table(obj)
            found = rig.bone_map(obj) if table is None else \
                {j: b for j, b, _ in controls.mapping_rows(obj) if b}
        except FillError as e:
            return lines + [("ERROR", str(e))]
        if table is not None:
            lines.append(("CON_ARMATURE", f"Controls keyed through {table[0].name}"))
        have, total = mapping.coverage(found)
        missing = mapping.missing_core(found)
        lines.append(("ERROR" if missing else "ARMATURE_DATA",
                      f"Bones mapped: {have}/{total}" + (f", missing {', '.join(missing)}" if missing else "")))
    return lines


class VIEW3D_PT_sar(bpy.types.Panel):
    bl_label = "SAR Inbetween"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "SAR"

    def draw(self, context):
        s = context.scene.sar
        layout = self.layout
        layout.use_property_split = True
        layout.prop(s, "keyframes")
        if s.keyframes == "EVERY":
            layout.prop(s, "key_every")
        layout.prop(s, "range")
        if s.range == "CUSTOM":
            layout.prop(s, "frame_start")
            layout.prop(s, "frame_end")
        layout.prop(s, "graph")
        layout.prop(s, "quality")
        if s.graph in {"PAIRS", "PIPELINE"}:
            layout.prop(s, "spacing")
        layout.prop(s, "use_foot_lock")
        layout.prop(s, "use_key_reduction")
        if s.use_key_reduction:
            layout.prop(s, "tolerance_degrees")
            layout.prop(s, "tolerance_mm")
        else:
            layout.prop(s, "step")
        layout.prop(s, "model_path")
        layout.prop(s, "use_bake")
        col = layout.column(heading="Strength", align=True)
        for part in operators.STRENGTH_LABELS:
            col.prop(s, f"strength_{part}", slider=True)
        layout.operator(operators.ANIM_OT_sar_fill.bl_idname, icon='IPO_EASE_IN_OUT')
        layout.operator(operators.ANIM_OT_sar_fill.bl_idname, text="Fill Selected Gap").selected_gap = True
        layout.prop(s, "seed")
        row = layout.row(align=True)
        row.operator("anim.sar_next_variation", icon='FILE_REFRESH')
        row.operator("anim.sar_next_variation", text="Selected Gap").selected_gap = True
        layout.prop(s, "live_fill", icon='REC')
        if s.live_message:
            layout.label(text=s.live_message, icon='ERROR')
        col = layout.column(align=True)
        for icon, text in cached_status(context.active_object, s.model_path):
            col.label(text=text, icon=icon)


def _bone_edited(row, context):
    row.reason = "edited" if row.bone else ""


class SARBoneLink(bpy.types.PropertyGroup):
    joint: StringProperty(name="Joint", description="The model's joint")
    bone: StringProperty(name="Bone", description="The armature's bone that carries this joint",
                         update=_bone_edited)
    reason: StringProperty(name="Reason", description="Why this bone: by its name, by the "
                           "armature's structure, or edited by hand")


class VIEW3D_PT_sar_bones(bpy.types.Panel):
    bl_label = "Bone Mapping"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "SAR"
    bl_parent_id = "VIEW3D_PT_sar"
    bl_options = {'DEFAULT_CLOSED'}

    @classmethod
    def poll(cls, context):
        ob = context.active_object
        return ob is not None and ob.type == 'ARMATURE'

    def draw(self, context):
        layout = self.layout
        arm = context.active_object.data
        col = layout.column(align=True)
        table = controls.find_table(context.active_object)
        if table is not None:  # read from the deform chains, written on the controls
            col.label(text=f"Control table {table[0].name}: deform bones read, controls written")
            for joint, bone, writes in controls.mapping_rows(context.active_object):
                box = col.box().column(align=True)
                box.label(text=f"{joint}: {bone or '-'}")
                box.label(text=writes)
            return
        if not arm.sar_bone_map:
            col.label(text="Automatic, by bone names and structure:")
            for joint, bone, reason in rig.mapping_rows(context.active_object):
                split = col.split(factor=0.75)
                split.label(text=f"{joint}: {bone or '-'}")
                split.label(text=reason)
            layout.operator(operators.ANIM_OT_sar_map_bones.bl_idname, text="Edit Mapping", icon='GREASEPENCIL')
            return
        for row in arm.sar_bone_map:
            split = col.split(factor=0.75)
            split.prop_search(row, "bone", arm, "bones", text=row.joint)
            split.label(text=row.reason)
        layout.operator(operators.ANIM_OT_sar_map_bones.bl_idname, icon='FILE_REFRESH')


classes = (SARSettings, SARBoneLink, VIEW3D_PT_sar, VIEW3D_PT_sar_bones)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    bpy.types.Scene.sar = PointerProperty(type=SARSettings)
    bpy.types.Armature.sar_bone_map = CollectionProperty(type=SARBoneLink)


def unregister():
    del bpy.types.Armature.sar_bone_map
    del bpy.types.Scene.sar
    _unregister()
