"""BVH out as it came in: the input file with only the filled frames' lines rewritten.

Blender's exporter writes its own Z-up axes and bone layout, so a pipeline reading the result
back would get another skeleton. Here the input's text is kept byte for byte (hierarchy,
offsets, channel order, units, frame time, number format, line endings) and each filled frame's
line is recomputed from the armature Blender's importer built from that file, undoing its
conversion exactly: importer bone b with rest rotation R_b (file axes) has basis
B = R_b^T E R_b for the file's local rotation E, and location R_b^T (p - offset).
"""
import bpy
import numpy as np

from ..core import rotations as rot
from ..core.bvh import split_lines
from ..core.errors import FillError
from ..core.files import replacing
from .fcurves import channelbag, key_co, values_at
from .rig import AXES

_POS = ("Xposition", "Yposition", "Zposition")


def file_rest(bone):
    """A bone's rest rotation (3, 3) in the BVH file's axes, as Blender's importer built it (the
    import's axis conversion is applied to the rests), made exactly orthonormal."""
    return rot.quat_to_matrix(rot.matrix_to_quat(AXES.T @ np.array(bone.matrix_local)[:3, :3]))


def channel_values(obj, bvh, frames, reference):
    """(len(frames), C) the file's channel values of obj's animation at Blender `frames` (the file's
    frame f is Blender frame f + 1), with Euler triples chosen nearest `reference` (F, C): the
    file's own values there, so unchanged poses give back the file's numbers."""
    cbag = channelbag(obj)
    frames = np.asarray(frames, dtype=int)
    out = np.array(reference, dtype=np.float64, copy=True)
    col = 0
    for j, (name, chans) in enumerate(zip(bvh.names, bvh.channels)):
        bone, pb = obj.data.bones.get(name), obj.pose.bones.get(name)
        if bone is None:
            raise FillError(f"the armature has no bone {name!r} for the BVH joint of that name; "
                            f"was it renamed after the import?")
        rest = file_rest(bone)

        def curves(prop, n):
            path = f'pose.bones["{bpy.utils.escape_identifier(name)}"].{prop}'
            found = [cbag.fcurves.find(path, index=i) for i in range(n)]
            return np.stack([values_at(fc, frames, getattr(pb, prop)[i],
                                       fc and key_co(fc.keyframe_points).T)
                             for i, fc in enumerate(found)], axis=1)

        pos = [i for i, c in enumerate(chans) if c in _POS]
        rots = [i for i, c in enumerate(chans) if c not in _POS]
        if pos:
            p = curves("location", 3) @ rest.T + bvh.offsets[j]
            for i in pos:
                out[:, col + i] = p[:, _POS.index(chans[i])]
        if rots:
            if pb.rotation_mode in ("QUATERNION", "AXIS_ANGLE"):
                raise FillError(f"bone {name!r} is in {pb.rotation_mode} mode; BVH out needs the "
                                f"Euler modes Blender's BVH importer sets")
            order = pb.rotation_mode[::-1]  # Blender 'YXZ' is R = Rz Rx Ry: our "ZXY"
            e = curves("rotation_euler", 3)[:, ["XYZ".index(a) for a in order]]
            basis = rot.euler_to_matrix(e, order)
            file_order = "".join(chans[i][0] for i in rots)
            E = rest @ basis @ rest.T
            ref = np.radians(reference[:, [col + i for i in rots]])
            angles = rot.euler_continuity(rot.matrix_to_euler(E, file_order), ref)
            for k, i in enumerate(rots):
                out[:, col + i] = np.degrees(angles[:, k])
        col += len(chans)
    return out


def motion_rows(lines):
    """Indices of the motion's frame lines among a BVH's `lines` (split_lines)."""
    m = next(i for i, l in enumerate(lines) if l.strip() == "MOTION")
    return [i for i in range(m + 3, len(lines)) if lines[i].split()]


def write_filled(path, text, bvh, obj, frames, reuse=None):
    """Write `text` (the input BVH) to `path` with the lines of Blender `frames` recomputed from
    obj's action, and with `reuse` (text of an earlier output of this input, Blender frames) those
    frames' lines as it has them; every other byte is the input's. Replaced whole or not at all
    (core.files)."""
    lines = split_lines(text)
    rows = motion_rows(lines)
    if reuse is not None:
        old = split_lines(reuse[0])
        old_rows = motion_rows(old)
        for f in reuse[1]:
            lines[rows[f - 1]] = old[old_rows[f - 1]]
    frames = np.asarray(sorted(frames), dtype=int)
    if len(frames):
        values = channel_values(obj, bvh, frames, bvh.values[frames - 1])
        if not (np.isfinite(values).all() and np.abs(values).max() < 1e30):
            raise FillError("the filled motion has non-finite values; nothing was written")
        fmt = " ".join(["%.6f"] * values.shape[1])
        for f, row in zip(frames.tolist(), values.tolist()):
            line = lines[rows[f - 1]]
            lines[rows[f - 1]] = fmt % tuple(row) + line[len(line.rstrip("\r\n")):]
    with replacing(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            f.write("".join(lines))
