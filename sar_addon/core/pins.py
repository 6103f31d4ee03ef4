"""Pins: a limb keyed alone between whole-pose keys stays where the animator saw it, the body
moving to meet it.

A key on one limb's bones fixes the limb's rotations, not where its end lies: that follows the hips
and spine, which the fill generates. The animator posed the limb with the body as Blender showed it
then, so that is where its end (the ankle, the wrist) must be. The hips are shifted at the pin by
the end's miss, and on the frames around it by a share that eases from nothing at the whole keys on
either side (and in and out between pins), so the body is not pulled on the frames it reaches
through no key.
"""
import numpy as np

from . import rotations as rot
from .skeleton import Skeleton, forward_kinematics

# the joint whose place a pin holds -> the limb's joints that must be keyed for a pin
LIMBS = {f"{end}_{s}": tuple(f"{j}_{s}" for j in chain) for s in "LR" for end, chain in
         (("Hand", ("UpperArm", "LowerArm", "Hand")), ("Foot", ("UpperLeg", "LowerLeg", "Foot")))}


def eased(anchors, values, frames):
    """Values (A, 3) at the sorted anchor frames, eased between neighbours (smoothstep), held
    at the first and last beyond them: (F, 3) at `frames`."""
    i = np.clip(np.searchsorted(anchors, frames, side="right") - 1, 0, len(anchors) - 2)
    u = np.clip((frames - anchors[i]) / (anchors[i + 1] - anchors[i]), 0.0, 1.0)[:, None]
    s = u * u * (3 - 2 * u)
    return values[i] + s * (values[i + 1] - values[i])


def meet_pins(quats, root, keys, pins, parents, offsets, names):
    """Canonical poses (quats (F, J, 4), root (F, 3)) with the hips shifted so that each pin's
    joint reaches its target. `keys` are the frames (indices into F) of the whole-pose keys,
    where nothing moves; `pins` [(frame, joint name, target (3,))]; pins on one frame share
    their mean miss. Only the root changes."""
    root = np.array(root, dtype=np.float64)
    if not pins:
        return np.asarray(quats, dtype=np.float64), root
    sk = Skeleton.of_model(names, parents, offsets)
    g, p = forward_kinematics(quats, root, sk)
    miss = {}
    for f, joint, target in pins:
        miss.setdefault(int(f), []).append(np.asarray(target) - p[f, list(names).index(joint)])
    at = {int(k): np.zeros(3) for k in keys}
    for f, m in miss.items():  # the root's shift in its parent's frame moves every joint by m
        top = rot.quat_conj(g[f, sk.parents[sk.root]]) if sk.parents[sk.root] >= 0 else None
        shift = np.mean(m, axis=0)
        at[f] = rot.quat_rotate(top, shift) if top is not None else shift
    anchors = np.array(sorted(at))
    root += eased(anchors, np.array([at[a] for a in anchors]), np.arange(len(root)))
    return np.asarray(quats, dtype=np.float64), root
