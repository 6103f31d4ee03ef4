"""Rigs animated through controls (Rigify's generated rig), through a control table
(sar_addon/rigs/*.json, or the user's own): finding and checking the table, and the ControlRig a
fill reads from the deform bones as Blender evaluates them (control_read) and keys on the
controls the animator keys, each filled frame solved on the rig (control_solve). A limb is
written in IK at the frames where its switch (as animated) is below 0.5, in FK elsewhere."""
import json
from pathlib import Path

import bpy
import numpy as np

from ..core import mapping, retarget, rotations as rot
from ..core.channels import (euler_continuity, matrix_to_channels, quat_to_channels,
                             rotation_channels)
from ..core.errors import FillError
from . import control_read, rig as rigging
from .control_solve import solve
from .fcurves import channelbag

TABLES = Path(__file__).resolve().parents[1] / "rigs"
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
    fix. Without `check`, only whether it parses (None where it does not). A table names each
    joint's deform bone (its twist segments follow, `mapping.twist_chain`) and FK control, the
    root control, and each limb's IK controls, pole and IK/FK switch."""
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


class ControlRig(rigging.Rig):
    """A rig read from its deform chains (control_read) and written on its controls, solved
    frame by frame on the rig (control_solve); it serves `fill` as `rig.Rig` does (sample,
    to_canonical, from_canonical, bones)."""

    def __init__(self, obj, model, path, table):  # Rig's own set-up (bones, curves) does not apply
        self.obj, self.model, self.table_path, self.table = obj, model, path, table
        self.cbag = channelbag(obj)
        self.axes = rigging.AXES.T @ rot.quat_to_matrix(np.array(obj.matrix_world.to_quaternion()))
        self.map, self.chains, self.chain_of = control_read.read_chains(obj, model, path, table)
        self.rest = np.stack([self.axes @ c.rest for c in self.chains])  # canonical axes
        heads = {c.joint: self.axes @ c.head for c in self.chains}
        self.align, self.scale = rigging.fit_skeleton(model, heads, self.map)
        self.limbs = {k: l for k, l in table["limbs"].items()
                      if all(j in self.chain_of for j in l["joints"])}
        self.bones = self.controls()

    def controls(self, every=False):
        """The controls the fill writes: FK, root, and for each limb the set its switch uses
        (both where the switch is animated, or with `every`), the pole only where the rig uses
        one."""
        out = []
        limb_of = {j: k for k, l in self.limbs.items()
                   for j in [*l["joints"], *l["ik"].get("tail", {})]}
        used = {k: control_read.limb_modes(self.obj, self.cbag, l) for k, l in self.limbs.items()}
        if every:
            used = {k: ({True, False}, poles) for k, (_, poles) in used.items()}
        root = self.table["root"]
        hips_fk = self.table["joints"]["Hips"].get("fk")
        out.append(self.control(root, "Hips", "free" if root == hips_fk else "root"))
        for j, e in self.table["joints"].items():
            limb = limb_of.get(j)
            if e.get("fk") and e["fk"] != root and j in self.chain_of and \
                    (limb is None or False in used[limb][0]):
                out.append(self.control(e["fk"], j, "fk", limb))
        for k, l in self.limbs.items():
            modes, poles = used[k]
            if True not in modes:
                continue
            ik, (upper, *_, end) = l["ik"], l["joints"]
            if False in poles:
                out.append(self.control(ik["base"], upper, "base", k, True))
            if True in poles:
                out.append(self.control(l["pole"], upper, "pole", k, True))
            out.append(self.control(ik["end"], end, "end", k, True))
            out += [self.control(c, j, "fk", k, True) for j, c in ik.get("tail", {}).items()
                    if j in self.chain_of]
        return out

    def control(self, name, joint, kind, limb=None, ik=False):
        """The Control for bone `name`, which moves `joint`'s chain, with its curves."""
        mode = self.obj.pose.bones[name].rotation_mode
        path, n = rotation_channels(mode)
        chans = [(path, i) for i in range(n)]
        if kind in control_read.PLACED:
            chans += [("location", i) for i in range(3)]
        k = self.chain_of[joint]
        follows = {"root": -2, "none": -1}.get(
            self.table["joints"].get(joint, {}).get("follows"), self.chains[k].parent)
        return control_read.Control(self.model.joint_names.index(joint), name, mode,
                                    self._curves(name, chans), kind, limb, ik, follows)

    def joint_positions(self, values, frames):
        """None: the controls pose the deform chains through constraints and IK, which only
        Blender evaluates, so Key Reduction bounds each of their channels instead."""
        return None

    def to_canonical(self, values, frames):
        """The deform chains' poses as Blender evaluates the rig at `frames` (constraints, IK
        and drivers included; `values`, the controls' channels there, are what it shows)."""
        frames = np.asarray(frames, dtype=np.float64)
        F, J = len(frames), len(self.model.joint_names)
        G = np.repeat(np.eye(3)[None, None], F, axis=0).repeat(J, axis=1)
        hips = np.empty((F, 3))
        with control_read.Frames(self.obj):
            for i, f in enumerate(frames):
                control_read.goto(f)
                R, H = control_read.evaluated_chains(self.obj, self.chains)
                for k, c in enumerate(self.chains):
                    G[i, c.joint] = self.axes @ R[k] @ self.rest[k].T @ self.align[c.joint]
                hips[i] = H[0]
        hips = self.scale * (hips @ self.axes.T)
        return self.canonical(G, {c.joint for c in self.chains}, hips, frames)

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
        with control_read.Frames(self.obj):
            for i, f in enumerate(frames):
                control_read.goto(f)
                self.passes.append(solve(self, targets[i], hips[i]))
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
