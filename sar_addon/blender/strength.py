"""Strength per body part: how much of the fill a part takes, against how Blender's own
interpolation of the same keys would move it (0 leaves the part as Blender interpolates its
keys, 1 is the plain fill; between, rotations by SLERP and the hip position linearly).

Blender's interpolation is read from scratch copies of the curves in a temporary action, holding
exactly the keys the curve will keep, so the user's curves are never touched to find it.
"""
import bpy
import numpy as np

from ..core import rotations as rot
from ..core.channels import channels_to_quat, quat_to_channels
from ..core.mapping import PARTS
from ..core.errors import FillError
from .fcurves import KEY_FIELDS

GROUPS = {"arms": ("arm_l", "arm_r"), "legs": ("leg_l", "leg_r"), "all": tuple(PARTS)}


def parse(text):
    """{part: 0..1} from "legs=100,arm_l=50" (percent; groups arms, legs, all); one-line errors."""
    out = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        name, _, value = item.partition("=")
        name = name.strip()
        if name not in PARTS and name not in GROUPS:
            raise FillError(f"--strength: unknown part {name!r}; the parts are "
                            f"{', '.join((*PARTS, *GROUPS))}, e.g. --strength legs=100,arms=50")
        try:
            pct = float(value)
        except ValueError:
            raise FillError(f"--strength {item!r}: give a percentage, e.g. {name}=50") from None
        if not 0 <= pct <= 100:
            raise FillError(f"--strength {item!r}: the percentage must be 0 to 100")
        for part in GROUPS.get(name, (name,)):
            out[part] = pct / 100.0
    return out


def blend(rig, keys, known_vals, frames, values, strengths):
    """`values` (per mapped bone (F, C) at `frames`, as to_channels gives them) moved toward
    Blender's interpolation of the keys by each part's strength ({part: 0..1}, missing parts 1).
    `known_vals` are the keys' own values, (K, C) per bone."""
    joints = rig.model.joint_names
    part_of = {j: p for p, js in PARTS.items() for j in js}
    out = []
    for b, bone in enumerate(rig.bones):
        s = float(strengths.get(part_of[joints[bone.joint]], 1.0))
        if s >= 1.0:
            out.append(values[b])
            continue
        base = interpolated(bone, keys, known_vals[b], frames)
        out.append(base if s <= 0.0 else
                   _mix(bone, keys, known_vals[b], frames, base, values[b], s))
    return out


def _mix(bone, keys, known, frames, base, fill, s):
    """SLERP of the bone's rotation and lerp of its location from `base` to `fill` by `s`,
    back in the bone's channels continuous with the key before each gap."""
    n = bone.n_rot
    q0 = channels_to_quat(base[:, :n], bone.mode)
    q1 = channels_to_quat(fill[:, :n], bone.mode)
    q = rot.quat_slerp(q0, q1, np.full(len(frames), s))
    gap = np.searchsorted(keys, frames) - 1  # the key before each frame
    rotation = quat_to_channels(q, bone.mode, known, gap)
    if bone.mode not in ("QUATERNION", "AXIS_ANGLE"):
        idx = ["XYZ".index(a) for a in bone.mode[::-1]]
        rotation[:, idx] = rot.euler_continuity_runs(rotation[:, idx], known[:, idx], gap)
    location = base[:, n:] + (fill[:, n:] - base[:, n:]) * s
    return np.concatenate([rotation, location], axis=1)


def interpolated(bone, keys, known, frames):
    """(F, C): the bone's channels at `frames` as Blender evaluates copies of its curves holding
    the keys the fill keeps (none at `frames`, one on every key of `keys`, as write_keys does)."""
    action = bpy.data.actions.new("SAR scratch")
    try:
        cbag = new_channelbag(action)
        out = np.empty((len(frames), len(bone.curves)))
        for c, (_, _, fc, default) in enumerate(bone.curves):
            n = len(fc.keyframe_points) if fc is not None else 0
            state = {}
            for name, width, dtype in KEY_FIELDS:
                v = np.empty(n * width, dtype=dtype)
                if n:
                    fc.keyframe_points.foreach_get(name, v)
                state[name] = v.reshape(n, width)
            have = np.round(state["co"][:, 0]).astype(int)
            stay = ~np.isin(have, frames)
            copy = cbag.fcurves.new("location", index=c)
            kp = copy.keyframe_points
            kp.add(int(stay.sum()))
            for name, v in state.items():
                kp.foreach_set(name, v[stay].ravel())
            for k in np.flatnonzero(~np.isin(keys, have)):
                kp.insert(float(keys[k]), float(known[k, c]), options={'FAST'})
            copy.update()
            out[:, c] = [copy.evaluate(float(f)) for f in frames] if len(kp) else default
        return out
    finally:
        bpy.data.actions.remove(action)


def new_channelbag(action):
    """A channelbag in a new action (Blender 4.4 and later: a slot, a layer and a strip)."""
    slot = action.slots.new(id_type='OBJECT', name="Scratch")
    strip = action.layers.new("Layer").strips.new(type='KEYFRAME')
    return strip.channelbag(slot, ensure=True)
