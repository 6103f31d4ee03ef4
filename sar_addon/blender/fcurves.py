"""The F-curves of an armature's action: its channelbag (5.0 layered actions and 4.5's), new curves,
and every stored field of a key, which a failed fill, strength and Key Reduction read and put back."""
import numpy as np
from bpy_extras import anim_utils

from ..core.sequence import FillError

# Every stored property of a key, (name, values per key, dtype): what a failed fill puts back.
KEY_FIELDS = (("co", 2, np.float32), ("handle_left", 2, np.float32), ("handle_right", 2, np.float32),
              ("interpolation", 1, np.int32), ("handle_left_type", 1, np.int32),
              ("handle_right_type", 1, np.int32), ("easing", 1, np.int32), ("type", 1, np.int32),
              ("back", 1, np.float32), ("amplitude", 1, np.float32), ("period", 1, np.float32),
              ("select_control_point", 1, bool), ("select_left_handle", 1, bool),
              ("select_right_handle", 1, bool))
KEY_TYPES = ("KEYFRAME", "BREAKDOWN", "MOVING_HOLD", "EXTREME", "JITTER", "GENERATED")
GENERATED = KEY_TYPES.index("GENERATED")  # the type of the keys a fill writes (Blender's own)


def snapshot(cbag):
    """The action's curves and groups, key by key, as `restore` needs them."""
    curves = {}
    for fc in cbag.fcurves:
        n = len(fc.keyframe_points)
        state = []
        for name, width, dtype in KEY_FIELDS:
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



def channelbag(obj):
    """The F-curve container of obj's action: a 5.0 channelbag, or a 4.5 legacy action."""
    adt = obj.animation_data
    action = adt.action if adt else None
    if action is None:
        raise FillError(f"armature {obj.name!r} has no action; key at least two poses first")
    if action.library is not None:
        raise FillError(f"action {action.name!r} is linked from {action.library.filepath}; "
                        f"make it local (Object > Relations > Make Local) before filling")
    if getattr(action, "is_action_legacy", False):
        return action
    cbag = anim_utils.action_get_channelbag_for_slot(action, adt.action_slot)  # in 4.5 too
    if cbag is None:
        raise FillError(f"action {action.name!r} has no channels for {obj.name!r}'s slot; "
                        f"key at least two poses first")
    return cbag


def new_curve(cbag, path, index, group):
    try:
        return cbag.fcurves.new(path, index=index, group_name=group)
    except TypeError:  # Blender 4.5 channelbags and legacy actions: no group_name
        fc = cbag.fcurves.new(path, index=index)
        grp = cbag.groups.get(group) or cbag.groups.new(group)
        fc.group = grp
        return fc
