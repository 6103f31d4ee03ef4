"""Key Reduction's fitting, apart from Blender: a curve between fixed keys as a linear function of
the slopes of the keys fitted between them, and the slopes that bring its largest error down.
`blender.keyreduce` writes the keys and has Blender evaluate the result."""
import numpy as np

# Keyframe.interpolation's values in Blender's RNA (blender.keyreduce checks them against bpy)
CONSTANT, LINEAR, BEZIER = 0, 1, 2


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
        if interp == CONSTANT:
            self.const[:] = y0
            return
        u = (frames - x0) / dx
        if interp == LINEAR:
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
        left = (a, values_at[a], None, BEZIER) if a in col else \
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
