"""A bone's rotation channels (quaternion, axis-angle or Euler in any order) to and from
rotations, continuous from frame to frame, and rigid rest matrices: the numpy half of the map
between a rig's F-curves and canonical poses (blender/rig.py reads and writes the curves)."""
import numpy as np

from . import rotations as rot


def rotation_channels(mode):
    if mode == "QUATERNION":
        return "rotation_quaternion", 4
    if mode == "AXIS_ANGLE":
        return "rotation_axis_angle", 4
    return "rotation_euler", 3


def rigid(matrix):
    """A bone's rest matrix (4, 4), or several (..., 4, 4), with its rotation made exactly
    orthonormal: Blender's float32 rests are off by up to 1e-5, which would spoil exact round
    trips."""
    m = np.array(matrix, dtype=np.float64)
    m[..., :3, :3] = rot.quat_to_matrix(rot.matrix_to_quat(m[..., :3, :3]))
    return m


def rigid_inverse(m):
    """The inverse of a rigid (4, 4) matrix (rigid): its rotation transposed, without a LAPACK
    call, which took a millisecond or more per bone beside a busy core."""
    out = np.eye(4)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return out


def channels_to_quat(vals, mode):
    if mode == "QUATERNION":
        return rot.normalize(vals[:, :4])
    if mode == "AXIS_ANGLE":
        return rot.aa_to_quat(rot.normalize(vals[:, 1:4]) * vals[:, :1])
    order = mode[::-1]  # Blender 'XYZ' applies X first: R = Rz Ry Rx, our "ZYX"
    return rot.matrix_to_quat(rot.euler_to_matrix(vals[:, ["XYZ".index(a) for a in order]], order))


def channels_to_matrix(vals, mode):
    """(F, C) rotation channels -> (F, 3, 3); Euler straight to the matrix, without a quaternion."""
    if mode in ("QUATERNION", "AXIS_ANGLE"):
        return rot.quat_to_matrix(channels_to_quat(vals, mode))
    order = mode[::-1]
    return rot.euler_to_matrix(vals[:, ["XYZ".index(a) for a in order]], order)


def matrix_to_channels(m, mode, prev, segment=None):
    """(F, 3, 3) -> (F, C) as quat_to_channels; Euler straight from the matrix."""
    if mode in ("QUATERNION", "AXIS_ANGLE"):
        return quat_to_channels(rot.matrix_to_quat(m), mode, prev, segment)
    order = mode[::-1]
    out = np.empty((len(m), 3))
    out[:, ["XYZ".index(a) for a in order]] = rot.matrix_to_euler(m, order)
    return out


def quat_to_channels(q, mode, prev, segment=None):
    """(F, 4) -> (F, C) in `mode`; quaternion and axis-angle continuous with `prev` (C,) and
    frame to frame, or in runs from prev[segment[f]] ((S, C)) as in Rig.from_canonical (Euler
    angles are made continuous by the caller)."""
    if mode in ("QUATERNION", "AXIS_ANGLE"):
        prev = np.asarray(prev, dtype=np.float64)
        if segment is None:
            segment, prev = np.zeros(len(q), dtype=int), prev[None]
        ref = channels_to_quat(prev[:, :4], mode) if mode == "AXIS_ANGLE" else prev[:, :4]
        q = rot.quat_continuity_from(q, ref, segment)
        if mode == "QUATERNION":
            return q
        s = np.linalg.norm(q[:, 1:], axis=1, keepdims=True)
        angle = 2.0 * np.arctan2(s, q[:, :1])
        axis = np.where(s > 1e-9, q[:, 1:] / np.maximum(s, 1e-12), rot.normalize(prev[segment, 1:4]))
        return np.concatenate([angle, axis], axis=1)
    return matrix_to_channels(rot.quat_to_matrix(q), mode, prev)  # Euler: continuity is the
    # caller's (Rig.from_canonical, for all bones at once)


def euler_continuity(out, modes, previous, segment):
    """Make the Euler channels of `out` (per bone (F, C)) continuous in place, every Euler bone
    at once, frame after frame from previous[bone][segment[f]] ((S, C)), each in its own axis
    order (the flipped solution changes the middle angle)."""
    euler = [i for i, m in enumerate(modes) if m not in ("QUATERNION", "AXIS_ANGLE")]
    if not euler:
        return
    idx = [["XYZ".index(a) for a in modes[i][::-1]] for i in euler]
    angles = np.stack([out[i][:, x] for i, x in zip(euler, idx)], axis=1)  # (F, E, 3)
    refs = np.stack([previous[i][:, x] for i, x in zip(euler, idx)], axis=1)  # (S, E, 3)
    angles = rot.euler_continuity_runs(angles, refs, segment)
    for k, (i, x) in enumerate(zip(euler, idx)):
        out[i][:, x] = angles[:, k]
