"""An armature's mapped bones and the exact map between their F-curve channels and canonical poses.

Spaces. A pose bone's channels give its basis B; Blender poses a bone as M = M_parent Rest_parent^-1
Rest B (4x4, armature space). Canonical axes are C = G^T O, where O is the armature object's
rotation and G Blender's BVH axis conversion (canonical Y up to Blender Z up). Each mapped bone's
posed rotation is carried to its canonical joint through the rest alignment of `retarget`, so rigs
in any rest pose, roll, scale or object rotation work, and bones between mapped ones (Mixamo's
Spine1, Rigify's spine.002) keep their own animation and are posed through. The hip position in
canonical axes, scaled so that the rig's legs have the canonical length, is the root.
"""
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np
from bpy_extras.io_utils import axis_conversion

from ..core import mapping, retarget, rotations as rot
from ..core.channels import (channels_to_matrix, euler_continuity, matrix_to_channels,
                             rigid, rigid_inverse, rotation_channels)
from ..core.errors import FillError
from .fcurves import channelbag, read_now, values_at

AXES = np.array(axis_conversion(from_forward="-Z", from_up="Y"), dtype=np.float64)  # canonical -> Blender
LEGS = (("UpperLeg_L", "LowerLeg_L", "Foot_L"), ("UpperLeg_R", "LowerLeg_R", "Foot_R"))



def armature_bones(obj):
    """(name, parent name, head, tail) of every bone at rest, in canonical axes, for
    `mapping.auto_map`."""
    axes = AXES.T @ rot.quat_to_matrix(np.array(obj.matrix_world.to_quaternion()))
    return [(b.name, b.parent.name if b.parent else None, axes @ np.array(b.head_local),
             axes @ np.array(b.tail_local)) for b in obj.data.bones]


def auto_map(obj):
    """({joint: bone}, {joint: "name" or "structure"}) found from obj's bone names and structure."""
    return mapping.auto_map(armature_bones(obj))


def bone_map(obj):
    """{canonical joint: bone name}: the mapping saved on the armature (the panel's Bone Mapping),
    or the automatic one by name and structure when none is saved."""
    saved = getattr(obj.data, "sar_bone_map", None)
    if not saved:
        return auto_map(obj)[0]
    out = {}
    for item in saved:
        if not item.bone:
            continue
        if item.joint not in mapping.CANONICAL:
            raise FillError(f"the saved bone mapping names an unknown joint {item.joint!r}; "
                            f"press Auto-Map Bones in the SAR panel")
        if item.bone not in obj.data.bones:
            raise FillError(f"joint {item.joint} is mapped to bone {item.bone!r}, which "
                            f"{obj.data.name!r} lacks; fix it in the SAR panel's Bone Mapping")
        out[item.joint] = item.bone
    return {j: out[j] for j in mapping.CANONICAL if j in out}


def bone_map_reasons(obj):
    """({joint: bone}, {joint: reason}) as a fill uses them: the saved mapping, each row with the
    reason it was saved with ("name", "structure", "edited" once the user picked the bone), or
    else the automatic one."""
    if not getattr(obj.data, "sar_bone_map", None):
        return auto_map(obj)
    found = bone_map(obj)
    why = {row.joint: row.reason or "saved" for row in obj.data.sar_bone_map if row.joint in found}
    return found, why


def mapping_rows(obj, found=None, why=None):
    """[(joint, bone or "", reason)] for every canonical joint, as the panel and the batch
    command's --show-map list them; by default the mapping a fill would use."""
    if found is None:
        found, why = bone_map_reasons(obj)
    hips = obj.data.bones.get(found.get("Hips", ""))
    rows = []
    for joint in mapping.CANONICAL:
        if joint in found:
            rows.append((joint, found[joint], why.get(joint, "saved")))
        elif joint == "joint_Root" and hips is not None and hips.parent is None:
            rows.append((joint, "", "the armature object (no bone above the hips)"))
        else:
            rows.append((joint, "", "not found"))
    return rows


def store_bone_map(armature, found, reasons=None):
    """Save {joint: bone} on the armature data as the editable list the panel shows, one row per
    canonical joint (an empty bone leaves the joint unmapped), with each joint's reason."""
    rows = armature.sar_bone_map
    rows.clear()
    for joint in mapping.CANONICAL:
        row = rows.add()
        row.joint, row.bone = joint, found.get(joint, "")
        row.reason = (reasons or {}).get(joint, "edited") if row.bone else ""


def read_map_file(path, obj):
    """{joint: bone} from a JSON file of the form the panel saves ({"Hips": "pelvis", ...}),
    checked against obj's bones; every problem is one line naming the file and the fix."""
    import json
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as e:
        raise FillError(f"--map {path}: cannot read it ({e.strerror})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        where = f" (line {e.lineno}, column {e.colno})" if hasattr(e, "lineno") else ""
        raise FillError(f"--map {path} is not JSON{where}: give an object of joint: bone "
                        f"names, e.g. {{\"Hips\": \"pelvis\"}}") from None
    if not isinstance(data, dict) or not all(isinstance(v, str) for v in [*data, *data.values()]):
        raise FillError(f"--map {path} must be one JSON object of joint: bone names, "
                        f"e.g. {{\"Hips\": \"pelvis\"}}")
    unknown = [j for j in data if j not in mapping.CANONICAL]
    if unknown:
        raise FillError(f"--map {path} names unknown joint(s) {', '.join(map(repr, unknown))}; "
                        f"the joints are {', '.join(mapping.CANONICAL)}")
    missing = [f"{j}: {b!r}" for j, b in data.items() if b and b not in obj.data.bones]
    if missing:
        raise FillError(f"--map {path} maps {', '.join(missing)}, which armature {obj.name!r} "
                        f"lacks; use its bone names")
    return {j: data[j] for j in mapping.CANONICAL if data.get(j)}


@dataclass
class _Bone:
    joint: int            # canonical joint index, -1 for a bone only posed through
    name: str
    mode: str
    parent: int           # index in Rig.chain, -1 at the top
    rel: np.ndarray       # (4, 4) Rest_parent^-1 Rest
    rest: np.ndarray      # (3, 3) rest rotation in canonical axes
    curves: list          # (data_path, index, fcurve or None, value): rotation, then the hip location
    context: list         # location channels read but never written (the hip's ancestors)
    is_root: bool

    @property
    def n_rot(self):
        return len(self.curves) - 3 if self.is_root else len(self.curves)


class Rig:
    """The bones that carry the canonical joints, and every bone they hang from."""

    def __init__(self, obj, model, bones_map=None):
        if obj is None or obj.type != "ARMATURE":
            raise FillError("the active object is not an armature; select the armature to fill")
        self.obj, self.model = obj, model
        self.map = bone_map(obj) if bones_map is None else dict(bones_map)
        try:
            mapping.check_core(self.map)
        except ValueError as e:
            raise FillError(str(e)) from None
        self.cbag = channelbag(obj)
        names = model.joint_names
        joint_of = {bone: names.index(j) for j, bone in self.map.items()}
        if len(joint_of) < len(self.map):
            raise FillError("one bone is mapped to two joints; give each joint its own bone "
                            "in the SAR panel's Bone Mapping")
        bones = obj.data.bones
        hips = bones[self.map["Hips"]]
        above_hips = {b.name for b in hips.parent_recursive}
        needed = {b.name for name in self.map.values() for b in [bones[name], *bones[name].parent_recursive]}
        order = sorted(needed, key=lambda n: (len(bones[n].parent_recursive), bones.find(n)))  # parents first
        index = {n: i for i, n in enumerate(order)}
        self.axes = AXES.T @ rot.quat_to_matrix(np.array(obj.matrix_world.to_quaternion()))  # armature -> canonical
        rests = dict(zip(order, rigids(bones, order)))
        self.chain = []
        for name in order:
            bone, pb = bones[name], obj.pose.bones[name]
            if not bone.use_inherit_rotation:
                raise FillError(f"bone {name!r} does not inherit its parent's rotation; turn on "
                                f"Inherit Rotation (Bone > Relations) to fill this rig")
            rest, parent = rests[name], bone.parent
            rel = rigid_inverse(rests[parent.name]) @ rest if parent else rest
            path, n = rotation_channels(pb.rotation_mode)
            chans = [(path, i) for i in range(n)]
            loc = [("location", i) for i in range(3)]
            if (name in above_hips or name == hips.name) and not bone.use_local_location:
                raise FillError(f"bone {name!r} has Local Location off; turn it on "
                                f"(Bone > Relations) to fill this rig")
            self.chain.append(_Bone(
                joint=joint_of.get(name, -1), name=name, mode=pb.rotation_mode,
                parent=index[parent.name] if parent else -1, rel=rel, rest=self.axes @ rest[:3, :3],
                curves=self._curves(name, chans + (loc if name == hips.name else [])),
                context=self._curves(name, loc if name in above_hips else []),
                is_root=name == hips.name))
        self.bones = [b for b in self.chain if b.joint >= 0]
        self.hips = index[hips.name]
        heads = {b.joint: self.axes @ np.array(bones[b.name].head_local, dtype=np.float64)
                 for b in self.bones}
        self.align, self.scale = fit_skeleton(model, heads, self.map)

    def _curves(self, name, chans):
        pb = self.obj.pose.bones[name]
        out = []
        for p, i in chans:
            full = f'pose.bones["{bpy.utils.escape_identifier(name)}"].{p}'
            out.append((full, i, self.cbag.fcurves.find(full, index=i), getattr(pb, p)[i]))
        return out

    # ---- channels ------------------------------------------------------------------------

    def sample(self, frames):
        """Channel values (F, C) per mapped bone at `frames`, as the F-curves evaluate there."""
        return [self._evaluate(b, b.curves, frames) for b in self.bones]

    def _evaluate(self, b, curves, frames):
        vals = np.empty((len(frames), len(curves)))
        for c, (path, i, fc, default) in enumerate(curves):
            vals[:, c] = values_at(fc, frames, default, fc and read_now(self, fc))
        bad = ~np.isfinite(vals).all(axis=1)
        if bad.any():
            raise FillError(f"bone {b.name!r} has a NaN or infinite value at frame "
                            f"{int(frames[np.argmax(bad)])}; fix that key first")
        return vals

    def _basis(self, b, vals, loc):
        """(F, 4, 4) basis matrices from rotation channels and a location (F, 3) or None."""
        out = np.zeros((len(vals), 4, 4))
        out[:, :3, :3] = channels_to_matrix(vals, b.mode)
        out[:, 3, 3] = 1.0
        if loc is not None:
            out[:, :3, 3] = loc
        return out

    def _context(self, b, frames):
        return self._evaluate(b, b.context, frames) if b.context else None

    def _posed_through(self, b, frames, M):
        """Pose matrix (F, 4, 4) of a bone that is read, not written, from its own channels."""
        vals = self._evaluate(b, b.curves, frames)
        return self._parent(b, M, len(frames)) @ self._basis(b, vals, self._context(b, frames))

    def _parent(self, b, M, F):
        return np.broadcast_to(b.rel, (F, 4, 4)) if b.parent < 0 else M[b.parent] @ b.rel

    def _matrices(self, values, frames):
        """{chain index: (F, 4, 4) pose matrix, armature space} of every bone of the chain, the
        mapped ones posed by their channel values `values` at `frames`."""
        F = len(frames)
        M, given = {}, {id(b): v for b, v in zip(self.bones, values)}
        for i, b in enumerate(self.chain):
            if b.joint < 0:
                M[i] = self._posed_through(b, frames, M)
                continue
            vals = given[id(b)]
            loc = vals[:, b.n_rot:] if b.is_root else self._context(b, frames)
            M[i] = self._parent(b, M, F) @ self._basis(b, vals[:, :b.n_rot], loc)
        return M

    def joint_positions(self, values, frames):
        """(F, B, 3) heads of the mapped bones, armature units, posed by their channel values
        `values` at `frames`: where the animator sees a fill's joints (Key Reduction's bound)."""
        M = self._matrices(values, np.asarray(frames, dtype=np.float64))
        return np.stack([M[i][:, :3, 3] for i, b in enumerate(self.chain) if b.joint >= 0], axis=1)

    def mapped_parents(self):
        """Per mapped bone, the index in `bones` of the nearest mapped bone above it, or -1."""
        index = {i: k for k, i in enumerate(i for i, b in enumerate(self.chain) if b.joint >= 0)}
        out = []
        for b in self.bones:
            p = b.parent
            while p >= 0 and p not in index:
                p = self.chain[p].parent
            out.append(index.get(p, -1))
        return out

    def to_canonical(self, values, frames):
        """Mapped bones' channel values at `frames` -> (quats (F, J, 4), root (F, 3) metres)."""
        frames = np.asarray(frames, dtype=np.float64)
        F, J = len(frames), len(self.model.joint_names)
        G = np.repeat(np.eye(3)[None, None], F, axis=0).repeat(J, axis=1)  # (F, J, 3, 3)
        M = self._matrices(values, frames)
        for i, b in enumerate(self.chain):
            if b.joint >= 0:
                D = self.axes @ M[i][:, :3, :3] @ b.rest.T  # posed rotation away from rest, canonical axes
                G[:, b.joint] = D @ self.align[b.joint]
        hips = self.scale * (M[self.hips][:, :3, 3] @ self.axes.T)  # (F, 3) metres, canonical axes
        return self.canonical(G, {b.joint for b in self.bones}, hips, frames)

    def canonical(self, G, mapped, hips, frames):
        """(quats (F, J, 4), root (F, 3)) from the mapped joints' world rotations G (F, J, 3, 3)
        and the hips' position (F, 3) in metres, canonical axes; unmapped joints turn with
        their parent."""
        parents = self.model.parents
        for j, p in enumerate(parents):
            if j not in mapped:
                G[:, j] = G[:, p] if p >= 0 else np.eye(3)
        local = G.copy()
        for j, p in enumerate(parents):
            if p >= 0:
                local[:, j] = np.swapaxes(G[:, p], -1, -2) @ G[:, j]
        root = np.einsum("fji,fj->fi", G[:, 0], hips)  # the root is in the top joint's frame
        self._check_finite(local, root, frames)
        return rot.matrix_to_quat(local), root

    def _check_finite(self, local, root, frames):
        """Refuse a pose the model cannot take (a NaN never reaches it), naming the bone."""
        bad = ~np.isfinite(local).all(axis=(-1, -2))  # (F, J)
        bad[:, 0] |= ~np.isfinite(root).all(axis=-1)
        if bad.any():
            f, j = np.argwhere(bad)[0]
            joint = self.model.joint_names[j]
            bone = self.map.get(joint, self.map["Hips"])
            raise FillError(f"bone {bone!r} (joint {joint}) has no valid pose at frame "
                            f"{frames[f]:g}: its rest or keys give a NaN; check the bone's length "
                            f"and keys")

    def pose(self, frames):
        """Canonical (quats, root) of the rig as animated at `frames`."""
        return self.to_canonical(self.sample(frames), frames)

    def from_canonical(self, quats, root, previous, frames, segment=None):
        """Canonical (F, J, 4), (F, 3) at `frames` -> per mapped bone channel values (F, C),
        continuous with `previous` (per-bone (C,) values of the key before the first frame), or
        in runs: frame f continues from previous[bone][segment[f]] ((S, C); `segment` sorted)
        where its run starts, as every gap does from its own key."""
        frames = np.asarray(frames, dtype=np.float64)
        F = len(frames)
        if segment is None:
            segment, previous = np.zeros(F, dtype=int), [np.asarray(p)[None] for p in previous]
        G = retarget.global_rotations(rot.quat_to_matrix(quats), self.model.parents)  # (F, J, 3, 3)
        head = (np.einsum("fij,fj->fi", G[:, 0], root) / self.scale) @ self.axes  # (F, 3) armature
        M, out = {}, []
        prev = {id(b): p for b, p in zip(self.bones, previous)}
        for i, b in enumerate(self.chain):
            if b.joint < 0:
                M[i] = self._posed_through(b, frames, M)
                continue
            T = self._parent(b, M, F)
            W = self.axes.T @ G[:, b.joint] @ self.align[b.joint].T @ b.rest  # armature space
            T_inv = np.swapaxes(T[:, :3, :3], -1, -2)
            basis = T_inv @ W
            vals = matrix_to_channels(basis, b.mode, prev[id(b)], segment)
            if b.is_root:
                loc = np.einsum("fij,fj->fi", T_inv, head - T[:, :3, 3])
                M[i] = T @ self._basis(b, vals, loc)
                vals = np.concatenate([vals, loc], axis=1)
            else:
                M[i] = T @ self._basis(b, vals, self._context(b, frames))
            out.append(vals)
        euler_continuity(out, [b.mode for b in self.bones], previous, segment)
        return out

FITTED = {}  # fit_skeleton's last FITS results by their inputs: a refill opens the same rig again
FITS = 8


def fit_skeleton(model, heads, bone_of):
    """(alignments (J, 3, 3), metres per armature unit) of a rig whose mapped joints have their
    heads at `heads` ({joint index: (3,) canonical axes}); `bone_of` {joint name: bone} names
    the bones in errors. SLERP has no canonical skeleton to align with: identities and 1.
    A fit depends on the skeletons alone, so the fit of a rig opened again is not redone."""
    names = model.joint_names
    if model.offsets is None:
        return np.repeat(np.eye(3)[None], len(names), axis=0), 1.0
    key = (tuple(names), tuple(model.parents), np.asarray(model.offsets).tobytes(),
           tuple((j, np.asarray(h).tobytes()) for j, h in sorted(heads.items())))
    if key not in FITTED:
        FITTED[key] = _fit(model, heads, bone_of)
        while len(FITTED) > FITS:
            FITTED.pop(next(iter(FITTED)))
    align, scale = FITTED[key]
    return align.copy(), scale


def _fit(model, heads, bone_of):
    names = model.joint_names
    mapped = np.zeros(len(names), dtype=bool)
    at = np.zeros((len(names), 3))
    for j, h in heads.items():
        mapped[j], at[j] = True, h
    try:
        align = retarget.alignments(names, model.parents, model.offsets, mapped, at)
    except ValueError as e:
        joint = str(e).split(":")[0].split()[-1]
        raise FillError(f"bone {bone_of[joint]!r} cannot be aligned with the model's "
                        f"skeleton ({e}); give its child bones length or map other "
                        f"bones in the SAR panel's Bone Mapping") from None
    canon = rig = 0.0  # the canonical legs' length over the rig's
    for leg in LEGS:
        for a, b in zip(leg[:-1], leg[1:]):
            i, k = names.index(a), names.index(b)
            canon += np.linalg.norm(model.offsets[k])
            rig += np.linalg.norm(at[k] - at[i])
    if rig < 1e-9:
        raise FillError("the rig's legs have no length (the leg bones' heads coincide); "
                        "check the bone mapping")
    return align, canon / rig


def rigids(bones, names):
    """_rigid of the named bones' rests, (n, 4, 4), read in one call: a bone's matrix_local
    read alone costs tens of microseconds."""
    flat = np.empty(len(bones) * 16, dtype=np.float32)
    bones.foreach_get("matrix_local", flat)
    return rigid(flat.reshape(-1, 4, 4).transpose(0, 2, 1)[[bones.find(n) for n in names]])
