"""BVH in, fast: Blender's importer builds the armature from the file's first frame, and the keys of
every frame are written in bulk from the project's own parse of the file.

Blender's importer sets each key with one Python assignment, a large share of a long clip's
import. Here it runs on a one-frame copy (the armature, rests, rotation modes, action, slots and
scene frame rate are its own), then each curve it made gets every frame at once with the
importer's own conversion: basis R^T E R for the file's local rotation E and the bone's rest
rotation R (file axes), location R^T (p - offset), linear interpolation.
"""
import contextlib
import io
import tempfile
from pathlib import Path

import bpy
import numpy as np

from . import bvh_out
from ..core import rotations as rot
from ..core.bvh import split_lines
from ..core.errors import FillError
from .fcurves import channelbag

_POS = ("Xposition", "Yposition", "Zposition")


def _first_frame(text):
    """The file's text with only its first frame: what Blender's importer needs for the armature."""
    lines = split_lines(text)
    m = next(i for i, l in enumerate(lines) if l.strip() == "MOTION")
    first = next(l for l in lines[m + 3:] if l.split())
    return "".join(lines[:m + 1]) + "Frames: 1\n" + lines[m + 2].rstrip("\r\n") + "\n" + first


def import_bvh(path, text, bvh):
    """Import `path` (already parsed: `text`, `bvh`) as Blender's importer would, with frame 1 the
    file's frame 0; returns the armature object."""
    import addon_utils
    addon_utils.enable("io_anim_bvh", default_set=True)
    with tempfile.TemporaryDirectory() as tmp:
        short = Path(tmp) / Path(path).name  # the armature and action are named after the file
        short.write_text(_first_frame(text), encoding="utf-8")
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                bpy.ops.import_anim.bvh(filepath=str(short), rotate_mode="NATIVE", frame_start=1,
                                        use_fps_scale=False, update_scene_fps=True)
        except RuntimeError as e:  # a file our parser reads but Blender's importer does not
            lines = [l.strip() for l in str(e).splitlines() if l.strip() and not l.startswith("Location:")]
            raise FillError(f"{path}: Blender's BVH importer cannot read it: "
                            f"{lines[-1] if lines else 'unknown error'}") from None
    obj = bpy.context.object
    missing = [n for n in bvh.names if n not in obj.data.bones]
    if missing:
        raise FillError(f"{path}: Blender's BVH importer renamed joint {missing[0]!r} (names longer "
                        f"than 63 bytes or with spaces); rename it in the file")
    _write_keys(obj, bvh)
    return obj


def _write_keys(obj, bvh):
    cbag = channelbag(obj)
    F = len(bvh.values)
    curves, turns = [], []  # (data path, index, values); (bone's data path, Euler order, angles)
    col = 0
    for j, (name, chans) in enumerate(zip(bvh.names, bvh.channels)):
        bone, pb = obj.data.bones[name], obj.pose.bones[name]
        rest = bvh_out.file_rest(bone)
        esc = bpy.utils.escape_identifier(name)
        pos = [col + chans.index(c) for c in _POS if c in chans]
        rots = [col + i for i, c in enumerate(chans) if c not in _POS]
        if pos:
            loc = (bvh.values[:, pos] - bvh.offsets[j]) @ rest  # R^T (p - offset), row vectors
            curves += [(f'pose.bones["{esc}"].location', i, loc[:, i]) for i in range(3)]
        if rots:
            E = rot.euler_to_matrix(np.radians(bvh.values[:, rots]), bvh.euler_order(j))
            order = pb.rotation_mode[::-1]  # Blender 'YXZ' is R = Rz Rx Ry: our "ZXY"
            turns.append((f'pose.bones["{esc}"].rotation_euler', order,
                          rot.matrix_to_euler(rest.T @ E @ rest, order)))
        col += len(chans)
    if turns:  # continuity frame after frame, every bone at once; the importer starts from zero
        angles = rot.euler_continuity_sequence(np.stack([t[2] for t in turns], axis=1),
                                               np.zeros((len(turns), 3)))
        for k, (data_path, order, _) in enumerate(turns):
            xyz = np.empty((F, 3))
            xyz[:, ["XYZ".index(a) for a in order]] = angles[:, k]
            curves += [(data_path, i, xyz[:, i]) for i in range(3)]
    frames = np.arange(1, F + 1, dtype=np.float32)
    linear = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value
    for data_path, index, values in curves:
        fc = cbag.fcurves.find(data_path, index=index)
        fc.keyframe_points.clear()
        fc.keyframe_points.add(F)
        fc.keyframe_points.foreach_set("co", np.stack([frames, values.astype(np.float32)], 1).ravel())
        fc.keyframe_points.foreach_set("interpolation", np.full(F, linear, dtype=np.int32))
        fc.update()
