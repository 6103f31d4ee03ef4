"""Clips of other libraries carried to the canonical skeleton, the way the add-on carries a user's rig.

A BVH on another skeleton (CMU's dance set: a Daz-style 43-joint rig at 120 fps) goes through the
add-on's own numpy code: `mapping.auto_map` finds the canonical joints among the file's joints (by
name and structure, on the bones Blender's BVH importer would build), `retarget.alignments` turns
the canonical rest onto the file's rest (its offsets with zero rotations), and each pose maps as in
`sar_addon/blender/rig.py`'s `Rig.to_canonical`: G_j = W_j A_j with W_j the file joint's world
rotation (its rest rotation is the identity), unmapped joints turning with their parent, and the
hips' position scaled by the canonical legs' length over the file's. Then it is resampled to the
model's rate (`sequence.resample_quats`). The file's axes are the canonical ones (Y up), as
Blender's importer reads them.

Two things differ from a rig imported into Blender. Each End Site becomes a joint of its own (a
bone from the joint to the site), so that a foot whose toes are only an End Site (the Daz rig's)
still has a toe to be aligned by: without it the foot turns as the shin and points 22 to 24 degrees
off the file's. And the first LEAD_IN seconds are dropped: the CMU conversions ramp from a T-pose
into the capture there (the ankles 25 cm below the floor in the first frame of martial_08).

What the map leaves apart is the floor: the canonical body's ankles sit higher over its soles than
a Daz rig's (6.5 cm against 1.6), and the dance files' floors are not all at zero, so each clip is
raised or lowered to stand as the Bandai clips stand (`floor_lift`).
"""
import numpy as np

from sar_addon.core import mapping, retarget, rotations as rot
from sar_addon.core.bvh import BVH
from sar_addon.core.sequence import resample_quats
from sar_addon.core.skeleton import Skeleton, forward_kinematics

# The height of the lower toe joint over the floor that the Bandai clips stand on 95 % of the time
# (its 5th percentile per clip: median 0.0425 m, 10-90 % of 53 dataset-1 clips 0.0420-0.0427 m)
TOE_FLOOR = 0.0425
TOES = ("Toes_L", "Toes_R")
LEAD_IN = 0.05  # seconds: 6 frames at 120 fps, where the ramp takes 4 to 5
LEGS = (("UpperLeg_L", "LowerLeg_L", "Foot_L"), ("UpperLeg_R", "LowerLeg_R", "Foot_R"))


def with_end_sites(bvh):
    """A copy of `bvh` whose End Sites are joints named JOINT.end (no channels, no rotation), after
    the file's joints."""
    ends = sorted(bvh.end_sites)
    if not ends:
        return bvh
    F = len(bvh.rotations)
    rotations = np.concatenate([bvh.rotations, np.tile([1.0, 0, 0, 0], (F, len(ends), 1))], 1)
    site = np.array([bvh.end_sites[j] for j in ends])
    positions = np.concatenate([bvh.positions, np.broadcast_to(site, (F,) + site.shape)], 1)
    return BVH(names=list(bvh.names) + [f"{bvh.names[j]}.end" for j in ends],
               parents=np.concatenate([bvh.parents, ends]).astype(int),
               offsets=np.concatenate([bvh.offsets, site]), channels=list(bvh.channels) + [()] * len(ends),
               end_sites={}, frame_time=bvh.frame_time, rotations=rotations, positions=positions)


def rest_heads(bvh):
    """(J, 3) joint positions at rest (offsets, zero rotations), file units."""
    heads = np.zeros((len(bvh.names), 3))
    for j, p in enumerate(bvh.parents):
        heads[j] = bvh.offsets[j] + (heads[p] if p >= 0 else 0.0)
    return heads


def bones(bvh):
    """(name, parent name, head, tail) per joint, as Blender's BVH importer builds the bones: the
    tail at the End Site, the only child's head or the children's mean head, 0.1 up if that leaves
    no length. What `mapping.auto_map` reads from an armature."""
    heads = rest_heads(bvh)
    out = []
    for j, name in enumerate(bvh.names):
        kids = np.flatnonzero(bvh.parents == j)
        if j in bvh.end_sites:
            tail = heads[j] + bvh.end_sites[j]
        elif len(kids):
            tail = heads[kids].mean(axis=0)
        else:
            tail = heads[j].copy()
        if np.linalg.norm(tail - heads[j]) <= 1e-3:
            tail = tail + [0.0, 0.1, 0.0]
        p = bvh.parents[j]
        out.append((name, bvh.names[p] if p >= 0 else None, heads[j], tail))
    return out


class Retarget:
    """The map of one file skeleton (hierarchy and offsets) onto `canonical` (a Skeleton)."""

    def __init__(self, bvh, canonical, source="<bvh>"):
        if tuple(canonical.names) != mapping.CANONICAL:
            raise ValueError(f"{source}: its joints differ from the first library's, which is not "
                             f"on the canonical skeleton ({len(mapping.CANONICAL)} joints "
                             f"{mapping.CANONICAL[0]}, {mapping.CANONICAL[1]}, ...) to retarget "
                             f"onto; give a library on it (the Bandai data) first, with --data")
        bvh = with_end_sites(bvh)
        found, _ = mapping.auto_map(bones(bvh))
        try:
            mapping.check_core(found)
        except ValueError as e:
            raise ValueError(f"{source}: {e}") from None
        names = list(canonical.names)
        index = {n: j for j, n in enumerate(bvh.names)}
        self.joint_of = {names.index(j): index[b] for j, b in found.items()}  # canonical -> file
        self.mapping = found
        self.canonical = canonical
        self.file_skeleton = Skeleton(tuple(bvh.names), np.asarray(bvh.parents), bvh.offsets, 0)
        self.lead_in = int(round(LEAD_IN / bvh.frame_time))
        heads = rest_heads(bvh)
        mapped = np.zeros(len(names), dtype=bool)
        canon_heads = np.zeros((len(names), 3))
        for j, f in self.joint_of.items():
            mapped[j], canon_heads[j] = True, heads[f]
        self.align = retarget.alignments(names, canonical.parents, canonical.offsets, mapped,
                                         canon_heads)
        canon = rig = 0.0
        for leg in LEGS:
            for a, b in zip(leg[:-1], leg[1:]):
                i, k = names.index(a), names.index(b)
                canon += np.linalg.norm(canonical.offsets[k])
                rig += np.linalg.norm(canon_heads[k] - canon_heads[i])
        self.scale = canon / rig  # metres per file unit

    def __call__(self, bvh):
        """(quats (F, J, 4), root (F, 3) metres) on the canonical skeleton, at the file's rate,
        from the end of the lead-in."""
        bvh = with_end_sites(bvh)
        g, p = forward_kinematics(bvh.rotations[self.lead_in:], bvh.positions[self.lead_in:, 0],
                                  self.file_skeleton)
        W = rot.quat_to_matrix(g)  # (F, Jf, 3, 3) world rotations away from the identity rest
        parents = self.canonical.parents
        F, J = len(g), len(parents)
        G = np.empty((F, J, 3, 3))
        for j, par in enumerate(parents):  # parents first
            if j in self.joint_of:
                G[:, j] = W[:, self.joint_of[j]] @ self.align[j]
            else:
                G[:, j] = G[:, par] if par >= 0 else np.eye(3)
        local = G.copy()
        for j, par in enumerate(parents):
            if par >= 0:
                local[:, j] = np.swapaxes(G[:, par], -1, -2) @ G[:, j]
        hips = self.scale * p[:, self.joint_of[mapping.CANONICAL.index("Hips")]]
        root = np.einsum("fji,fj->fi", G[:, 0], hips)  # in the top joint's frame
        return rot.matrix_to_quat(local), root


def to_rate(quats, root, frame_time, fps):
    """A motion at 1 / frame_time frames per second resampled to `fps` (unchanged when equal)."""
    step = fps * frame_time
    if abs(step - 1.0) < 1e-3:
        return quats, root
    n = int(np.floor((len(root) - 1) * step + 1e-3)) + 1  # 1e-3: 0.00833333 s is 1/120 s
    return resample_quats(quats, root, np.arange(n) / step)


def floor_lift(quats, root, skeleton, toe_floor=TOE_FLOOR):
    """How far (metres, up) a motion must rise for its lower toe to stand `toe_floor` over y = 0
    as often as the Bandai clips' toes do (its 5th percentile)."""
    _, p = forward_kinematics(quats, root, skeleton)
    toes = [skeleton.names.index(t) for t in TOES]
    return float(toe_floor - np.percentile(p[:, toes, 1].min(axis=1), 5))


def raised(quats, root, skeleton, lift):
    """`root` (F, 3) with the body moved `lift` metres up."""
    parent = skeleton.parents[skeleton.root]  # the root moves in its parent's frame
    up = np.array([0.0, lift, 0.0])
    if parent < 0:
        return root + up
    g, _ = forward_kinematics(quats, root, skeleton)
    return root + rot.quat_rotate(rot.quat_conj(g[:, parent]), up)


def on_floor(quats, root, skeleton):
    """`root` moved up or down so that the motion stands on the Bandai clips' floor."""
    return raised(quats, root, skeleton, floor_lift(quats, root, skeleton))


def carry(bvh, canonical, fps, source="<bvh>", lift=None):
    """(quats, root, lift): a clip on another skeleton carried onto `canonical` (Retarget), at
    `fps`, on the floor (raised by `lift`, by default its own floor_lift: pass a capture's to
    carry a fill of it the same way)."""
    q, r = Retarget(bvh, canonical, source)(bvh)
    q, r = to_rate(q, r, bvh.frame_time, fps)
    lift = floor_lift(q, r, canonical) if lift is None else lift
    return q, raised(q, r, canonical, lift), lift
