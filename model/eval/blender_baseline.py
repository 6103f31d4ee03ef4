"""The "Blender's default" baseline: what an animator gets without the add-on.

A clip goes through Blender's own BVH importer (Euler channels in the file's order, default axes,
scale 1), keys are set only at the known frames with Blender's default interpolation (Bezier with
auto-clamped handles) and bpy's F-curves fill the rest. The result is mapped back into the space of
sar_addon.core.bvh.read_bvh, so that it is scored exactly like the model's output.
"""
import contextlib
import io
import os
import tempfile
import zipfile

import bpy
import addon_utils  # importable only once bpy has put Blender's scripts on the path
import numpy as np
from bpy_extras.io_utils import axis_conversion

from sar_addon.blender.fcurves import channelbag
from sar_addon.core.rotations import euler_to_matrix, matrix_to_quat

# The importer's defaults, spelled out: they fix the inverse mapping below.
_AXIS_FORWARD, _AXIS_UP = "-Z", "Y"
_FRAME_START = 1  # the file's frame 0 lands on Blender frame 1
_CM_TO_M = 0.01
_KEY = bpy.types.Keyframe.bl_rna.properties
_BEZIER = _KEY["interpolation"].enum_items["BEZIER"].value
_AUTO_CLAMPED = _KEY["handle_left_type"].enum_items["AUTO_CLAMPED"].value


@contextlib.contextmanager
def extracted(zip_path, member):
    """A zip member as a temporary .bvh file, since the importer only takes a path."""
    with zipfile.ZipFile(zip_path) as z:
        data = z.read(member)
    fd, path = tempfile.mkstemp(suffix=".bvh")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        yield path
    finally:
        os.remove(path)


def _import(bvh_path):
    if not os.path.isfile(bvh_path):
        raise FileNotFoundError(f"BVH file {bvh_path!r} does not exist; pass the path of a .bvh file")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("io_anim_bvh", default_set=True)
    with contextlib.redirect_stdout(io.StringIO()):  # the importer prints progress per clip
        bpy.ops.import_anim.bvh(filepath=str(bvh_path), rotate_mode="NATIVE", axis_forward=_AXIS_FORWARD,
                                axis_up=_AXIS_UP, global_scale=1.0, frame_start=_FRAME_START,
                                use_fps_scale=False)
    return bpy.context.object


class _Clip:
    """The imported armature's pose channels as arrays, and the map from bone space to BVH space.

    The importer keys bone-space channels B = rest^-1 @ R_bvh @ rest (rest: the bone's rest
    orientation in the file's axes) and loc = rest^-1 @ (p_bvh - offset), then rotates the whole
    armature by the axis conversion G, which leaves bone-space channels alone and turns each rest
    matrix into G @ rest. So rest = G^T @ matrix_local, and the inverse is exact.
    """

    def __init__(self, arm, root_joint):
        cbag = channelbag(arm)
        g = np.array(axis_conversion(from_forward=_AXIS_FORWARD, from_up=_AXIS_UP), dtype=np.float64)
        bones = list(arm.data.bones)  # depth-first, i.e. the file's joint order
        self.names = [b.name for b in bones]
        if root_joint not in self.names:
            raise ValueError(f"root joint {root_joint!r} is not in the BVH; pick one of {self.names}")
        self.root = self.names.index(root_joint)
        self.rest = np.stack([g.T @ np.array(b.matrix_local.to_3x3()) for b in bones])  # (J, 3, 3)
        root = bones[self.root]
        head = np.array(root.head_local) - (np.array(root.parent.head_local) if root.parent else 0.0)
        self.root_offset = g.T @ head  # (3,) the root's OFFSET in the file
        # Blender's 'ZXY' applies Z first, i.e. R = Ry Rx Rz: our order is the reversed string.
        self.orders = [arm.pose.bones[b.name].rotation_mode[::-1] for b in bones]
        paths = [(f'pose.bones["{bpy.utils.escape_identifier(b.name)}"].rotation_euler', i)
                 for b in bones for i in range(3)]
        paths += [(f'pose.bones["{bpy.utils.escape_identifier(root.name)}"].location', i) for i in range(3)]
        self.curves = [cbag.fcurves.find(p, index=i) for p, i in paths]
        missing = [f"{p}[{i}]" for (p, i), c in zip(paths, self.curves) if c is None]
        if missing:
            raise ValueError(f"imported armature lacks {missing[0]} ({len(missing)} curves missing); the BVH "
                             f"needs rotation channels on every joint and position channels on {root.name!r}")
        n = len(self.curves[0].keyframe_points)
        self.values = np.empty((n, len(self.curves)))  # (T, C) one key per frame, as imported
        buf = np.empty(2 * n, dtype=np.float32)
        for c, fc in enumerate(self.curves):
            if len(fc.keyframe_points) != n:
                raise ValueError(f"curve {fc.data_path}[{fc.array_index}] has {len(fc.keyframe_points)} keys, "
                                 f"expected one per frame ({n})")
            fc.keyframe_points.foreach_get("co", buf)
            self.values[:, c] = buf[1::2]
        self.n_frames = n

    def to_bvh(self, values):
        """(..., C) pose channels -> (quats (..., J, 4), root (..., 3) in metres)."""
        j = len(self.orders)
        eul = values[..., :3 * j].reshape(values.shape[:-1] + (j, 3))  # (..., J, 3) Blender x, y, z
        quats = np.empty(eul.shape[:-1] + (4,))
        for k, order in enumerate(self.orders):
            b = euler_to_matrix(eul[..., k, ["XYZ".index(a) for a in order]], order)
            quats[..., k, :] = matrix_to_quat(self.rest[k] @ b @ self.rest[k].T)
        loc = values[..., 3 * j:]
        root = (loc @ self.rest[self.root].T + self.root_offset) * _CM_TO_M
        return quats, root


def scratch_curves(count):
    """F-curves in an unassigned action, refilled per window, so nothing in the scene changes."""
    action = bpy.data.actions.new("sar_baseline_scratch")
    slot = action.slots.new("OBJECT", "Scratch")
    strip = action.layers.new("Layer").strips.new(type='KEYFRAME')
    cbag = strip.channelbag(slot, ensure=True)  # the layered-action API of 4.4 and later
    return [cbag.fcurves.new(f"scratch{c}", index=0) for c in range(count)]


def fill_curves(curves, key_frames, key_values, frames, known=None):
    """Keys (K,) at key_frames with key_values (K, C), evaluated at frames (N,) -> (N, C); with
    `known` (K, C), curve c keys only the rows where known[:, c] (keys on some bones only)."""
    out = np.empty((len(frames), len(curves)))
    for c, fc in enumerate(curves):
        rows = slice(None) if known is None else known[:, c]
        co = np.stack([key_frames[rows], key_values[rows, c]], axis=1).astype(np.float32)
        k = len(co)
        kp = fc.keyframe_points
        kp.clear()
        kp.add(k)
        kp.foreach_set("co", co.ravel())
        kp.foreach_set("interpolation", [_BEZIER] * k)
        kp.foreach_set("handle_left_type", [_AUTO_CLAMPED] * k)
        kp.foreach_set("handle_right_type", [_AUTO_CLAMPED] * k)
        fc.update()
        ev = fc.evaluate
        out[:, c] = [ev(f) for f in frames]
    return out


def blender_default_fill(bvh_path, windows, root_joint="Hips") -> tuple:
    """windows: list of (start_frame, known) with known a (N,) bool array, or (N, J + 1) for keys
    on some bones only (per BVH joint in file order, the root's position last: each bone keyed
    on its own frames, as an animator keys it), start_frame 0-based into the clip's frames.
    Returns (quats (W, N, J, 4), root (W, N, 3)) in read_bvh's space (local rotations of the BVH
    joints in file order, w,x,y,z; root = root_joint's position channels in metres) for every
    frame of each window: the file's values where known, Blender's interpolation elsewhere."""
    if not windows:
        raise ValueError("windows is empty; pass at least one (start_frame, known) pair")
    knowns = [np.asarray(known, dtype=bool) for _, known in windows]
    if any(k.ndim not in (1, 2) for k in knowns) or len({k.shape for k in knowns}) != 1:
        raise ValueError("every window's known must be a bool array of one common length N, "
                         "(N,) or (N, J + 1)")
    clip = _Clip(_import(bvh_path), root_joint)
    curves = scratch_curves(clip.values.shape[1])
    j = len(clip.names)
    column = np.append(np.repeat(np.arange(j), 3), [j] * 3)  # each curve's joint; location: J
    if knowns[0].ndim == 2 and knowns[0].shape[1] != j + 1:
        raise ValueError(f"known has {knowns[0].shape[1]} columns per frame; this BVH has {j} "
                         f"joints, so pass {j + 1} (the root's position last)")
    n = len(knowns[0])
    out = np.empty((len(windows), n, clip.values.shape[1]))  # (W, N, C)
    for w, ((start, _), known) in enumerate(zip(windows, knowns)):
        if not 0 <= start <= clip.n_frames - n:
            raise ValueError(f"window {w} starts at frame {start}; with N={n} it must start in "
                             f"[0, {clip.n_frames - n}] for this {clip.n_frames}-frame clip")
        mask = known[:, column] if known.ndim == 2 else np.repeat(known[:, None], len(column), 1)
        if not mask.any(0).all():
            col = column[np.argmin(mask.any(0))]
            lacking = clip.names[col] if col < j else f"{root_joint}'s position"
            raise ValueError(f"window {w} has no known frame for {lacking}; mark at least one "
                             f"frame of every joint as known")
        idx = np.flatnonzero(mask.any(1))
        frames = _FRAME_START + start + np.arange(n, dtype=np.float64)
        out[w] = fill_curves(curves, frames[idx], clip.values[start + idx], frames, mask[idx])
    return clip.to_bvh(out)
