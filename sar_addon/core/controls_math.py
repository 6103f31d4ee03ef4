"""The numpy half of solving a control rig (blender/control_solve.py moves the controls): a deform
chain's description, where a filled frame puts each limb's joints, the motion each chain is
about to make, and the small rotations these need, written out in closed form because a fill
calls them thousands of times and numpy's general routines (LAPACK's above all) cost far more
on one small matrix."""
from dataclasses import dataclass

import numpy as np


@dataclass
class Chain:
    joint: int            # canonical joint index
    bones: list           # the deform chain, first segment first
    twist: str            # the bone whose roll is the joint's (the last segment by default)
    rest: np.ndarray      # (3, 3) chain rest rotation, armature axes
    head: np.ndarray      # (3,) rest head, armature space
    parent: int           # index of the nearest mapped ancestor chain, -1 at the hips


def offset(chains, k):
    """Chain k's rest head in its parent chain's rest frame (armature units)."""
    c = chains[k]
    p = chains[c.parent]
    return p.rest.T @ (c.head - p.head)


def segment_lengths(chains, limbs, H):
    """{chain: its segment's length now over its rest length} for each limb's middle and end
    joints (`limbs`: (upper, middle, end) chain indices), at the chains' heads H."""
    out = {}
    for upper, middle, end in limbs:
        for k, p in ((middle, upper), (end, middle)):
            out[k] = np.linalg.norm(H[k] - H[p]) / max(np.linalg.norm(offset(chains, k)), 1e-12)
    return out


def positions(chains, limbs, targets, hips, H, lengths):
    """Where the hips' head belongs, and each limb's middle and end joints: carried from the
    limb's evaluated root by the filled rotations (where an IK end control goes), each segment
    as long as `lengths` makes it. Rigify's IK stretches or squashes a limb a little (ik_stretch
    0.1) and its keys hold that length, so the filled bend is kept and the end follows the
    length, rather than the bend changing by degrees at a key."""
    want = H.copy()
    want[0] = hips
    for upper, middle, end in limbs:
        want[middle] = H[upper] + targets[upper] @ offset(chains, middle) * lengths[middle]
        want[end] = want[middle] + targets[middle] @ offset(chains, end) * lengths[end]
    return want


def predict(chains, ends, R, H, targets, want, root_move):
    """{chain or -2 (the root control): (4, 4) world motion it is about to make}, parents first,
    each head carried by its parent chain's motion (the hips and the chains in `ends` to
    `want`), so that a control can be moved as its parent will be, not as it is, and a chain of
    FK controls lands in one evaluation rather than one per level."""
    out = {-2: np.eye(4), -1: np.eye(4)}
    out[-2][:3, 3] = root_move
    for k, c in enumerate(chains):
        now, goal = np.eye(4), np.eye(4)
        now[:3, :3], now[:3, 3] = R[k], H[k]
        goal[:3, :3] = targets[k]
        if c.parent < 0 or k in ends:
            goal[:3, 3] = want[k]
        else:
            goal[:3, 3] = out[c.parent][:3, :3] @ H[k] + out[c.parent][:3, 3]
        out[k] = goal @ affine_inverse(now)
    return out


def cross(a, b):
    """a x b for two 3-vectors (numpy's general cross costs 30 times more)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def affine_inverse(m):
    """The inverse of an affine (4, 4) matrix, in closed form: LAPACK's for one small matrix
    costs milliseconds when its threads wait on a busy machine, thousands of times a fill."""
    a, out = m[:3, :3], np.eye(4)
    adj = np.array([cross(a[:, 1], a[:, 2]), cross(a[:, 2], a[:, 0]),
                    cross(a[:, 0], a[:, 1])])
    out[:3, :3] = adj / (a[:, 0] @ adj[0])
    out[:3, 3] = -out[:3, :3] @ m[:3, 3]
    return out


def orthonormal(m):
    """The rotation nearest to m (a bone's pose may carry the stretch of Rigify's IK)."""
    u, _, vt = np.linalg.svd(m)
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    return r


def aim(R, direction):
    """R turned the least way so that its Y axis points along `direction`."""
    y, d = R[:, 1], direction / max(np.linalg.norm(direction), 1e-12)
    axis = cross(y, d)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return R
    return axis_rotation(axis / s, np.arctan2(s, y @ d)) @ R


def across(v, axis):
    """v less its part along the unit `axis`."""
    return v - (v @ axis) * axis


def turn(axis, now, goal):
    """The rotation about `axis` that takes direction `now` to `goal` (both across it)."""
    return axis_rotation(axis, np.arctan2(axis @ cross(now, goal), now @ goal))


def axis_rotation(axis, angle):
    """(3, 3) rotation by `angle` about the unit `axis` (Rodrigues)."""
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def rotation_angle(R):
    """The angle of a rotation matrix, accurate near zero (unlike the trace's arccos)."""
    s = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    return float(np.arctan2(s, (np.trace(R) - 1.0) / 2.0))
