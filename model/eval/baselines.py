"""Classical in-betweening baselines, in plain numpy: the reference points every model must beat.

Each `fill(quats (B, N, J, 4), root (B, N, 3), known (B, N)) -> (quats, root)` fills the generated
frames from the nearest known frame before and after each one (any number of known frames, anywhere)
and returns the known frames bit-identical. Frames before the first or after the last known frame
hold the nearest known one.
"""
import numpy as np

from sar_addon.core.rotations import aa_to_quat, quat_slerp, quat_to_aa


def _check(quats, root, known):
    quats, root, known = np.asarray(quats), np.asarray(root), np.asarray(known)
    if quats.ndim != 4 or quats.shape[-1] != 4:
        raise ValueError(f"quats must be (B, N, J, 4), got {quats.shape}")
    if root.shape != quats.shape[:2] + (3,):
        raise ValueError(f"root must be (B, N, 3) = {quats.shape[:2] + (3,)}, got {root.shape}")
    if known.dtype != bool or known.shape != quats.shape[:2]:
        raise ValueError(f"known must be a bool array of shape {quats.shape[:2]}, got {known.dtype} {known.shape}")
    if not known.any(axis=1).all():
        raise ValueError("every window needs at least one known frame to fill from")
    return quats, root, known


def _brackets(known):
    """Per frame: indices of the known frames to blend (b, prev, next) and the weight t of next.

    Known frames get prev == next == themselves; frames outside the known range get the nearest
    known frame twice, so that every method holds it there.
    """
    b, n = known.shape
    idx = np.broadcast_to(np.arange(n), (b, n))
    prev = np.maximum.accumulate(np.where(known, idx, -1), axis=1)
    nxt = np.minimum.accumulate(np.where(known, idx, n)[:, ::-1], axis=1)[:, ::-1]
    prev = np.where(prev < 0, nxt, prev)
    nxt = np.where(nxt >= n, prev, nxt)
    gap = nxt - prev
    t = np.where(gap > 0, (idx - prev) / np.maximum(gap, 1), 0.0)  # (B, N)
    rows = np.arange(b)[:, None]
    return rows, prev, nxt, t


def _lerp(x, rows, prev, nxt, t):
    t = t.reshape(t.shape + (1,) * (x.ndim - 2))
    return (1.0 - t) * x[rows, prev] + t * x[rows, nxt]


def _keep_known(filled, original, known):
    mask = known.reshape(known.shape + (1,) * (original.ndim - 2))
    return np.where(mask, original, filled.astype(original.dtype))


def slerp(quats, root, known):
    """Per-joint quaternion SLERP between the bracketing known frames; root linear."""
    quats, root, known = _check(quats, root, known)
    rows, prev, nxt, t = _brackets(known)
    q = quat_slerp(quats[rows, prev], quats[rows, nxt], t[..., None])  # (B, N, J, 4)
    return _keep_known(q, quats, known), _keep_known(_lerp(root, rows, prev, nxt, t), root, known)


def linear(quats, root, known):
    """Linear interpolation of axis-angle vectors (angle in [0, pi]); root linear.

    Cheaper than SLERP but not on the geodesic: it drifts off the shortest path when the two
    keys' axes differ, and takes the long way when their axis-angles point in opposite directions.
    """
    quats, root, known = _check(quats, root, known)
    rows, prev, nxt, t = _brackets(known)
    q = aa_to_quat(_lerp(quat_to_aa(quats), rows, prev, nxt, t))
    return _keep_known(q, quats, known), _keep_known(_lerp(root, rows, prev, nxt, t), root, known)


def zero_velocity(quats, root, known):
    """Hold the previous known pose, rotations and root (the next one before the first key)."""
    quats, root, known = _check(quats, root, known)
    rows, prev, _, _ = _brackets(known)
    return _keep_known(quats[rows, prev], quats, known), _keep_known(root[rows, prev], root, known)


BASELINES = {"slerp": slerp, "linear": linear, "zero_velocity": zero_velocity}
