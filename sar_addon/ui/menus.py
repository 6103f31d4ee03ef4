"""The fill where animators pick keys: the Key menus of the Dope Sheet and the Graph Editor, the
right-click menus of the Dope Sheet (and so the Timeline, one of its modes), the Graph Editor and
pose mode, each with "Fill with SAR", "Fill Selected Gap" and "Fill Selected Bones"."""
import bpy
import numpy as np

from ..blender import controls, rig
from ..core.errors import FillError

FILL = "anim.sar_fill"
MENUS = ("DOPESHEET_MT_key", "GRAPH_MT_key", "DOPESHEET_MT_context_menu", "GRAPH_MT_context_menu",
         "VIEW3D_MT_pose_context_menu")


def selected_gap(obj):
    """(first, last) frame of the selected keys on the mapped bones (a control rig's controls),
    which must lie on exactly two frames with at least one frame between them."""
    names = controls.keyed_bones(obj)
    frames = set()
    for fc in rig.channelbag(obj).fcurves:
        if not fc.data_path.startswith('pose.bones["') or \
                fc.data_path.split('"')[1] not in names:
            continue
        n = len(fc.keyframe_points)
        co, sel = np.empty(2 * n, dtype=np.float32), np.empty(n, dtype=bool)
        fc.keyframe_points.foreach_get("co", co)
        fc.keyframe_points.foreach_get("select_control_point", sel)
        frames.update(np.round(co[0::2][sel]).astype(int).tolist())
    frames = sorted(frames)
    if len(frames) != 2:
        found = f"frames {', '.join(map(str, frames[:6]))}" if frames else "no frame"
        raise FillError(f"Fill Selected Gap needs keys selected on exactly two frames, not {found}; "
                        f"select the keys at both ends of the gap")
    if frames[1] - frames[0] < 2:
        raise FillError(f"the selected keys at frames {frames[0]} and {frames[1]} are next to each "
                        f"other; there is nothing between them to fill")
    return frames[0], frames[1]


def selected_bones(obj):
    """Names of the armature's selected bones (Fill Selected Bones), or the one-line error."""
    names = {pb.name for pb in obj.pose.bones
             if (pb.select if hasattr(pb, "select") else pb.bone.select)}  # 5.0: on the pose bone
    if not names:
        raise FillError("Fill Selected Bones needs bones selected in pose mode; select the bones "
                        "to fill")
    return names


def draw_fill(self, context):
    layout = self.layout
    layout.separator()
    layout.operator(FILL, icon='IPO_EASE_IN_OUT')
    layout.operator(FILL, text="Fill Selected Gap").selected_gap = True
    layout.operator(FILL, text="Fill Selected Bones").selected_bones = True


def register():
    for name in MENUS:
        getattr(bpy.types, name).append(draw_fill)


def unregister():
    for name in MENUS:
        getattr(bpy.types, name).remove(draw_fill)
