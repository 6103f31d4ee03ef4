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

_KEY = bpy.types.Keyframe.bl_rna.properties
_BEZIER = _KEY["interpolation"].enum_items["BEZIER"].value
_LINEAR = _KEY["interpolation"].enum_items["LINEAR"].value
_CONSTANT = _KEY["interpolation"].enum_items["CONSTANT"].value
_ALIGNED = _KEY["handle_left_type"].enum_items["ALIGNED"].value
# The default tolerance. With the model 0.1.0+sar-v2.1200 and a key every 30 frames it
# writes a key in 4 to 7 filled frames on held-out walks (the motion capture itself needs one in 3).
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


def _bezier_x(t, x0, x1, x2, x3):
    s = 1 - t
    return s * s * s * x0 + 3 * s * s * t * x1 + 3 * s * t * t * x2 + t * t * t * x3


def _solve_t(x, x0, x1, x2, x3):
    """The Bezier parameter t in [0, 1] where x(t) = x (x increasing): Newton's method from the
    linear guess, and bisection for any frame where it has not settled."""
    t = np.clip((x - x0) / (x3 - x0), 0.0, 1.0)
    for _ in range(8):
        s = 1 - t
        slope = 3 * (s * s * (x1 - x0) + 2 * s * t * (x2 - x1) + t * t * (x3 - x2))
        t = np.clip(t - (_bezier_x(t, x0, x1, x2, x3) - x) / np.maximum(slope, 1e-12), 0.0, 1.0)
    off = np.abs(_bezier_x(t, x0, x1, x2, x3) - x) > 1e-9 * (x3 - x0)
    if off.any():
        lo, hi = np.zeros(int(off.sum())), np.ones(int(off.sum()))
        for _ in range(40):
            mid = (lo + hi) / 2
            below = _bezier_x(mid, x0, x1, x2, x3) < x[off]
            lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
        t[off] = (lo + hi) / 2
    return t


def _shortened(p0, h0, h1, p3):
    """Blender's BKE_fcurve_correct_bezpart: the factor by which both handles are drawn toward
    their keys when their time extents overlap (1 when they do not)."""
    extent, span = abs(h0[0] - p0[0]) + abs(p3[0] - h1[0]), p3[0] - p0[0]
    return span / extent if extent > span else 1.0


class _Piece:
    """One Bezier piece between two keys, its value at the frames inside it written as
    c + sum(a_i * slope_i) in the slopes of the fitted keys at its ends."""

    def __init__(self, frames, left, right):
        # left/right: (frame, value, handle (2,) or None for a fitted key, interpolation of left)
        (x0, y0, hr, interp), (x3, y3, hl, _) = left, right
        dx = x3 - x0
        self.const, self.coef = np.zeros(len(frames)), []
        if interp == _CONSTANT:
            self.const[:] = y0
            return
        u = (frames - x0) / dx
        if interp == _LINEAR:
            self.const[:] = y0 + (y3 - y0) * u
            return
        h0 = np.array([x0 + dx / 3, y0]) if hr is None else np.asarray(hr, dtype=np.float64)
        h1 = np.array([x3 - dx / 3, y3]) if hl is None else np.asarray(hl, dtype=np.float64)
        f0 = f1 = _shortened((x0, y0), h0, h1, (x3, y3))
        hx0, hx1 = x0 + f0 * (h0[0] - x0), x3 + f1 * (h1[0] - x3)
        t = u if hr is None and hl is None else _solve_t(frames, x0, hx0, hx1, x3)
        s = 1 - t
        b = (s ** 3, 3 * s * s * t, 3 * s * t * t, t ** 3)
        self.const = b[0] * y0 + b[3] * y3
        if hr is None:   # h0y = y0 + f0 * slope * dx / 3
            self.const = self.const + b[1] * y0
            self.coef.append(("left", b[1] * f0 * dx / 3))
        else:
            self.const = self.const + b[1] * (y0 + f0 * (h0[1] - y0))
        if hl is None:   # h1y = y3 - f1 * slope * dx / 3
            self.const = self.const + b[2] * y3
            self.coef.append(("right", -b[2] * f1 * dx / 3))
        else:
            self.const = self.const + b[2] * (y3 + f1 * (h1[1] - y3))


def _system(knots, values_at, fixed, frames, lo, hi):
    """(A, c): the curve at `frames` (all between the fixed keys lo and hi) is A @ slopes + c for
    the slopes of the fitted keys `knots` (sorted, between lo and hi)."""
    keys = [lo, *knots, hi]
    col = {k: i for i, k in enumerate(knots)}
    A, c = np.zeros((len(frames), len(knots))), np.zeros(len(frames))
    for a, b in zip(keys[:-1], keys[1:]):
        inside = (frames > a) & (frames < b)
        if not inside.any():
            continue
        left = (a, values_at[a], None, _BEZIER) if a in col else \
            (a, fixed[a][0], fixed[a][2], fixed[a][3])
        right = (b, values_at[b], None, None) if b in col else (b, fixed[b][0], fixed[b][1], None)
        piece = _Piece(frames[inside].astype(np.float64), left, right)
        c[inside] = piece.const
        for side, coef in piece.coef:
            A[inside, col[a if side == "left" else b]] = coef
    return A, c


def _minimax(A, c, y, rounds=8):
    """Slopes that bring the largest of |A m + c - y| down: least squares reweighted by each
    frame's error (Lawson's iteration), the best of the rounds. Returns (m, errors)."""
    w = np.ones(len(y))
    best = None
    for _ in range(rounds):
        m = np.linalg.lstsq(A * np.sqrt(w)[:, None], (y - c) * np.sqrt(w), rcond=None)[0] \
            if A.shape[1] else np.zeros(0)
        err = A @ m + c - y
        if best is None or np.abs(err).max() < np.abs(best[1]).max():
            best = (m, err)
        if not A.shape[1]:
            break
        w = w * np.abs(err)
        w = w / max(w.sum(), 1e-300) + 1e-12
    return best


def fit_slopes(knots, values_at, fixed, frames, values, memo=None):
    """Slopes {knot: slope} of the fitted keys `knots` between the fixed keys `fixed` ({frame:
    (value, left handle, right handle, interpolation)}), fitted gap by gap (a gap between two
    fixed keys does not depend on another) to the dense (frames, values). `memo` keeps each
    gap's fit by its knots and its fixed keys, for the rounds of one curve: a round refits only
    the gaps that changed."""
    edges = sorted(fixed)
    memo = {} if memo is None else memo
    slopes = {}
    for lo, hi in zip(edges[:-1], edges[1:]):
        inside = (frames > lo) & (frames < hi)
        ks = [k for k in knots if lo < k < hi]
        if not (inside.any() and ks):
            continue
        key = (tuple(ks), _state(lo, fixed[lo]), _state(hi, fixed[hi]))
        if key not in memo:
            memo[key], _ = _minimax(*_system(ks, values_at, fixed, frames[inside], lo, hi),
                                    values[inside])
        slopes.update(zip(ks, memo[key]))
    return slopes


def _state(frame, key):
    """A fixed key as a hashable tuple: frame, value, both handles and interpolation."""
    value, left, right, interp = key
    return (frame, float(value), *map(float, left), *map(float, right), int(interp))


def reduce_curve(fc, frames, values, tolerance, max_rounds=64):
    """Add to `fc` (which holds the user's keys and none at `frames`) as few keys as keep its
    evaluation within `tolerance` of `values` at every frame of `frames`; returns their frames."""
    from .operators import _KEY_STATE
    kp = fc.keyframe_points
    user = {name: _read(kp, name, width, dtype) for name, width, dtype in _KEY_STATE}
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
        slopes = fit_slopes(ks, at, fixed, frames, values, memo)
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
