"""The windowing of a sequence fill, shared by the add-on and `build.py eval`, in numpy.

Each gap between two keys is one model window, and every window of one length runs in one
batch. Then each gap is filled again in a window that also holds AROUND frames of that first
fill on either side of it as known frames, so that the speed carries through each key; the
middle of each gap, away from its keys, eases back onto the first fill (MIDDLE), the more
accurate there. A fill can be asked for some gaps only (`only`): they get what a fill of every
gap gives them.
"""
import numpy as np

from . import rotations as rot
from .errors import FillError
from .models import DEFAULT_GRAPH, KINDS, per_joint

AROUND = 5     # frames of the first fill known on either side of a gap in its second pass
BATCH = 128    # windows per model call: a 30,000-frame clip's 1,000 gaps at once cost 0.4 GB more
ANGLE_LIMIT = 4 * np.pi  # radians of axis-angle; the model's own output stays within pi
ROOT_REACH = 10.0        # metres a filled hip may stray beyond its window's known hips
# where a gap keeps its second pass: within MIDDLE[0] model frames of a key, eased onto the
# first fill over the next MIDDLE[1] (ease_middle). The second pass carries the motion through the
# keys; in the middle of a gap the first fill was the more accurate (docs/MODEL.md)
MIDDLE = (3, 16)


def model_grid(keys, ratio):
    """Each key's frame on the model's time grid (model frames since the first key), or an error
    naming the first two keys that would land on one model frame."""
    keys = np.asarray(keys)
    # half up, not to even: keys a model frame apart or more never share one
    at = np.floor((keys - keys[0]) * ratio + 0.5).astype(int)
    close = np.flatnonzero(np.diff(at) < 1)
    if len(close):
        a, b = keys[close[0]], keys[close[0] + 1]
        raise FillError(f"keys at frames {a} and {b} are closer than one model frame; "
                        f"remove one of them")
    return at


def _checked(model, rotations, root, root_in, known, expect, where):
    """The model's output as float64, or an error that names the model file as the cause:
    the shape asked for (`expect`, (B, n, J)), finite, angles within ANGLE_LIMIT and hips
    within ROOT_REACH of each window's known hips (root_in (B, n, 3) where known (B, n))."""
    rotations, root = np.asarray(rotations), np.asarray(root)
    name = f"model file {model.path}" if model.path else "the model"
    if rotations.shape != expect + (3,) or root.shape != expect[:2] + (3,):
        raise FillError(f"{name} returned shapes {rotations.shape} and {root.shape} for {where}, "
                        f"not {expect + (3,)} and {expect[:2] + (3,)}; re-export it")
    rotations, root = rotations.astype(np.float64), root.astype(np.float64)
    known = known if known.ndim == 2 else known[..., -1]  # where the hips' position is known
    for what, x in (("rotations", rotations), ("hip positions", root)):
        if not np.isfinite(x).all():
            raise FillError(f"{name} returned NaN or infinite {what} for {where}; re-export it")
    angle = np.linalg.norm(rotations, axis=-1).max()
    k = known[..., None]
    lo = np.where(k, root_in, np.inf).min(axis=1, keepdims=True)
    hi = np.where(k, root_in, -np.inf).max(axis=1, keepdims=True)
    stray = np.maximum(lo - root, root - hi).max()
    if angle > ANGLE_LIMIT or stray > ROOT_REACH:
        what = f"a rotation of {angle:.3g} rad" if angle > ANGLE_LIMIT else \
            f"a hip {stray:.3g} m away from every key"
        raise FillError(f"{name} returned {what} for {where}, far outside any pose; re-export it")
    return rotations, root


def trimmed(lo, hi, a, b, too_long):
    """The span lo..hi around a..b shortened while `too_long(lo, hi)`, one step at a time from the
    side that reaches further past a..b (the end at a tie), never into a..b itself."""
    while too_long(lo, hi) and (lo < a or hi > b):
        if hi - b >= a - lo and hi > b:
            hi -= 1
        else:
            lo += 1
    return lo, hi


def _around_window(at, g, around, max_frames):
    """The second pass's window of gap g: (first frame, known rows from it, the gap's key rows),
    with up to `around` frames of the first fill known on either side (fewer at the chain's ends
    or where the window would exceed max_frames); None where not one fits."""
    a, b = int(at[g]), int(at[g + 1])
    lo, hi = trimmed(max(0, a - around), min(int(at[-1]), b + around), a, b,
                      lambda lo, hi: hi - lo >= max_frames)
    if (lo, hi) == (a, b) or hi - lo >= max_frames:
        return None
    return lo, tuple(range(a - lo + 1)) + tuple(range(b - lo, hi - lo + 1)), (a - lo, b - lo)


def call(model, source, members, graph, spacing, mirrored=True, joints=None, z=None):
    """One model call over windows of one length (chain, first frame, known rows from it): the
    checked rotations (B, n, J, 3) and root (B, n, 3). `source` holds each chain's frames;
    `joints`, where given, each chain's knowledge per joint (M, J + 1) besides the known rows
    (partly known frames), or None for a chain without; `z` (B, latent) the windows' variation
    codes (core.variation), or None."""
    n = members[0][2][-1] + 1
    known = np.zeros((len(members), n), dtype=bool)
    for j, (_, _, rows) in enumerate(members):
        known[j, list(rows)] = True
    if joints is not None and any(joints[c] is not None for c, _, _ in members):
        if not getattr(model, "per_joint", True):
            raise FillError(f"model file {model.path} ({model.version}) takes whole-pose keys "
                            f"only, and some bones are keyed alone; re-export it (python3 "
                            f"build.py export --file ...) or key whole poses")
        known = per_joint(known, source[members[0][0]][0].shape[1])
        for j, (c, s, _) in enumerate(members):
            if joints[c] is not None:
                known[j] |= joints[c][s:s + n]
    r_in = np.stack([source[c][0][s:s + n] for c, s, _ in members])
    t_in = np.stack([source[c][1][s:s + n] for c, s, _ in members])
    where = f"a window of {n} frames"
    try:
        code = {} if z is None else {"z": z}  # models without a variation code take no z
        r_out, t_out = model.fill(r_in, t_in, known, graph, spacing, mirrored, **code)
    except Exception as e:
        raise FillError(f"the model failed on {where}: {e}") from None
    return _checked(model, r_out, t_out, t_in, known, r_in.shape[:3], where)


def batches(windows):
    """Model calls for `windows` [(chain, first frame, known rows, gap's key rows[, Draw])]: one
    per window length and Draw's options (a call holds windows of different known rows), at
    most BATCH windows each, windows with the same known rows side by side (the model builds
    each graph once)."""
    by_length = {}
    for w in sorted(windows, key=lambda w: (w[2][-1], w[2], w[0], w[1])):
        by_length.setdefault((w[2][-1],) + tuple(d.options() for d in w[4:] if d), []).append(w)
    return [ws[i:i + BATCH] for ws in by_length.values() for i in range(0, len(ws), BATCH)]


def second_windows(chains, around=AROUND, max_frames=None):
    """{(chain, gap): second-pass window (first frame, known rows, gap's key rows)} of every gap
    that gets one."""
    out = {}
    for c, (_, _, at) in enumerate(chains):
        for g in range(len(at) - 1):
            if at[g + 1] - at[g] > 1 and around > 0:
                w = _around_window(at, g, around, max_frames)
                if w is not None:
                    out[c, g] = w
    return out


def fill_chains(model, chains, *, graph=DEFAULT_GRAPH, spacing=8, around=AROUND, only=None,
                progress=None, draws=None):
    """Fill each chain's gaps; `chains` are (rotations (K, J, 3) axis-angle, root (K, 3), at (K,)
    model frames of the keys, from 0, increasing), and optionally a fourth item, the chain's
    partly known frames between its keys: (at (P,), rotations (P, J, 3), root (P, 3), known
    (P, J + 1)), which the model generates around their known joints (docs/MODEL.md, "Per-joint
    keys").

    Returns per chain the rotations (M, J, 3) and root (M, 3) of model frames 0..at[-1], keys as
    given. Each gap is a window of its own; with `around`, a second pass fills each gap again
    with up to `around` frames of the first pass's fill known on either side (_around_window),
    every gap from the same first fill, and keeps it near the keys (ease_middle). `only` (per chain,
    gap indices g: at[g]..at[g + 1]) fills those gaps as a fill of every gap would, and the
    others with their first fill alone (the context that a fill of a range shows Foot Lock
    beside it). `progress` gets the share of windows done. `draws` (per chain, per gap, a
    core.variation Draw, or None for the chain: the fill's own `graph` and `spacing`) fills
    both passes of each gap with its Draw.
    """
    if graph not in KINDS:
        raise FillError(f"graph must be one of {', '.join(KINDS)}, not {graph!r}")
    outs, joints = [], []
    for aa, root, at, *partial in chains:
        r = np.zeros((at[-1] + 1,) + aa.shape[1:], dtype=np.float32)
        t = np.zeros((at[-1] + 1, 3), dtype=np.float32)
        r[at], t[at] = aa, root
        k = None
        if partial:
            (pat, paa, proot, pknown), = partial
            r[pat], t[pat] = paa, proot
            k = np.zeros((at[-1] + 1, aa.shape[1] + 1), dtype=bool)
            k[pat] = pknown
        outs.append((r, t))
        joints.append(k)
    chains = [c[:3] for c in chains]
    gaps = {(c, g) for c, (_, _, at) in enumerate(chains) for g in range(len(at) - 1)
            if at[g + 1] - at[g] > 1}  # keys on neighbouring frames leave no gap
    want = gaps if only is None else gaps & {(c, g) for c, gs in enumerate(only) for g in gs}
    again = second_windows(chains, around, model.max_frames)
    again = {cg: w for cg, w in again.items() if cg in want}
    total, done = len(gaps) + len(again), 0

    def drawn(c, g):
        return () if draws is None or draws[c] is None else (draws[c][g],)

    def run(windows, source):
        nonlocal done
        for members in batches(windows):
            d = members[0][4] if len(members[0]) > 4 else None
            options = (graph, spacing, True) if d is None else d.options()
            z = None if d is None or d.z is None else np.stack([m[4].z for m in members])
            r_out, t_out = call(model, source, [m[:3] for m in members], *options,
                                joints=joints, z=z)
            for j, (c, s, _, (a, b), *_) in enumerate(members):
                outs[c][0][s + a + 1:s + b] = r_out[j, a + 1:b]
                outs[c][1][s + a + 1:s + b] = t_out[j, a + 1:b]
            done += len(members)
            if progress is not None:
                progress(done / total)

    windows = []
    for c, g in gaps:
        a, b = int(chains[c][2][g]), int(chains[c][2][g + 1])
        windows.append((c, a, (0, b - a), (0, b - a), *drawn(c, g)))
    run(windows, outs)
    if again:
        first = [(r.copy(), t.copy()) for r, t in outs]
        run([(c, *w, *drawn(c, g)) for (c, g), w in again.items()], first)
        for c, g in again:
            ease_middle(outs[c], first[c], int(chains[c][2][g]), int(chains[c][2][g + 1]))
    return [(r.astype(np.float64), t.astype(np.float64)) for r, t in outs]


def ease_middle(out, first, a, b):
    """Gap a..b of a chain's second-pass fill `out` (rotations, root), its middle eased onto the
    first fill `first`: the second pass's frames within MIDDLE[0] model frames of a key, the
    first fill's from MIDDLE[0] + MIDDLE[1] frames in, a smoothstep between (SLERP, lerp)."""
    t = np.arange(a + 1, b)
    x = (np.minimum(t - a, b - t) - MIDDLE[0]) / MIDDLE[1]
    t, x = t[x > 0], np.minimum(x[x > 0], 1.0)  # the frames near the keys stay as they are
    w = (x * x * (3.0 - 2.0 * x))[:, None]
    q = rot.quat_slerp(rot.aa_to_quat(out[0][t]), rot.aa_to_quat(first[0][t]), w)
    out[0][t] = rot.quat_to_aa(q)
    out[1][t] = out[1][t] + (first[1][t] - out[1][t]) * w


def resample(rotations, root, u):
    """A chain's output on the model grid, (M, J, 3) and (M, 3), at model times `u` (n,), as a
    scene at another rate plays it: a Catmull-Rom cubic through the model frames (quaternions
    sign-aligned, then normalised; the root per coordinate), so that the speed carries through
    every model frame where SLERP and lerp would break it. On a model frame itself the value is
    resample_quats', bit for bit. Returns quats (n, J, 4) and root (n, 3)."""
    quats = rot.aa_to_quat(rotations)
    u = np.asarray(u, dtype=np.float64)
    on_grid = u == np.round(u)
    q_lin, r_lin = resample_quats(quats, root, u)
    if on_grid.all() or len(root) < 2:
        return q_lin, r_lin
    m = len(root)
    i1 = np.clip(np.floor(u).astype(int), 0, m - 2)
    idx = i1[:, None] + np.arange(-1, 3)  # (n, 4): the frames around each u
    w = np.clip(u - i1, 0.0, 1.0)[:, None]
    cq = np.array(quats[np.clip(idx, 0, m - 1)], dtype=np.float64)  # (n, 4, J, 4)
    for k in (0, 2, 3):  # each aligned with its neighbour
        ref = cq[:, 1] if k == 0 else cq[:, k - 1]
        cq[:, k] *= np.where((cq[:, k] * ref).sum(-1, keepdims=True) < 0, -1.0, 1.0)
    cr = np.asarray(root, dtype=np.float64)[np.clip(idx, 0, m - 1)]  # (n, 4, 3)
    for c in (cq, cr):  # beyond either end, the line through the last two frames: no easing
        c[:, 0] = np.where((idx[:, 0] < 0).reshape(-1, *[1] * (c.ndim - 2)), 2 * c[:, 1] - c[:, 2], c[:, 0])
        c[:, 3] = np.where((idx[:, 3] > m - 1).reshape(-1, *[1] * (c.ndim - 2)), 2 * c[:, 2] - c[:, 1], c[:, 3])
    q = rot.normalize(_catmull_rom(cq, w[:, :, None, None]))
    r = _catmull_rom(cr, w[:, :, None])
    return (np.where(on_grid[:, None, None], q_lin, q),
            np.where(on_grid[:, None], r_lin, r))


def _catmull_rom(p, w):
    """The Catmull-Rom cubic through p[:, 1] (w = 0) and p[:, 2] (w = 1), p (n, 4, ...)."""
    w = w[:, 0]
    p0, p1, p2, p3 = p[:, 0], p[:, 1], p[:, 2], p[:, 3]
    return 0.5 * (2 * p1 + (p2 - p0) * w + (2 * p0 - 5 * p1 + 4 * p2 - p3) * w ** 2
                  + (3 * (p1 - p2) + p3 - p0) * w ** 3)


def resample_quats(quats, root, u):
    """`resample` of a motion in quaternions (M, J, 4), also the training's and the slow-motion
    check's way of playing a motion slower."""
    u = np.asarray(u, dtype=np.float64)
    i0 = np.clip(np.floor(u).astype(int), 0, max(len(root) - 2, 0))
    i1 = np.minimum(i0 + 1, len(root) - 1)
    w = np.clip(u - i0, 0.0, 1.0)
    return (rot.quat_slerp(quats[i0], quats[i1], w[:, None]),
            root[i0] + (root[i1] - root[i0]) * w[:, None])
