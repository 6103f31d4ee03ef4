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
from .mapping import PARTS
from .skeleton import forward_kinematics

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


def meet_pins(quats, root, keys, pins, sk):
    """Canonical poses (quats (F, J, 4), root (F, 3)) with the hips shifted so that each pin's
    joint reaches its target. `keys` are the frames (indices into F) of the whole-pose keys,
    where nothing moves; `pins` [(frame, joint name, target (3,))]; pins on one frame share
    their mean miss; `sk` the Skeleton. Only the root changes."""
    root = np.array(root, dtype=np.float64)
    if not pins:
        return np.asarray(quats, dtype=np.float64), root
    names = sk.names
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


def pin_targets(sk, frames, quats, root, known, fixed=()):
    """[(frame, end joint, target)] of each limb (LIMBS) keyed alone on one of the partly known
    `frames` (P,) whose hips' place is not known: the limb's end where the pose shown then
    (quats (P, J, 4), root (P, 3) of the Skeleton `sk`) puts it. Alone: no bone outside the
    limb's part (mapping.PARTS) is keyed there, so two arms keyed together, or an arm with the
    spine, are staggered keys (timing), not a pin (a place). `known` (P, J + 1); the `fixed`
    joints (given on every frame) are not keys."""
    names = list(sk.names)
    part_of = {j: set(js) for js in PARTS.values() for j in js}
    pos = forward_kinematics(quats, root, sk)[1]
    out = []
    for i, f in enumerate(frames):
        if known[i, -1]:
            continue
        keyed = {names[j] for j in np.flatnonzero(known[i, :-1]) if j not in set(fixed)}
        for end, limb in LIMBS.items():
            if set(limb) <= keyed <= part_of[end]:
                out.append((int(f), end, pos[i, names.index(end)]))
    return out
