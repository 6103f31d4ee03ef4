"""Key Reduction: each generated channel as few Bezier keys as keep Blender's own evaluation of
the F-curve within a tolerance of the dense fill, so that an animator edits a handful of keys
rather than one per frame.

A fitted key has aligned handles a third of the way to each neighbour (so that the curve's time is
linear in its parameter and the value is a cubic Hermite piece), with the slope that fits the
frames on both sides best in least squares. The user's keys are never touched: their handles are
whatever Blender computes for them (auto handles follow the new neighbours, as with any key
inserted next to them), read back after each write and fitted around. Keys are added greedily at
the worst frame of every piece still off, and the result is checked with `FCurve.evaluate` on
every filled frame, so Blender's evaluation, not this module's model of it, has the last word.
"""
import math

import bpy
import numpy as np

from ..core import keyfit
from .fcurves import KEY_FIELDS

_KEY = bpy.types.Keyframe.bl_rna.properties
_BEZIER, _LINEAR, _CONSTANT = keyfit.BEZIER, keyfit.LINEAR, keyfit.CONSTANT
assert all(_KEY["interpolation"].enum_items[n].value == v for n, v in
           (("BEZIER", _BEZIER), ("LINEAR", _LINEAR), ("CONSTANT", _CONSTANT)))
_ALIGNED = _KEY["handle_left_type"].enum_items["ALIGNED"].value
# The default tolerance: on held-out walks keyed every 30 frames it writes a key in 4 to 7 filled
# frames, where the motion capture itself needs one in 3.
DEGREES, MILLIMETRES = 0.5, 2.0


def channel_tolerance(data_path, degrees, millimetres, metres_per_unit):
    """A channel's tolerance in its own unit: locations in armature units; Euler angles and the
    axis-angle's angle in radians; quaternion components half the angle (a component off by e
    turns the bone by about 2e); the axis-angle's axis components the angle in radians."""
    if data_path.endswith(".location"):
        return millimetres / 1000.0 / metres_per_unit
    angle = math.radians(degrees)
    if data_path.endswith(".rotation_quaternion"):
        return angle / 2
    return angle


def _read(kp, name, width, dtype=np.float64):
    out = np.empty(len(kp) * width, dtype=np.float32 if dtype is np.float64 else dtype)
    kp.foreach_get(name, out)
    return out.reshape(len(kp), width).astype(dtype) if width > 1 else out.astype(dtype)


def reduce_curve(fc, frames, values, tolerance, max_rounds=64):
    """Add to `fc` (which holds the user's keys and none at `frames`) as few keys as keep its
    evaluation within `tolerance` of `values` at every frame of `frames`; returns their frames."""
    kp = fc.keyframe_points
    user = {name: _read(kp, name, width, dtype) for name, width, dtype in KEY_FIELDS}
    user_frames = np.round(user["co"][:, 0]).astype(int)
    frames = np.asarray(frames, dtype=int)
    values = np.asarray(values, dtype=np.float64)
    at = dict(zip(frames.tolist(), values.tolist()))
    knots = {int(f) + 1 for f, i in zip(user_frames, user["interpolation"])  # easing modes:
             if i not in (_BEZIER, _LINEAR, _CONSTANT) and int(f) + 1 in at}  # a one-frame piece
    memo = {}
    for _ in range(max_rounds):
        ks = sorted(knots)
        _set_keys(fc, user, ks, [at[k] for k in ks], None)
        fixed = _fixed(kp, set(user_frames.tolist()))
        slopes = keyfit.fit_slopes(ks, at, fixed, frames, values, memo)
        _set_keys(fc, user, ks, [at[k] for k in ks], slopes)
        err = np.array([fc.evaluate(float(f)) for f in frames]) - values
        bad = np.abs(err) > tolerance
        if not bad.any():
            return ks
        edges = np.array(sorted(set(ks) | set(user_frames.tolist())))
        piece = np.searchsorted(edges, frames)  # frames between edges[p - 1] and edges[p]
        for p in np.unique(piece[bad]):
            mine = np.flatnonzero(piece == p)
            knots.add(int(frames[mine[np.argmax(np.abs(err[mine]))]]))
    raise RuntimeError(f"{fc.data_path}[{fc.array_index}]: key reduction did not converge")


def _fixed(kp, user_frames):
    """{frame: (value, left handle, right handle, interpolation)} of the user's keys, with the
    handles Blender has computed for their current neighbours."""
    co, hl, hr = _read(kp, "co", 2), _read(kp, "handle_left", 2), _read(kp, "handle_right", 2)
    interp = _read(kp, "interpolation", 1, np.int32)
    return {int(round(c[0])): (c[1], l, r, i) for c, l, r, i in zip(co, hl, hr, interp)
            if int(round(c[0])) in user_frames}


def _set_keys(fc, user, frames, values, slopes):
    """Rebuild the curve in bulk as the user's keys (`user`: every stored property, as read) and
    fitted keys at `frames`: Bezier with aligned handles a third of the way to each neighbour
    along `slopes` ({frame: slope}; None: flat, only to let Blender compute the user's handles)."""
    kp = fc.keyframe_points
    n_user, n = len(user["co"]), len(frames)
    kp.clear()
    kp.add(n_user + n)
    for name, v in user.items():
        if name not in ("co", "handle_left", "handle_right", "interpolation", "handle_left_type",
                        "handle_right_type"):
            pad = np.zeros((n,) + v.shape[1:], dtype=v.dtype)
            kp.foreach_set(name, np.concatenate([v, pad]).ravel())
    co = np.concatenate([user["co"], np.c_[frames, values]]).reshape(-1, 2)
    order = np.argsort(co[:, 0], kind="stable")
    x, y = co[order, 0], co[order, 1]
    mine = order >= n_user
    m = np.zeros(len(x)) if slopes is None else \
        np.array([slopes.get(int(round(f)), 0.0) if k else 0.0 for f, k in zip(x, mine)])
    left_dx, right_dx = np.diff(x, prepend=x[0] - 3), np.diff(x, append=x[-1] + 3)
    handles = {"handle_left": np.c_[x - left_dx / 3, y - m * left_dx / 3],
               "handle_right": np.c_[x + right_dx / 3, y + m * right_dx / 3]}
    inv = np.argsort(order)  # keys are set in the user-then-fitted order; Blender sorts them
    for name in ("handle_left", "handle_right"):
        v = np.concatenate([user[name], np.zeros((n, 2))])
        v[n_user:] = handles[name][inv][n_user:]
        kp.foreach_set(name, v.astype(np.float32).ravel())
    kp.foreach_set("co", co.astype(np.float32).ravel())
    for name, ours in (("interpolation", _BEZIER), ("handle_left_type", _ALIGNED),
                       ("handle_right_type", _ALIGNED)):
        kp.foreach_set(name, np.concatenate([user[name], np.full(n, ours)]).astype(np.int32))
    fc.update()
