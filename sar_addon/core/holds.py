"""Holds: between keys that (nearly) repeat a pose, a gap moves no further from its keys'
interpolation than the two keys differ.

An animator keys one pose twice to hold it. A model trained on motion capture reads two equal keys
as a cycle (a wave, a step in place) and moves between them, up to 20 cm. Here each gap's fill is
drawn toward the SLERP of its two keys (the hips' path linearly) until no joint strays from it by
more than the keys differ, which is the furthest any joint moves from one key to the other. Two
equal keys then give the key pose on every frame, near-equal keys (a moving hold) small, slow
motion, and a gap whose keys differ by more than its fill strays keeps the fill as it is. Only
keys within HOLD of each other at every joint are read as a hold: in motion capture, keys a second
or two apart that come back near one pose are mostly a motion that returns (a swing, a step in
place), and limiting those cost accuracy.
"""
import numpy as np

from . import rotations as rot
from .skeleton import forward_kinematics

ROUNDS = 4  # a blend's reach is nearly linear in its weight: a few corrections settle it
# metres: keys whose joints all lie this close are a hold; the widest that cost no accuracy on
# test clips (3 cm cost some with keys 60 frames apart; python -m model.tools.hold_tolerance)
HOLD = 0.02


def _blend(sq, sr, q, r, w):
    """SLERP (F, J, 4) and linear root (F, 3) toward the fill by weight w."""
    return rot.quat_slerp(sq, q, np.full(q.shape[:-1], w)), sr + w * (r - sr)


def limit_holds(quats, root, known, skeleton, hold=HOLD):
    """Canonical poses (quats (F, J, 4), root (F, 3)) of the Skeleton `skeleton` with each gap
    between the `known` (F,) frames whose keys lie within `hold` (m) limited as above; the known
    frames come back unchanged."""
    quats, root = np.array(quats, dtype=np.float64), np.array(root, dtype=np.float64)
    keys = np.flatnonzero(known)
    if len(keys) < 2:
        return quats, root
    at_keys = forward_kinematics(quats[keys], root[keys], skeleton)[1]
    reaches = np.linalg.norm(at_keys[1:] - at_keys[:-1], axis=-1).max(-1)  # per gap: its keys apart
    held = (reaches <= hold) & (np.diff(keys) > 1)  # gaps that may be limited
    if not held.any():
        return quats, root  # no hold: the usual fill, and no pass over its frames
    # every frame's SLERP between its keys, and both motions' joints, in one pass each
    frames = np.arange(keys[0], keys[-1] + 1)
    gap = np.clip(np.searchsorted(keys, frames, side="right") - 1, 0, len(keys) - 2)
    a, b = keys[gap], keys[gap + 1]
    w = ((frames - a) / (b - a))[:, None]
    sq = rot.quat_slerp(quats[a], quats[b], np.repeat(w, quats.shape[1], 1))
    sr = root[a] + w * (root[b] - root[a])
    pos = forward_kinematics(quats, root, skeleton)[1]
    ref = forward_kinematics(sq, sr, skeleton)[1]
    apart = np.linalg.norm(pos[frames] - ref, axis=-1).max(-1)  # (F,)
    for a, b, reach, may in zip(keys[:-1], keys[1:], reaches, held):
        inside, mine = slice(a + 1, b), slice(a + 1 - keys[0], b - keys[0])  # in quats, in sq
        if not may or apart[mine].max() <= reach:
            continue
        q, r, gq, gr, gp = quats[inside], root[inside], sq[mine], sr[mine], ref[mine]
        weight, lo = reach / apart[mine].max(), 0.0
        for _ in range(ROUNDS):
            bq, br = _blend(gq, gr, q, r, weight)
            stray = np.linalg.norm(forward_kinematics(bq, br, skeleton)[1] - gp, axis=-1).max()
            if stray <= reach:
                lo = weight
                if stray > 0.95 * reach:
                    break
            weight = weight * 0.99 * reach / max(stray, 1e-12)  # aim just inside
        quats[inside], root[inside] = _blend(gq, gr, q, r, lo)
    return quats, root
