"""Skeleton, forward kinematics and left/right mirroring in plain numpy.

A motion is (quats (..., J, 4) local rotations, root (..., 3) metres): the translation of
joint `skeleton.root` in its parent's frame; every other joint translates by its rest offset.
"""
import re
from dataclasses import dataclass

import numpy as np

from . import rotations as rot

# Patterns whose L/R part names a side; a name pairs with its swap only if that name exists.
_SIDE_PATTERNS = (
    r"(?<=[_.\-: ])[LlRr]$",          # Hand_L, hand.l, Hand-R
    r"^[LlRr](?=[_.\-: ])",           # L_Hand, r.hand
    r"Left|Right|left|right|LEFT|RIGHT",
    r"^[lr](?=[A-Za-z])",             # lShoulder, rhumerus
    r"^[LR](?=[A-Z])",                # LHand
    r"(?<=[a-z])[LR]$",               # HandL
)
_SWAP = {"L": "R", "R": "L", "l": "r", "r": "l", "Left": "Right", "Right": "Left",
         "left": "right", "right": "left", "LEFT": "RIGHT", "RIGHT": "LEFT"}


@dataclass(frozen=True, eq=False)
class Skeleton:
    names: tuple          # J joint names
    parents: np.ndarray   # (J,) int, -1 for a root
    offsets: np.ndarray   # (J, 3) metres, rest translation in the parent's frame
    root: int             # the joint whose translation is the trajectory

    def __post_init__(self):
        bad = [j for j, p in enumerate(self.parents) if p >= j]
        if bad:
            raise ValueError(f"joint {self.names[bad[0]]!r} comes before its parent; "
                             f"order joints depth-first as a BVH file does")

    @classmethod
    def of_model(cls, names, parents, offsets):
        """A model's skeleton (its joint names, parents and offsets), rooted at its Hips."""
        return cls(names=tuple(names), parents=np.asarray(parents), offsets=np.asarray(offsets),
                   root=list(names).index("Hips"))

    @classmethod
    def from_bvh(cls, bvh, scale=0.01):
        """`scale` converts file units to metres (0.01 for centimetres)."""
        with_pos = [j for j, c in enumerate(bvh.channels) if "Xposition" in c]
        if not with_pos:
            raise ValueError("no joint has position channels, so no joint carries the trajectory")
        span = np.ptp(bvh.positions[:, with_pos], axis=0).max(axis=-1) if len(bvh.positions) \
            else np.zeros(len(with_pos))
        moving = [j for j, s in zip(with_pos, span) if s > 1e-6]
        return cls(names=tuple(bvh.names), parents=np.asarray(bvh.parents, dtype=int),
                   offsets=np.asarray(bvh.offsets, dtype=np.float64) * scale,
                   root=(moving or with_pos)[0])

    @property
    def body(self):
        inside = np.zeros(len(self.names), dtype=bool)
        inside[self.root] = True
        for j in range(self.root + 1, len(self.names)):
            inside[j] = self.parents[j] >= 0 and inside[self.parents[j]]
        return np.flatnonzero(inside)

    @property
    def mirror_pairs(self):
        index = {n: j for j, n in enumerate(self.names)}
        pairs = np.arange(len(self.names))
        for j, name in enumerate(self.names):
            for pattern in _SIDE_PATTERNS:
                other = re.sub(pattern, lambda m: _SWAP[m.group(0)], name, count=1)
                if other != name and other in index:
                    pairs[j] = index[other]
                    break
        return np.where(pairs[pairs] == np.arange(len(pairs)), pairs, np.arange(len(pairs)))

    @property
    def lateral_axis(self):
        """The axis where most paired offsets have opposite signs, weighted by their size.

        Offsets are in parent frames, so this is the world's lateral axis only where bone frames
        agree with the world; on Bandai it is x, which the clips confirm (left and right joints
        differ mostly along world x).
        """
        pairs = self.mirror_pairs
        sides = np.flatnonzero(pairs != np.arange(len(pairs)))
        if not len(sides):
            raise ValueError("no left/right joint pairs found by name (e.g. Hand_L/Hand_R)")
        a, b = self.offsets[sides], self.offsets[pairs[sides]]
        weight = np.where(a * b < 0, np.abs(a) + np.abs(b), 0.0).sum(axis=0)
        return int(np.argmax(weight))


def forward_kinematics(quats, root, skeleton):
    """World rotations (..., J, 4) and positions (..., J, 3); loops over joints only."""
    quats = np.asarray(quats, dtype=np.float64)
    root = np.asarray(root, dtype=np.float64)
    lead = np.broadcast_shapes(quats.shape[:-2], root.shape[:-1])
    J = len(skeleton.names)
    g = np.empty(lead + (J, 4))
    p = np.empty(lead + (J, 3))
    for j in range(J):
        t = root if j == skeleton.root else skeleton.offsets[j]
        parent = skeleton.parents[j]
        if parent < 0:
            g[..., j, :] = quats[..., j, :]
            p[..., j, :] = t
        else:
            g[..., j, :] = rot.quat_mul(g[..., parent, :], quats[..., j, :])
            p[..., j, :] = p[..., parent, :] + rot.quat_rotate(g[..., parent, :], t)
    return g, p


# Diagonals of the candidate local reflections: along x, y, z, and the point inversion -I
# (what a "behaviour" mirror of a rig gives its side limbs, so preferred after the parent's).
_REFLECTIONS = np.array([[-1.0, 1, 1], [1, -1, 1], [1, 1, -1], [-1, -1, -1]])
_INVERSION = 3


def _local_reflections(skeleton, world_axis):
    """Per joint, the index into _REFLECTIONS of its local reflection A_j (A_j maps each
    child's offset onto its counterpart's), and the residual (metres) of that fit.

    Bandai bone frames differ between sides (a left arm's bone axis is +x, a right arm's -x),
    so one world reflection is not enough: each joint needs its own local reflection. Offsets
    only constrain it up to a half turn about the bone; ties keep the parent's reflection, then
    the inversion, which matched the Bandai clips' statistics (measured on run and walk
    clips: mirrored local rotations within ~10 degrees of the originals on average). A joint
    and its counterpart share their reflection, which makes mirroring twice exact.
    """
    pairs, parents, off = skeleton.mirror_pairs, skeleton.parents, skeleton.offsets
    J = len(parents)
    chosen = np.full(J, -1)
    residual = np.zeros(J)
    for j in range(J):
        if chosen[j] >= 0:
            continue
        err = np.zeros(len(_REFLECTIONS))
        for side in {j, pairs[j]}:
            for c in np.flatnonzero(parents == side):
                if c != skeleton.root:
                    err += np.linalg.norm(_REFLECTIONS * off[c] - off[pairs[c]], axis=-1) ** 2
        err = np.sqrt(err / 2 if pairs[j] != j else err)
        fits = err <= err.min() + 1e-4
        inherited = world_axis if parents[j] < 0 else chosen[parents[j]]
        best = next((k for k in (inherited, _INVERSION) if fits[k]), int(np.argmin(err)))
        chosen[j] = chosen[pairs[j]] = best
        residual[j] = residual[pairs[j]] = err[best]
    return chosen, residual


def _lead_sign(q):
    """(..., 1) sign of the first nonzero component, +1 for a zero vector."""
    first = np.take_along_axis(q, np.argmax(q != 0, axis=-1)[..., None], axis=-1)
    return np.where(first < 0, -1.0, 1.0)


def mirror_map(skeleton, axis=None, tol=0.01):
    """The left/right mirror of `skeleton` as per-joint tables: (pairs (J,), sign (J, 4),
    turn (J, 4), root factor (3,)), so that a mirrored pose is quat_mul(q[pairs] * sign, turn)
    per joint and root * factor. The model applies the same tables in torch.

    With the world reflection M, a world rotation G maps to M G_pair A; per joint that is
    L'_j = A_p L_pair(j) A_j, with A_p the parent's local reflection (M above the top joint),
    and root' = A_p root: sign flips and products with basis quaternions only.
    `axis` defaults to `skeleton.lateral_axis`, a vote over offsets; pass the world's lateral
    axis where bone frames make that vote wrong (for Bandai it is right: x).
    `tol` (metres) bounds the skeleton's asymmetry; beyond it mirroring would distort the pose.
    """
    pairs, parents, J = skeleton.mirror_pairs, skeleton.parents, len(skeleton.names)
    if np.any(np.where(parents >= 0, pairs[np.maximum(parents, 0)], -1) != parents[pairs]):
        raise ValueError("left/right joints found by name have parents that are not "
                         "counterparts; the hierarchy is not symmetric")
    if pairs[skeleton.root] != skeleton.root:
        raise ValueError(f"the root joint {skeleton.names[skeleton.root]!r} has a left/right "
                         f"counterpart by name; the trajectory joint must be central")
    world = skeleton.lateral_axis if axis is None else axis
    chosen, residual = _local_reflections(skeleton, world)
    top = np.flatnonzero(parents < 0)
    residual[top] = np.maximum(residual[top], np.linalg.norm(
        _REFLECTIONS[world] * skeleton.offsets[top] - skeleton.offsets[pairs[top]], axis=-1))
    worst = int(np.argmax(residual))
    if residual[worst] > tol:
        raise ValueError(f"skeleton is not left/right symmetric: offsets below "
                         f"{skeleton.names[worst]!r} miss their mirrored counterparts by "
                         f"{residual[worst]:.4f} m (tol {tol} m); fix the rest pose or raise tol")

    a_j = _REFLECTIONS[chosen]                                                   # (J, 3)
    a_p = _REFLECTIONS[np.where(parents >= 0, chosen[np.maximum(parents, 0)], world)]
    # A R A^-1 for a reflection A turns R's axis u into det(A) A u = -A u
    sign = np.concatenate([np.ones((J, 1)), -a_p], axis=1)                       # (J, 4)
    # A_p A_j is diagonal with det +1: the identity or a half turn about its +1 axis
    d = a_p * a_j
    turn = np.zeros((J, 4))
    identity = d.min(axis=1) > 0
    turn[identity, 0] = 1.0
    turn[np.flatnonzero(~identity), 1 + np.argmax(d[~identity], axis=1)] = 1.0
    return pairs, sign, turn, a_p[skeleton.root]


def mirror(quats, root, skeleton, axis=None, tol=0.01):
    """Left/right mirror: reflect the world along `axis` and swap sides (mirror_map's tables).
    Each output quaternion takes the sign of its source's first nonzero component (the lift
    of a half turn squares to -1), so mirror(mirror(m)) == m exactly."""
    pairs, sign, turn, factor = mirror_map(skeleton, axis, tol)
    src = np.asarray(quats, dtype=np.float64)[..., pairs, :]
    out_q = rot.quat_mul(src * sign, turn)
    out_q = out_q * (_lead_sign(out_q) * _lead_sign(src))
    return out_q, np.asarray(root, dtype=np.float64) * factor
