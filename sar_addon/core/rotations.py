"""Rotation conversions in plain numpy, shared by the add-on and the model.

Conventions, fixed here once:
- quaternions are (w, x, y, z), unit length, and act on column vectors;
- axis-angle is a 3-vector: unit axis times angle in radians, angle in [0, pi];
- matrices are (..., 3, 3) and rotate column vectors (v' = R @ v);
- 6D is the first two columns of the matrix (Zhou et al. 2019), as (..., 6) = [c0, c1];
- an Euler `order` such as "ZXY" lists axes as a BVH file lists its channels:
  R = R_Z @ R_X @ R_Y. Blender's rotation_mode "XYZ" is order "ZYX" here (X is applied first).
Every function is vectorised over leading dimensions.
"""
import numpy as np

_EPS = 1e-8


def normalize(v, axis=-1):
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.maximum(n, _EPS)


# ---- quaternions -------------------------------------------------------------------------

def quat_identity(shape=()):
    q = np.zeros(tuple(shape) + (4,))
    q[..., 0] = 1.0
    return q


def quat_mul(a, b):
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]  # not np.moveaxis: it costs
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]  # more than the products here
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def quat_conj(q):
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_rotate(q, v):
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def _cross(a, b):
    """np.cross of (..., 3) vectors, the same arithmetic without its axis shuffles, which cost
    more than the products on the few joints of a forward kinematics step."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def quat_canonical(q):
    """The representative with w >= 0 (q and -q are the same rotation)."""
    return np.where(q[..., :1] < 0, -q, q)


def quat_continuity(q, axis=0):
    """Flip signs along `axis` so that consecutive quaternions lie in one hemisphere."""
    q = np.moveaxis(np.array(q, dtype=np.float64, copy=True), axis, 0)
    for i in range(1, q.shape[0]):
        flip = np.sum(q[i] * q[i - 1], axis=-1, keepdims=True) < 0
        q[i] = np.where(flip, -q[i], q[i])
    return np.moveaxis(q, 0, axis)


def quat_continuity_from(q, reference, segment):
    """quat_continuity of (F, 4) in runs: frame f follows the frame before it, or the run's
    `reference` (S, 4) where its run `segment[f]` (sorted) begins. Each sign is the product of
    the sign changes since the run's start, so no loop over frames."""
    q = np.array(q, dtype=np.float64, copy=True)
    segment = np.asarray(segment)
    first = np.searchsorted(segment, segment, side="left")  # (F,) each run's first frame
    before = np.concatenate([q[:1], q[:-1]])
    starts = first == np.arange(len(q))
    before[starts] = np.asarray(reference, dtype=np.float64)[segment[starts]]
    neg = np.sum(q * before, axis=-1) < 0
    count = np.cumsum(neg)
    odd = (count - count[first] + neg[first]) % 2 == 1
    q[odd] = -q[odd]
    return q


def quat_angle(a, b):
    """Geodesic angle in radians between rotations a and b, in [0, pi]; sign-invariant.

    atan2 of the relative rotation's parts stays accurate near 0, where arccos of a dot loses
    half the digits (float32 input would floor at ~5e-4 rad)."""
    d = quat_mul(quat_conj(normalize(np.asarray(a, dtype=np.float64))),
                 normalize(np.asarray(b, dtype=np.float64)))
    return 2.0 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1), np.abs(d[..., 0]))


def quat_slerp(q0, q1, t):
    """Shortest-path spherical interpolation; t broadcasts against the leading dims."""
    q0 = normalize(np.asarray(q0, dtype=np.float64))
    q1 = normalize(np.asarray(q1, dtype=np.float64))
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    # at a tie (a half turn apart) either way round is shortest: let q1's rotation choose, not
    # its sign, by the sign whose first non-zero component is positive
    lead = np.take_along_axis(q1, np.argmax(q1 != 0, axis=-1)[..., None], axis=-1)
    q1 = np.where((dot < 0) | ((dot == 0) & (lead < 0)), -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    near = sin < 1e-6
    safe = np.where(near, 1.0, sin)
    w0 = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    w1 = np.where(near, t, np.sin(t * theta) / safe)
    return normalize(w0 * q0 + w1 * q1)


# ---- axis-angle --------------------------------------------------------------------------

def aa_to_quat(aa):
    aa = np.asarray(aa, dtype=np.float64)
    angle = np.linalg.norm(aa, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(x/2)/x, with its Taylor series near zero
    k = np.where(angle < 1e-4, 0.5 - angle ** 2 / 48.0, np.sin(half) / np.maximum(angle, _EPS))
    return np.concatenate([np.cos(half), aa * k], axis=-1)


def quat_to_aa(q):
    q = quat_canonical(normalize(np.asarray(q, dtype=np.float64)))
    s = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    # angle/sin(angle/2), with its Taylor series near zero
    k = np.where(s < 1e-6, 2.0 + angle ** 2 / 12.0, angle / np.maximum(s, _EPS))
    return q[..., 1:] * k


def aa_to_matrix(aa):
    return quat_to_matrix(aa_to_quat(aa))


def matrix_to_aa(m):
    return quat_to_aa(matrix_to_quat(m))


# ---- matrices ----------------------------------------------------------------------------

def quat_to_matrix(q):
    w, x, y, z = np.moveaxis(normalize(np.asarray(q, dtype=np.float64)), -1, 0)
    m = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                  2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                  2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1)
    return m.reshape(m.shape[:-1] + (3, 3))


def matrix_to_quat(m):
    """Shepperd's method: pick the largest of w, x, y, z to divide by, for stability."""
    m = np.asarray(m, dtype=np.float64)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    cands = np.stack([
        np.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], -1),
        np.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
        np.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1),
        np.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1),
    ], axis=-2)  # (..., 4, 4): row k is 4*q*q[k]
    diag = np.stack([cands[..., 0, 0], cands[..., 1, 1], cands[..., 2, 2], cands[..., 3, 3]], -1)
    best = np.argmax(diag, axis=-1)
    row = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    return quat_canonical(normalize(row))


def matrix_to_6d(m):
    return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def sixd_to_matrix(d6):
    """Gram-Schmidt on the two columns; any 6-vector maps to a rotation."""
    a = normalize(d6[..., :3])
    b = d6[..., 3:] - np.sum(a * d6[..., 3:], axis=-1, keepdims=True) * a
    b = normalize(b)
    c = np.cross(a, b)
    return np.stack([a, b, c], axis=-1)


# ---- Euler angles ------------------------------------------------------------------------

_AXES = {"X": 0, "Y": 1, "Z": 2}


def axis_matrix(axis, angle):
    c, s = np.cos(angle), np.sin(angle)
    i, k = ((1, 2), (2, 0), (0, 1))[axis]  # the plane it turns, from i towards k
    m = np.zeros(np.shape(c) + (3, 3), dtype=np.result_type(c))
    m[..., axis, axis] = 1.0
    m[..., i, i], m[..., k, k], m[..., i, k], m[..., k, i] = c, c, -s, s
    return m


def _check_order(order):
    if sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"Euler order {order!r} must be a permutation of 'XYZ'")


def euler_to_matrix(angles, order="ZXY"):
    """angles (..., 3) in radians, angles[..., i] about axis order[i]."""
    _check_order(order)
    angles = np.asarray(angles, dtype=np.float64)
    m = axis_matrix(_AXES[order[0]], angles[..., 0])
    for i in (1, 2):
        m = m @ axis_matrix(_AXES[order[i]], angles[..., i])
    return m


def matrix_to_euler(m, order="ZXY"):
    """Inverse of euler_to_matrix; the middle angle is in [-pi/2, pi/2]."""
    _check_order(order)
    m = np.asarray(m, dtype=np.float64)
    i, j, k = (_AXES[a] for a in order)
    # sign of the permutation (i, j, k) of (0, 1, 2)
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    mid = np.arcsin(np.clip(sign * m[..., i, k], -1.0, 1.0))
    cos_mid = np.sqrt(m[..., i, j] ** 2 + m[..., i, i] ** 2)
    regular = cos_mid > 1e-6
    first = np.where(regular, np.arctan2(-sign * m[..., j, k], m[..., k, k]),
                     np.arctan2(sign * m[..., k, j], m[..., j, j]))
    last = np.where(regular, np.arctan2(-sign * m[..., i, j], m[..., i, i]), 0.0)
    return np.stack([first, mid, last], axis=-1)


def euler_continuity(angles, reference):
    """Of the equivalent angle triples, the one nearest `reference` (for F-curves).

    Tries each angle +-2pi and the flipped solution (a+pi, pi-b, c+pi), as Blender's
    compatible_eul does, so that a curve never jumps by a full turn.
    """
    angles = np.asarray(angles, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    flipped = angles + np.array([np.pi, 0.0, np.pi])
    flipped[..., 1] = np.pi - angles[..., 1]
    best, best_d = None, None
    for cand in (angles, flipped):
        cand = reference + np.mod(cand - reference + np.pi, 2 * np.pi) - np.pi
        d = np.sum((cand - reference) ** 2, axis=-1, keepdims=True)
        if best is None:
            best, best_d = cand, d
        else:
            best = np.where(d < best_d, cand, best)
            best_d = np.minimum(d, best_d)
    return best


def euler_continuity_runs(angles, reference, segment):
    """euler_continuity_sequence of (F, ..., 3) in runs: each run `segment[f]` (sorted) starts
    against its `reference` (S, ..., 3). The runs go side by side, so the loop is as long as the
    longest run, not the whole sequence."""
    angles = np.asarray(angles, dtype=np.float64)
    segment = np.asarray(segment)
    first = np.searchsorted(segment, segment, side="left")
    pos = np.arange(len(angles)) - first  # (F,) frame within its run
    runs = np.zeros((pos.max(initial=-1) + 1, len(reference)) + angles.shape[1:])
    runs[pos, segment] = angles
    return euler_continuity_sequence(runs, reference)[pos, segment]


def euler_continuity_sequence(angles, reference):
    """euler_continuity frame after frame along axis 0: frame 0 against `reference`, each later
    frame against the one chosen before it. Vectorised over the other axes (many bones at once)."""
    out = np.array(angles, dtype=np.float64, copy=True)  # (F, ..., 3)
    last = np.asarray(reference, dtype=np.float64)
    for f in range(len(out)):
        out[f] = last = euler_continuity(out[f], last)
    return out

