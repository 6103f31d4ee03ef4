"""Rigs animated through controls (Rigify's generated rig): the pose is read from the deform
bones as Blender evaluates them, and the fill is keyed on the controls the animator keys.

A control table (sar_addon/rigs/*.json) names each joint's deform bone (its twist segments
follow, `mapping.twist_chain`) and FK control, the root control, and each limb's IK controls,
pole and IK/FK switch. A joint's pose is its deform chain's: aimed from the chain's head to its
last segment's tail, with the roll of the table's 'twist' bone (else the last segment's). Rigify
spreads a limb's twist along its segments against candy-wrap (the first keeps its parent's, the
last takes half, the next limb's first half of its own), so its table takes the roll from the
ORG- bone, which spans the chain and turns as the limb does. A limb is written in IK at the frames where its
switch (as animated) is below 0.5, in FK elsewhere; a blend between is written as the nearer one.

Writing solves each filled frame on the rig itself, as Rigify's own IK/FK snapping does: the
scene goes to the frame (every control, switch and driver as animated), then each active control
is moved by the gap between its chain's pose and the fill (a pose delta, so tweaks, pivots and
stretch need no model), and the rig is evaluated again, until the deform chains hold the fill.
An IK limb's end control takes the filled end's place, found from the limb's evaluated root and
the filled rotations; its base control (or the pole, when the rig uses one) is turned about the
root-to-end axis until the knee or elbow lies in the filled plane (Rigify's `correct_rotation`
and `match_pole_target` search the same angle; here it is measured and applied at once).
"""
import json
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

from ..core import mapping, retarget, rotations as rot
from ..core.channels import (euler_continuity, matrix_to_channels, quat_to_channels, rigid,
                             rotation_channels)
from ..core.errors import FillError
from . import rig as rigging
from .fcurves import channelbag

TABLES = Path(__file__).resolve().parents[1] / "rigs"
PASSES = 24                        # most evaluations per frame (Rigify: FK 3, IK 5 to 8)
FOLLOW = 4                         # evaluations through which an IK end follows the limb's stretch
ANGLE_TOL, MOVE_TOL = 5e-4, 1e-4   # radians, armature units (0.03 degrees, 0.1 mm on Rigify's
# human): a frame is solved when no control moves by more; Blender's IK settles to about this
_PLACED = ("root", "end", "pole", "free")  # controls keyed by location as well
_QUIET = ("LIMIT_ROTATION", "LIMIT_LOCATION", "LIMIT_SCALE", "LIMIT_DISTANCE")  # cannot hide keys


def user_tables():
    """The folder where a user's own control tables go (Blender's user configuration)."""
    return Path(bpy.utils.user_resource('CONFIG', path="sar_inbetween/rigs"))


def find_table(obj):
    """(path, table) of the control table whose 'detect' bones obj has, the user's (user_tables)
    before the shipped ones, or None."""
    bones = obj.data.bones
    for path in [*sorted(user_tables().glob("*.json")), *sorted(TABLES.glob("*.json"))]:
        table = read_table(path, obj, check=False)
        if table and table.get("detect") and all(b in bones for b in table["detect"]):
            return path, read_table(path, obj)
    return None


_PARSED = {}  # (path, modification time) -> table: the panel asks on every redraw


def _parse(path):
    key = (str(path), Path(path).stat().st_mtime)
    if key not in _PARSED:
        _PARSED[key] = json.loads(Path(path).read_text(encoding="utf-8"))
    return _PARSED[key]


def read_table(path, obj, check=True):
    """A control table checked against obj: every problem is one line naming the file and the
    fix. Without `check`, only whether it parses (None where it does not)."""
    try:
        table = _parse(path)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        if not check:
            return None
        raise FillError(f"control table {path}: cannot read it as JSON ({e})") from None
    if not check:
        return table if isinstance(table, dict) else None
    for key in ("root", "joints", "limbs"):
        if key not in table:
            raise FillError(f"control table {path} lacks {key!r}; see sar_addon/rigs/rigify.json")
    unknown = [j for j in [*table["joints"], *(j for l in table["limbs"].values()
                                               for j in l["joints"])] if j not in mapping.CANONICAL]
    if unknown:
        raise FillError(f"control table {path} names unknown joint(s) {', '.join(unknown)}; the "
                        f"joints are {', '.join(mapping.CANONICAL)}")
    try:
        named = [table["root"]]
        for j in table["joints"].values():
            named += [j["deform"]] + [j[k] for k in ("fk", "twist") if j.get(k)]
        for limb in table["limbs"].values():
            named += [limb["switch"][0], limb["ik"]["base"], limb["ik"]["end"],
                      *limb["ik"].get("tail", {}).values()]
            named += [limb["pole"], limb["pole_switch"][0]] if limb.get("pole") else []
    except (KeyError, TypeError, AttributeError, IndexError) as e:
        raise FillError(f"control table {path}: an entry lacks {e} or has the wrong form; see "
                        f"sar_addon/rigs/rigify.json") from None
    missing = sorted({b for b in named if b not in obj.data.bones})
    if missing:
        raise FillError(f"control table {path} names bone(s) {', '.join(missing[:6])}, which "
                        f"armature {obj.name!r} lacks; regenerate the rig or fix the table")
    return table


def driven_bones(obj, names):
    """{bone: why} for the bones among `names` whose pose follows constraints or drivers, so that
    keys on their channels would not show."""
    out = {}
    for name in names:
        pb = obj.pose.bones[name]
        cons = [c.type for c in pb.constraints if not c.mute and c.influence > 0 and
                c.type not in _QUIET]
        if cons:
            out[name] = cons[0].lower().replace("_", " ")
    channels = ("location", "rotation_quaternion", "rotation_euler", "rotation_axis_angle",
                "scale")
    prefix = tuple(f'pose.bones["{bpy.utils.escape_identifier(n)}"].{c}' for n in names
                   for c in channels)
    for d in (obj.animation_data.drivers if obj.animation_data else ()):
        if d.data_path.startswith(prefix) and not d.mute:
            out.setdefault(d.data_path.split('"')[1], "a driver")
    return out


def open_rig(obj, model, bones_map=None, bake=False):
    """The rig a fill reads and writes: through obj's control table when one fits (and no
    `bones_map` is given), else its mapped bones, refused while constraints or drivers move them
    unless `bake` (key the deform bones anyway)."""
    if obj is not None and obj.type == "ARMATURE" and bones_map is None and not bake:
        found = find_table(obj)
        if found:
            return ControlRig(obj, model, *found)
    rig = rigging.Rig(obj, model, bones_map)
    driven = {} if bake else driven_bones(obj, [b.name for b in rig.bones])
    if driven:
        names = {b.name: rig.model.joint_names[b.joint] for b in rig.bones}
        some = [f"{names[b]} ({b}: {why})" for b, why in list(driven.items())[:4]]
        more = f" and {len(driven) - 4} more" if len(driven) > 4 else ""
        raise FillError(f"the deform bones of {obj.name!r} follow constraints or drivers, so keys "
                        f"on them would not show: {', '.join(some)}{more}; fill its controls "
                        f"with a control table in {user_tables()} (like sar_addon/rigs/"
                        f"rigify.json), or use Bake to Deform Bones, whose keys show once those "
                        f"constraints are muted")
    return rig


def mapping_rows(obj):
    """[(joint, bones read, what is written)] for every canonical joint, as the panel and
    --show-map list them: through obj's control table (the deform chain read, the controls
    written) when one fits, else `rig.mapping_rows`."""
    found = find_table(obj)
    if found is None:
        return rigging.mapping_rows(obj)
    path, table = found
    parent = {b.name: b.parent.name if b.parent else None for b in obj.data.bones}
    taken = {e["deform"] for e in table["joints"].values()}
    ik = {}
    for limb in table["limbs"].values():
        upper, *_, end = limb["joints"]
        ik.setdefault(upper, []).append(limb["ik"]["base"])
        ik.setdefault(end, []).append(limb["ik"]["end"])
        for j, c in limb["ik"].get("tail", {}).items():
            ik.setdefault(j, []).append(c)
    rows = []
    for joint in mapping.CANONICAL:
        e = table["joints"].get(joint)
        if e is None:
            rows.append((joint, "", "not in " + path.name))
            continue
        writes = ([f"{table['root']} (root)"] if joint == "Hips" else []) + \
            ([f"{e['fk']} (FK)"] if e.get("fk") and e["fk"] != table["root"] else []) + \
            [f"{c} (IK)" for c in ik.get(joint, [])]
        read = " + ".join(mapping.twist_chain(e["deform"], parent, taken)) + \
            (f" (roll of {e['twist']})" if e.get("twist") else "")
        rows.append((joint, read, "writes " + ", ".join(writes) if writes else "read only"))
    return rows


def keyed_bones(obj):
    """Names of the bones whose keys a fill of obj reads: its control table's controls when one
    fits, else its mapped bones."""
    found = find_table(obj)
    if found is None:
        return set(rigging.bone_map(obj).values())
    table = found[1]
    out = {table["root"]} | {e["fk"] for e in table["joints"].values() if e.get("fk")}
    for limb in table["limbs"].values():
        out |= {limb["ik"]["base"], limb["ik"]["end"], *limb["ik"].get("tail", {}).values()}
        out |= {limb["pole"]} if limb.get("pole") else set()
    return out


@dataclass
class _Chain:
    joint: int            # canonical joint index
    bones: list           # the deform chain, first segment first
    twist: str            # the bone whose roll is the joint's (the last segment by default)
    rest: np.ndarray      # (3, 3) chain rest rotation, armature axes
    head: np.ndarray      # (3,) rest head, armature space
    parent: int           # index of the nearest mapped ancestor chain, -1 at the hips


@dataclass
class _Control:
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
        return len(self.curves) - 3 if self.kind in _PLACED else len(self.curves)

    @property
    def is_root(self):
        return self.kind in ("root", "free")


class ControlRig(rigging.Rig):
    """A rig read from its deform chains and written on its controls, through a control table;
    it serves `fill` as `rig.Rig` does (sample, to_canonical, from_canonical, bones)."""

    def __init__(self, obj, model, path, table):  # Rig's own set-up (bones, curves) does not apply
        self.obj, self.model, self.table_path, self.table = obj, model, path, table
        self.cbag = channelbag(obj)
        names, bones = model.joint_names, obj.data.bones
        self.axes = rigging.AXES.T @ rot.quat_to_matrix(np.array(obj.matrix_world.to_quaternion()))
        deform = {j: e["deform"] for j, e in table["joints"].items() if j in names}
        try:
            mapping.check_core(deform)
        except ValueError as e:
            raise FillError(f"control table {path}: {e}") from None
        parent = {b.name: b.parent.name if b.parent else None for b in bones}
        taken = set(deform.values())
        self.map = deform
        self.chains, index = [], {}
        for j in mapping.CANONICAL:  # parents first
            if j not in deform:
                continue
            chain = mapping.twist_chain(deform[j], parent, taken)
            first, last = bones[chain[0]], bones[chain[-1]]
            twist = table["joints"][j].get("twist") or chain[-1]
            rest = _aim(rigid(bones[twist].matrix_local)[:3, :3],
                        np.array(last.tail_local) - np.array(first.head_local))
            p = mapping.CANONICAL_PARENTS[mapping.CANONICAL.index(j)]
            while p >= 0 and mapping.CANONICAL[p] not in index:
                p = mapping.CANONICAL_PARENTS[p]
            index[j] = len(self.chains)
            self.chains.append(_Chain(names.index(j), chain, twist, rest,
                                      np.array(first.head_local),
                                      index[mapping.CANONICAL[p]] if p >= 0 else -1))
        self.chain_of = index
        self.rest = np.stack([self.axes @ c.rest for c in self.chains])  # canonical axes
        heads = {c.joint: self.axes @ c.head for c in self.chains}
        self.align, self.scale = rigging.fit_skeleton(model, heads, deform)
        self.limbs = {k: l for k, l in table["limbs"].items()
                      if all(j in index for j in l["joints"])}
        self.bones = self.controls()

    # ---- the table's controls ------------------------------------------------------------

    def controls(self, every=False):
        """The controls the fill writes: FK, root, and for each limb the set its switch uses
        (both where the switch is animated, or with `every`), the pole only where the rig uses
        one."""
        out = []
        limb_of = {j: k for k, l in self.limbs.items()
                   for j in [*l["joints"], *l["ik"].get("tail", {})]}
        used = {k: self._modes(l) for k, l in self.limbs.items()}
        if every:
            used = {k: ({True, False}, poles) for k, (_, poles) in used.items()}
        root = self.table["root"]
        hips_fk = self.table["joints"]["Hips"].get("fk")
        out.append(self._control(root, "Hips", "free" if root == hips_fk else "root"))
        for j, e in self.table["joints"].items():
            limb = limb_of.get(j)
            if e.get("fk") and e["fk"] != root and j in self.chain_of and \
                    (limb is None or False in used[limb][0]):
                out.append(self._control(e["fk"], j, "fk", limb))
        for k, l in self.limbs.items():
            modes, poles = used[k]
            if True not in modes:
                continue
            ik, (upper, *_, end) = l["ik"], l["joints"]
            if False in poles:
                out.append(self._control(ik["base"], upper, "base", k, True))
            if True in poles:
                out.append(self._control(l["pole"], upper, "pole", k, True))
            out.append(self._control(ik["end"], end, "end", k, True))
            out += [self._control(c, j, "fk", k, True) for j, c in ik.get("tail", {}).items()
                    if j in self.chain_of]
        return out

    def _control(self, name, joint, kind, limb=None, ik=False):
        mode = self.obj.pose.bones[name].rotation_mode
        path, n = rotation_channels(mode)
        chans = [(path, i) for i in range(n)]
        if kind in _PLACED:
            chans += [("location", i) for i in range(3)]
        k = self.chain_of[joint]
        follows = {"root": -2, "none": -1}.get(
            self.table["joints"].get(joint, {}).get("follows"), self.chains[k].parent)
        return _Control(self.model.joint_names.index(joint), name, mode,
                        self._curves(name, chans), kind, limb, ik, follows)

    def _switch(self, prop, frames=None):
        """A limb switch's values at `frames` as animated (its current value where unkeyed)."""
        bone, key = prop
        path = f'pose.bones["{bpy.utils.escape_identifier(bone)}"]["{key}"]'
        fc = self.cbag.fcurves.find(path)
        value = float(self.obj.pose.bones[bone].get(key, 0.0))
        if frames is None:
            if fc is None:
                return np.array([value])
            co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
            fc.keyframe_points.foreach_get("co", co)
            frames = co[0::2]
        return np.array([fc.evaluate(f) if fc else value for f in frames])

    def _modes(self, limb):
        """({in IK?} over the action, {pole on?} over the action) of one limb."""
        ik = set((self._switch(limb["switch"]) < 0.5).tolist())
        poles = set((self._switch(limb["pole_switch"]) > 0.5).tolist()) if limb.get("pole") \
            else {False}
        return ik, poles

    # ---- reading -------------------------------------------------------------------------

    def _chains_now(self):
        """(rotations (C, 3, 3), heads (C, 3)) of the deform chains as the rig is evaluated."""
        pose = self.obj.pose.bones
        R, H = np.empty((len(self.chains), 3, 3)), np.empty((len(self.chains), 3))
        for i, c in enumerate(self.chains):
            first, last = pose[c.bones[0]], pose[c.bones[-1]]
            H[i] = first.head
            R[i] = _aim(_orthonormal(np.array(pose[c.twist].matrix)[:3, :3]),
                        np.array(last.tail) - H[i])
        return R, H

    def to_canonical(self, values, frames):
        """The deform chains' poses as Blender evaluates the rig at `frames` (constraints, IK
        and drivers included; `values`, the controls' channels there, are what it shows)."""
        frames = np.asarray(frames, dtype=np.float64)
        F, J = len(frames), len(self.model.joint_names)
        G = np.repeat(np.eye(3)[None, None], F, axis=0).repeat(J, axis=1)
        hips = np.empty((F, 3))
        with _Frames(self.obj):
            for i, f in enumerate(frames):
                _goto(f)
                R, H = self._chains_now()
                for k, c in enumerate(self.chains):
                    G[i, c.joint] = self.axes @ R[k] @ self.rest[k].T @ self.align[c.joint]
                hips[i] = H[0]
        hips = self.scale * (hips @ self.axes.T)
        return self.canonical(G, {c.joint for c in self.chains}, hips, frames)

    # ---- writing -------------------------------------------------------------------------

    def from_canonical(self, quats, root, previous, frames, segment=None):
        """Canonical (F, J, 4), (F, 3) at `frames` -> per control channel values (F, C), solved
        on the rig frame by frame, continuous with `previous` as `rig.Rig.from_canonical`."""
        frames = np.asarray(frames, dtype=np.float64)
        F = len(frames)
        if segment is None:
            segment, previous = np.zeros(F, dtype=int), [np.asarray(p)[None] for p in previous]
        Gw = retarget.global_rotations(rot.quat_to_matrix(quats), self.model.parents)
        A = self.axes
        targets = np.stack([A.T @ Gw[:, c.joint] @ self.align[c.joint].T @ self.rest[k]
                            for k, c in enumerate(self.chains)], axis=1)  # (F, C, 3, 3) armature
        hips = (np.einsum("fij,fj->fi", Gw[:, 0], root) / self.scale) @ A  # (F, 3) armature
        quat = np.empty((len(self.bones), F, 4))
        loc = np.empty((len(self.bones), F, 3))
        self.passes = []
        with _Frames(self.obj):
            for i, f in enumerate(frames):
                _goto(f)
                self.passes.append(self._solve(targets[i], hips[i]))
                for b, c in enumerate(self.bones):
                    basis = self.obj.pose.bones[c.name].matrix_basis
                    quat[b, i] = basis.to_quaternion()
                    loc[b, i] = basis.to_translation()
        out = []
        for b, c in enumerate(self.bones):
            vals = quat_to_channels(quat[b], c.mode, previous[b], segment) \
                if c.mode in ("QUATERNION", "AXIS_ANGLE") else \
                matrix_to_channels(rot.quat_to_matrix(quat[b]), c.mode, None)
            out.append(np.concatenate([vals, loc[b]], axis=1) if c.n_rot < len(c.curves) else vals)
        euler_continuity(out, [c.mode for c in self.bones], previous, segment)
        return out

    def _offset(self, k):
        """Chain k's rest head in its parent chain's rest frame (armature units)."""
        c = self.chains[k]
        p = self.chains[c.parent]
        return p.rest.T @ (c.head - p.head)

    def _solve(self, targets, hips):
        """Move the active controls until the deform chains hold `targets` ((C, 3, 3)) and the
        hips' head is at `hips`; returns the evaluations it took."""
        pose, vl = self.obj.pose.bones, bpy.context.view_layer
        ik = {k: bool(self._switch(l["switch"], [bpy.context.scene.frame_current])[0] < 0.5)
              for k, l in self.limbs.items()}
        active = [c for c in self.bones if c.limb is None or c.ik == ik[c.limb]]
        for n in range(PASSES):
            R, H = self._chains_now()
            if n < FOLLOW:
                self._lengths = self._segments(H)
            want = self._positions(targets, hips, H)
            self._deltas = self._predict(R, H, targets, want)
            moves = [self._move(c, pose[c.name], R, H, targets, want, n == 0) for c in active]
            vl.update()
            if max(moves, default=0.0) <= 1.0:
                return n + 1
        return PASSES

    def _predict(self, R, H, targets, want):
        """{chain or -2 (the root control): (4, 4) world motion it is about to make}, parents
        first, each head carried by its parent chain's motion (hips and IK ends to `want`), so
        that a control can be moved as its parent will be, not as it is, and a chain of FK
        controls lands in one evaluation rather than one per level."""
        out = {-2: np.eye(4), -1: np.eye(4)}
        out[-2][:3, 3] = self._root_move(R, H, targets, want)
        ends = {self.chain_of[j] for l in self.limbs.values() for j in l["joints"][1:3]}
        for k, c in enumerate(self.chains):
            now, goal = np.eye(4), np.eye(4)
            now[:3, :3], now[:3, 3] = R[k], H[k]
            goal[:3, :3] = targets[k]
            if c.parent < 0 or k in ends:
                goal[:3, 3] = want[k]
            else:
                goal[:3, 3] = out[c.parent][:3, :3] @ H[k] + out[c.parent][:3, 3]
            out[k] = goal @ _inverse(now)
        return out

    def _root_move(self, R, H, targets, want):
        """The root control's move: the hips' head to its place once the hips' own control has
        turned the hips about that control's head."""
        hips = [c for c in self.bones if c.kind == "fk" and c.joint == self.chains[0].joint]
        if not hips:
            return want[0] - H[0]
        pivot = np.array(self.obj.pose.bones[hips[0].name].head)
        return want[0] - pivot - targets[0] @ R[0].T @ (H[0] - pivot)

    def _segments(self, H):
        """{chain: its segment's length now over its rest length} for each limb's middle and
        end joints, as the rig shows them."""
        out = {}
        for limb in self.limbs.values():
            upper, middle, end = (self.chain_of[j] for j in limb["joints"][:3])
            for k, p in ((middle, upper), (end, middle)):
                out[k] = np.linalg.norm(H[k] - H[p]) / max(np.linalg.norm(self._offset(k)), 1e-12)
        return out

    def _positions(self, targets, hips, H):
        """Where the hips' head belongs, and each limb's middle and end joints: carried from
        the limb's evaluated root by the filled rotations (where an IK end control goes), each
        segment as long as the rig makes it (followed for the first FOLLOW evaluations, then
        held, so that the solve settles). Rigify's IK stretches or squashes a limb a little
        (ik_stretch 0.1) and its keys hold that length, so the filled bend is kept and the end
        follows the length, rather than the bend changing by degrees at a key."""
        want = H.copy()
        want[0] = hips
        for limb in self.limbs.values():
            upper, middle, end = (self.chain_of[j] for j in limb["joints"][:3])
            want[middle] = H[upper] + targets[upper] @ self._offset(middle) * self._lengths[middle]
            want[end] = want[middle] + targets[middle] @ self._offset(end) * self._lengths[end]
        return want

    def _move(self, c, pb, R, H, targets, want, first):
        """Move control c by its chain's gap to the fill; returns that gap over the tolerance."""
        k = self.chain_of[self.model.joint_names[c.joint]]
        M = np.array(pb.matrix)
        keep = (tuple(pb.location), tuple(pb.scale))
        if c.kind == "fk":
            delta = targets[k] @ R[k].T
            if c.follows == -1:
                M[:3, :3] = delta @ M[:3, :3]
                pb.matrix = Matrix(M)
            else:  # as its parent will move: basis' = basis W^-1 parent^-1 own W
                move = _inverse(self._deltas[c.follows]) @ self._deltas[k]
                pb.matrix_basis = Matrix(np.array(pb.matrix_basis) @ _inverse(M) @ move @ M)
            pb.location, pb.scale = keep
            return _angle(delta) / ANGLE_TOL
        if c.kind == "root":
            M[:3, 3] += self._deltas[-2][:3, 3]
            path = rotation_channels(c.mode)[0]
            rotation = tuple(getattr(pb, path))
            pb.matrix = Matrix(M)
            setattr(pb, path, rotation)
            pb.scale = keep[1]
            return np.linalg.norm(want[0] - H[0]) / MOVE_TOL
        if c.kind in ("end", "free"):
            T_t, T_c = np.eye(4), np.eye(4)
            T_t[:3, :3], T_t[:3, 3] = targets[k], want[k]
            T_c[:3, :3], T_c[:3, 3] = R[k], H[k]
            pb.matrix = Matrix(T_t @ _inverse(T_c) @ M)
            pb.scale = keep[1]
            return max(_angle(targets[k] @ R[k].T) / ANGLE_TOL,
                       np.linalg.norm(want[k] - H[k]) / MOVE_TOL)
        return self._twist(c, pb, H, targets, first, keep) / MOVE_TOL

    def _twist(self, c, pb, H, targets, first, keep):
        """Turn an IK limb's base control (or its pole) about the root-to-end axis by the angle
        between the evaluated middle joint and the filled one, seen along that axis; returns
        how far that moves the middle joint (infinite on the first pass, which places the
        control from scratch; nothing for a straight limb, whose plane is its base's)."""
        upper, middle, end = (self.chain_of[j] for j in self.limbs[c.limb]["joints"][:3])
        hip = H[upper]
        axis = H[end] - hip
        axis /= max(np.linalg.norm(axis), 1e-12)
        now = _across(H[middle] - hip, axis)
        goal = _across(targets[upper] @ self._offset(middle), axis)
        M = np.array(pb.matrix)
        if not first and min(np.linalg.norm(now), np.linalg.norm(goal)) < MOVE_TOL:
            return 0.0
        if c.kind == "pole":
            if first:  # Rigify's match_pole_target: on the knee's side, a limb's length away
                reach = np.linalg.norm(self._offset(middle)) + np.linalg.norm(self._offset(end))
                M[:3, 3] = hip + (H[end] - hip) / 2 + goal / max(np.linalg.norm(goal), 1e-12) * reach
            else:
                M[:3, 3] = hip + _turn(axis, now, goal) @ (M[:3, 3] - hip)
            pb.matrix = Matrix(M)
            pb.scale = keep[1]
        else:
            pre = np.array(self.obj.convert_space(pose_bone=pb, matrix=pb.matrix_basis,
                                                  from_space='LOCAL', to_space='POSE'))
            if first:  # start from the filled rotation, as Rigify's IK snap does
                rest = _orthonormal(np.array(pb.bone.matrix_local)[:3, :3])
                pre[:3, :3] = targets[upper] @ self.chains[upper].rest.T @ rest
            else:
                pre[:3, :3] = _turn(axis, now, goal) @ _orthonormal(pre[:3, :3])
            pb.matrix = Matrix(pre)
            pb.location, pb.scale = keep
        if first:
            return np.inf
        return abs(np.arctan2(axis @ _cross(now, goal), now @ goal)) * \
            min(np.linalg.norm(now), np.linalg.norm(goal))


class _Frames:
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


def _goto(frame):
    whole = int(np.floor(frame))
    bpy.context.scene.frame_set(whole, subframe=float(frame - whole))


def _cross(a, b):
    """a x b for two 3-vectors (numpy's general cross costs 30 times more)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _inverse(m):
    """The inverse of an affine (4, 4) matrix, in closed form: LAPACK's for one small matrix
    costs milliseconds when its threads wait on a busy machine, thousands of times a fill."""
    a, out = m[:3, :3], np.eye(4)
    adj = np.array([_cross(a[:, 1], a[:, 2]), _cross(a[:, 2], a[:, 0]),
                    _cross(a[:, 0], a[:, 1])])
    out[:3, :3] = adj / (a[:, 0] @ adj[0])
    out[:3, 3] = -out[:3, :3] @ m[:3, 3]
    return out


def _orthonormal(m):
    """The rotation nearest to m (a bone's pose may carry the stretch of Rigify's IK)."""
    u, _, vt = np.linalg.svd(m)
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    return r


def _aim(R, direction):
    """R turned the least way so that its Y axis points along `direction`."""
    y, d = R[:, 1], direction / max(np.linalg.norm(direction), 1e-12)
    axis = _cross(y, d)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return R
    return _rotation(axis / s, np.arctan2(s, y @ d)) @ R


def _across(v, axis):
    return v - (v @ axis) * axis


def _turn(axis, now, goal):
    """The rotation about `axis` that takes direction `now` to `goal` (both across it)."""
    return _rotation(axis, np.arctan2(axis @ _cross(now, goal), now @ goal))


def _rotation(axis, angle):
    """(3, 3) rotation by `angle` about the unit `axis` (Rodrigues)."""
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def _angle(R):
    """The angle of a rotation matrix, accurate near zero (unlike the trace's arccos)."""
    s = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    return float(np.arctan2(s, (np.trace(R) - 1.0) / 2.0))
