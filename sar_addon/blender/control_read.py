"""Reading a rig through its control table: the deform chains that carry each canonical joint
(their rests and their poses as Blender evaluates the rig), the controls a fill keys, and the
limbs' IK/FK switches as animated."""
from dataclasses import dataclass

import bpy
import numpy as np

from ..core import mapping
from ..core.channels import rigid
from ..core.controls_math import Chain, aim, orthonormal
from ..core.errors import FillError

PLACED = ("root", "end", "pole", "free")  # controls keyed by location as well


@dataclass
class Control:
    joint: int            # the canonical joint whose chain it moves
    name: str
    mode: str
    curves: list          # (data_path, index, fcurve or None, value): rotation, then location
    kind: str             # "fk", "root", "end" (IK end), "base" (IK base), "pole", "free"
    # ("free": a root control that is also the hips' FK control, moved whole with its chain)
    limb: str = None      # the limb whose switch decides when it is used
    ik: bool = False      # used when that limb is in IK
    follows: int = -1     # the chain its parent bone moves with (-2: the root control; -1: none)

    @property
    def n_rot(self):
        return len(self.curves) - 3 if self.kind in PLACED else len(self.curves)

    @property
    def is_root(self):
        return self.kind in ("root", "free")


def read_chains(obj, model, path, table):
    """(deform bone per joint, [Chain], {joint name: chain index}) of the table's joints that
    `model` has, parents first. A chain's rest is aimed from its head to its last segment's
    tail, with the roll of the table's 'twist' bone (else the last segment's): Rigify spreads a
    limb's twist along its segments, so its table takes the roll from the ORG- bone, which spans
    the chain and turns as the limb does."""
    names, bones = model.joint_names, obj.data.bones
    deform = {j: e["deform"] for j, e in table["joints"].items() if j in names}
    try:
        mapping.check_core(deform)
    except ValueError as e:
        raise FillError(f"control table {path}: {e}") from None
    parent = {b.name: b.parent.name if b.parent else None for b in bones}
    taken = set(deform.values())
    chains, index = [], {}
    for j in mapping.CANONICAL:  # parents first
        if j not in deform:
            continue
        chain = mapping.twist_chain(deform[j], parent, taken)
        first, last = bones[chain[0]], bones[chain[-1]]
        twist = table["joints"][j].get("twist") or chain[-1]
        rest = aim(rigid(bones[twist].matrix_local)[:3, :3],
                   np.array(last.tail_local) - np.array(first.head_local))
        p = mapping.CANONICAL_PARENTS[mapping.CANONICAL.index(j)]
        while p >= 0 and mapping.CANONICAL[p] not in index:
            p = mapping.CANONICAL_PARENTS[p]
        index[j] = len(chains)
        chains.append(Chain(names.index(j), chain, twist, rest, np.array(first.head_local),
                            index[mapping.CANONICAL[p]] if p >= 0 else -1))
    return deform, chains, index


def evaluated_chains(obj, chains):
    """(rotations (C, 3, 3), heads (C, 3)) of the deform chains as the rig is evaluated."""
    pose = obj.pose.bones
    R, H = np.empty((len(chains), 3, 3)), np.empty((len(chains), 3))
    for i, c in enumerate(chains):
        first, last = pose[c.bones[0]], pose[c.bones[-1]]
        H[i] = first.head
        R[i] = aim(orthonormal(np.array(pose[c.twist].matrix)[:3, :3]),
                   np.array(last.tail) - H[i])
    return R, H


def switch_values(obj, cbag, prop, frames=None):
    """A limb switch's values at `frames` as animated (its current value where unkeyed), at its
    keys when `frames` is None."""
    bone, key = prop
    path = f'pose.bones["{bpy.utils.escape_identifier(bone)}"]["{key}"]'
    fc = cbag.fcurves.find(path)
    value = float(obj.pose.bones[bone].get(key, 0.0))
    if frames is None:
        if fc is None:
            return np.array([value])
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        frames = co[0::2]
    return np.array([fc.evaluate(f) if fc else value for f in frames])


def limb_modes(obj, cbag, limb):
    """({in IK?} over the action, {pole on?} over the action) of one limb: a limb is in IK where
    its switch is below 0.5."""
    ik = set((switch_values(obj, cbag, limb["switch"]) < 0.5).tolist())
    poles = set((switch_values(obj, cbag, limb["pole_switch"]) > 0.5).tolist()) \
        if limb.get("pole") else {False}
    return ik, poles


class Frames:
    """Puts the scene back on its frame and the controls' unkeyed channels back as they were
    (a solve moves them) when a read or a solve ends, however it ends."""

    def __init__(self, obj):
        self.obj = obj

    def __enter__(self):
        self.frame = bpy.context.scene.frame_current, bpy.context.scene.frame_subframe
        self.basis = {pb.name: pb.matrix_basis.copy() for pb in self.obj.pose.bones}
        return self

    def __exit__(self, *exc):
        for name, m in self.basis.items():
            self.obj.pose.bones[name].matrix_basis = m
        bpy.context.scene.frame_set(self.frame[0], subframe=self.frame[1])


def goto(frame):
    """The scene at `frame`, a fraction of a frame included."""
    whole = int(np.floor(frame))
    bpy.context.scene.frame_set(whole, subframe=float(frame - whole))
