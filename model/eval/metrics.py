"""Evaluation metrics for filled motion windows, in plain numpy (see docs/METRICS.md).

Windows are quats (B, N, J, 4) local rotations, positions (B, N, J, 3) metres (Y up, after FK),
known (B, N) bool, True on the given frames. Only generated frames (known == False) are scored:
a model must not gain or lose anything on frames the animator supplied, so where a metric needs a
given frame (a velocity across a keyframe) it takes the ground truth's.
"""
from collections import namedtuple

import numpy as np

from sar_addon.core.rotations import quat_angle, quat_continuity

FPS = 30
# Foot contact: within 5 cm of the joint's lowest point in the window and slower than 0.3 m/s
# (1 cm per frame at 30 fps). Stance-phase feet in mocap sit well inside both; swing feet move at
# 1-4 m/s, so the speed test alone separates them and the height test drops slow lifted feet.
CONTACT_HEIGHT = 0.05
CONTACT_SPEED = 0.3
# Skating on a motion's own contacts: the toes count in full on their floor, not at all 2 cm up
# (a swing toe clears the floor by 2 to 10 cm; at 5 cm the capture's own swing would weigh in).
SKATE_HEIGHT = 0.02

# The floor the keys stand on: the lowest the capture's toe joints reach on the keys (on Bandai a
# flat foot's toe joint sits 0.0425 m up), one fixed reference for the capture and every fill of
# it. Toes within 2.5 cm of it are down; more than 1 cm below it is a fault; a lift is a toe 3 cm
# above it, and a fill has the capture's lift when it lifts that toe within 4 frames.
FLOOR_HEIGHT = 0.025
BELOW_MARGIN = 0.01
LIFT_HEIGHT = 0.03
STEP_WINDOW = 4

FootSkating = namedtuple("FootSkating", "pred gt count")
BelowFloor = namedtuple("BelowFloor", "depth share")
Steps = namedtuple("Steps", "share matched count")
Floating = namedtuple("Floating", "share height count")


def _check(pred, gt, known, last):
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    known = np.asarray(known)
    if pred.shape != gt.shape:
        raise ValueError(f"pred shape {pred.shape} differs from gt shape {gt.shape}; pass matching windows")
    if pred.ndim != 4 or pred.shape[-1] != last:
        raise ValueError(f"expected windows of shape (B, N, J, {last}), got {pred.shape}")
    if known.dtype != bool or known.shape != pred.shape[:2]:
        raise ValueError(f"known must be a bool array of shape {pred.shape[:2]}, got {known.dtype} {known.shape}")
    if known.all():
        raise ValueError("every frame is known: there are no generated frames to score")
    return pred, gt, known


def _joints(x, joints):
    return x if joints is None else x[:, :, list(joints)]


def mpjae(pred_q, gt_q, known, joints=None):
    """Mean per-joint angle error, radians: the geodesic angle 2*acos(|<p, g>|) between predicted
    and ground-truth local rotations, averaged over generated frames and `joints` (default all)."""
    pred_q, gt_q, known = _check(pred_q, gt_q, known, 4)
    angle = _joints(quat_angle(pred_q, gt_q), joints)  # (B, N, J')
    return float(angle[~known].mean())


def mpjpe(pred_pos, gt_pos, known, joints=None):
    """Mean per-joint position error, metres: Euclidean distance between predicted and ground-truth
    global joint positions (FK including the root), averaged over generated frames and `joints`."""
    pred_pos, gt_pos, known = _check(pred_pos, gt_pos, known, 3)
    dist = _joints(np.linalg.norm(pred_pos - gt_pos, axis=-1), joints)  # (B, N, J')
    return float(dist[~known].mean())


def neighbour_l2_raw(pos, known):
    """Mean L2 norm, metres, of pose[n+1] - pose[n] (pose = all J*3 positions flattened) over the
    consecutive pairs that touch at least one generated frame: the motion's speed per frame."""
    pos, _, known = _check(pos, pos, known, 3)
    step = np.linalg.norm((pos[:, 1:] - pos[:, :-1]).reshape(pos.shape[0], pos.shape[1] - 1, -1), axis=-1)
    touches = ~(known[:, 1:] & known[:, :-1])  # (B, N-1)
    return float(step[touches].mean())


def neighbour_l2(pred_pos, gt_pos, known):
    """neighbour_l2_raw(pred) - neighbour_l2_raw(gt), metres (the paper's Table 1 convention):
    negative means slower, more monotonous motion than the data; nearer zero is better."""
    pred_pos, gt_pos, known = _check(pred_pos, gt_pos, known, 3)
    pred_pos = np.where(known[..., None, None], gt_pos, pred_pos)
    return neighbour_l2_raw(pred_pos, known) - neighbour_l2_raw(gt_pos, known)


def generated_frames(x, known):
    """The generated frames of each window, (B, T, ...), for NPSS; needs equal T in every window."""
    x = np.asarray(x)
    known = np.asarray(known, dtype=bool)
    counts = np.unique((~known).sum(axis=1))
    if counts.size != 1 or counts[0] == 0:
        raise ValueError(f"windows have {counts.tolist()} generated frames; NPSS needs one positive count for all")
    return x[~known].reshape((x.shape[0], counts[0]) + x.shape[2:])


def npss(pred, gt):
    """Normalised power spectrum similarity (Gopalakrishnan et al. 2019) as LaFAN1's benchmark
    computes it (Harvey et al. 2020), on (B, T, D) features of the generated frames only.

    Per window and feature: power P[f] = Re(FFT(x)[f])**2 over all T frequencies, normalised to sum 1,
    cumulated over f; EMD = sum_f |C_pred[f] - C_gt[f]|. The result is the average of EMD over all
    (window, feature) pairs weighted by the ground truth's total power sum_f P_gt[f]. Unitless, 0 is
    identical. Only degenerate inputs differ from the reference: a zero-power feature normalises to
    an all-zero spectrum instead of NaN (and carries no weight when it is the ground truth's).
    """
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape or pred.ndim != 3:
        raise ValueError(f"npss needs pred and gt of one shape (B, T, D), got {pred.shape} and {gt.shape}")

    def cdf(x):
        power = np.real(np.fft.fft(x, axis=1)) ** 2  # (B, T, D)
        total = power.sum(axis=1)  # (B, D)
        norm = power / np.where(total > 0, total, 1.0)[:, None]
        return np.cumsum(norm, axis=1), total

    cdf_pred, _ = cdf(pred)
    cdf_gt, weight = cdf(gt)
    if not weight.any():
        raise ValueError("npss: the ground truth has zero power in every feature; nothing to weight by")
    emd = np.abs(cdf_pred - cdf_gt).sum(axis=1)  # (B, D)
    return float(np.average(emd, weights=weight))


def foot_skating(pred_pos, gt_pos, known, feet, fps=FPS, height=CONTACT_HEIGHT, speed=CONTACT_SPEED):
    """Horizontal foot speed, m/s, on ground-truth contact frames that were generated.

    Speed at frame n is |xz[n] - xz[n-1]| * fps (frame 0 has none). Frame n of foot joint f is a
    contact when the ground truth has it within `height` metres of f's lowest Y in the window and
    moving slower than `speed`. Returns FootSkating(pred, gt, count): the prediction's mean speed
    on those (window, frame, foot) contacts, the ground truth's own on the same ones (its floor of
    residual slide), and how many there were; pred and gt are NaN when count is 0.
    """
    pred_pos, gt_pos, known = _check(pred_pos, gt_pos, known, 3)
    feet = list(feet)
    if not feet:
        raise ValueError("foot_skating needs at least one foot joint index in `feet`")
    pred_pos = np.where(known[..., None, None], gt_pos, pred_pos)[:, :, feet]  # (B, N, F, 3)
    gt_pos = gt_pos[:, :, feet]

    def horizontal_speed(p):
        return np.linalg.norm(p[:, 1:, :, ::2] - p[:, :-1, :, ::2], axis=-1) * fps  # (B, N-1, F)

    gt_speed = horizontal_speed(gt_pos)
    y = gt_pos[..., 1]
    low = (y - np.nanmin(y, axis=1, keepdims=True))[:, 1:] < height  # NaN frames: padding
    contact = low & (gt_speed < speed) & ~known[:, 1:, None]
    count = int(contact.sum())
    if count == 0:
        return FootSkating(float("nan"), float("nan"), 0)
    return FootSkating(float(horizontal_speed(pred_pos)[contact].mean()), float(gt_speed[contact].mean()), count)


def foot_skating_own(pos, known, feet, fps=FPS, height=SKATE_HEIGHT):
    """Foot skating on a motion's own contacts, m/s: the feet's horizontal speed near the floor,
    weighted by closeness to it, one rule for any motion (the capture's or a fill's).

    Speed at frame n is |xz[n] - xz[n-1]| * fps on generated frames n; the weight of foot joint f
    there is the smaller over frames n-1 and n of clip(2 - 2 ** (h / height), 0, 1), h its height
    above its own lowest Y in the window (1 on that floor, 0 from `height` up), so that touching
    down is not a slide. Returns sum(weight * speed) / sum(weight). A foot that
    slides while down counts; one that is merely at another phase of the step than the capture's
    does not, since each motion is judged by where its own feet are. NaN frames (padding) and
    windows without a low foot are left out; NaN when no weight remains.
    """
    pos, _, known = _check(pos, pos, known, 3)
    feet = list(feet)
    if not feet:
        raise ValueError("foot_skating_own needs at least one foot joint index in `feet`")
    p = pos[:, :, feet]  # (B, N, F, 3)
    speed = np.linalg.norm(p[:, 1:, :, ::2] - p[:, :-1, :, ::2], axis=-1) * fps  # (B, N-1, F)
    h = p[..., 1] - np.nanmin(p[..., 1], axis=1, keepdims=True)
    w = np.clip(2.0 - 2.0 ** (h / height), 0.0, 1.0)
    w = np.minimum(w[:, 1:], w[:, :-1])  # down at both ends of the step: touch-down is no slide
    ok = ~known[:, 1:, None] & np.isfinite(speed) & np.isfinite(w)
    total = w[ok].sum()
    return float((w[ok] * speed[ok]).sum() / total) if total > 0 else float("nan")


def capture_floor(gt_pos, known, toes):
    """(B,) the floor the keys of each window (a whole clip, NaN-padded) stand on: the lowest
    height of the capture's `toes` on its known frames, which every fill shares. Every motion of
    that window is measured against it."""
    gt_pos = np.asarray(gt_pos, dtype=np.float64)
    low = gt_pos[:, :, list(toes), 1].min(axis=-1)  # (B, N)
    return np.nanmin(np.where(np.asarray(known, dtype=bool), low, np.nan), axis=1)


def _heights(pos, toes, floor):
    return pos[:, :, list(toes), 1] - np.asarray(floor, dtype=np.float64)[:, None, None]


def floor_skating(pos, known, toes, floor, fps=FPS, height=FLOOR_HEIGHT):
    """Toe skating against a fixed floor, m/s: the toes' mean horizontal speed |xz[n] - xz[n-1]| *
    fps over generated frames n where the toe is down (less than `height` above `floor` (B,), or
    below it) at both n - 1 and n. Unlike foot_skating_own, a toe that dips below the floor does
    not lift every other contact out of the count. NaN when no toe is down."""
    pos, _, known = _check(pos, pos, known, 3)
    p = pos[:, :, list(toes)]
    speed = np.linalg.norm(p[:, 1:, :, ::2] - p[:, :-1, :, ::2], axis=-1) * fps  # (B, N-1, T)
    down = _heights(pos, toes, floor) < height
    contact = down[:, 1:] & down[:, :-1] & ~known[:, 1:, None] & np.isfinite(speed)
    return float(speed[contact].mean()) if contact.any() else float("nan")


def below_floor(pos, known, toes, floor, margin=BELOW_MARGIN):
    """Toes below the floor (B,), a fault of their own: BelowFloor(depth, share), the deepest any
    toe goes below it on a generated frame (metres, 0 if none) and the share of generated frames
    with a toe more than `margin` below it."""
    pos, _, known = _check(pos, pos, known, 3)
    depth = -_heights(pos, toes, floor).min(axis=-1)  # (B, N) the lowest toe's depth
    ok = ~known & np.isfinite(depth)
    return BelowFloor(float(max(depth[ok].max(), 0.0)), float((depth[ok] > margin).mean()))


def _lifts(h, lift):
    """[(first, end, peak)] of the lifts of heights h (N,): from a frame above `lift` to the next
    below lift / 2, so that a toe wavering about `lift` lifts once."""
    out, first = [], None
    for n, x in enumerate(h):
        if first is None and x > lift:
            first = n
        elif first is not None and x < lift / 2:
            out.append((first, n, first + int(np.argmax(h[first:n]))))
            first = None
    if first is not None:
        out.append((first, len(h), first + int(np.argmax(h[first:]))))
    return out


def _step_match(h_ref, h_other, known, lift, window):
    """(matched, count): the lifts of heights h_ref (B, N, T) whose highest frame is generated,
    each matched to at most one lift of the same toe in h_other whose highest frame is within
    `window` frames of it, in time order."""
    matched = count = 0
    for b in range(known.shape[0]):
        for t in range(h_ref.shape[2]):
            theirs = [pk for _, _, pk in _lifts(np.nan_to_num(h_other[b, :, t], nan=-1.0), lift)]
            for _, _, peak in _lifts(np.nan_to_num(h_ref[b, :, t], nan=-1.0), lift):
                if known[b, peak]:
                    continue
                count += 1
                near = [i for i, pk in enumerate(theirs) if abs(pk - peak) <= window]
                if near:
                    matched += 1
                    theirs.pop(near[0])
    return matched, count


def step_share(pred_pos, gt_pos, known, toes, floor, lift=LIFT_HEIGHT, window=STEP_WINDOW):
    """The share of the capture's toe lifts that the fill also has: Steps(share, matched, count).
    A lift runs from a frame with the toe more than `lift` above `floor` (B,) to the next less
    than lift / 2 above it; the capture's count where their highest frame is generated, and each is matched to at most one lift of the
    same toe in the fill (keys taken from the capture) whose highest frame is within `window`
    frames of it, in time order. share is NaN when the capture lifts no toe."""
    pred_pos, gt_pos, known = _check(pred_pos, gt_pos, known, 3)
    hp = _heights(_with_known(pred_pos, gt_pos, known), toes, floor)
    matched, count = _step_match(_heights(gt_pos, toes, floor), hp, known, lift, window)
    return Steps(matched / count if count else float("nan"), matched, count)


def step_precision(pred_pos, gt_pos, known, toes, floor, lift=LIFT_HEIGHT, window=STEP_WINDOW):
    """The share of the fill's toe lifts that the capture also has, step_share with the roles
    swapped, so that a fill which invents lifts pays for them: Steps(share, matched, count), count
    the fill's lifts whose highest frame is generated. NaN when the fill lifts no toe there (a
    glide: step_share shows it)."""
    pred_pos, gt_pos, known = _check(pred_pos, gt_pos, known, 3)
    hp = _heights(_with_known(pred_pos, gt_pos, known), toes, floor)
    matched, count = _step_match(hp, _heights(gt_pos, toes, floor), known, lift, window)
    return Steps(matched / count if count else float("nan"), matched, count)


def floating_toes(pred_pos, gt_pos, known, toes, floor, height=FLOOR_HEIGHT):
    """Toes held above the floor where the capture stands on it: Floating(share, height, count).
    The capture's contacts are the (window, generated frame, toe) where its toe is down, less
    than `height` above `floor` (B,) (or below it), the floor of the keys (capture_floor), which
    the fill cannot move. share: those where the fill's toe is `height` or more above it (not
    down); height: the fill's mean height over it there (metres, a toe below it counting 0).
    Pass gt_pos as pred_pos for the capture's own height. NaN when the capture stands nowhere."""
    pred_pos, gt_pos, known = _check(pred_pos, gt_pos, known, 3)
    hp, hg = _heights(pred_pos, toes, floor), _heights(gt_pos, toes, floor)
    contact = (hg < height) & ~known[..., None] & np.isfinite(hp)
    count = int(contact.sum())
    if not count:
        return Floating(float("nan"), float("nan"), 0)
    up = hp[contact]
    return Floating(float((up >= height).mean()), float(np.maximum(up, 0.0).mean()), count)


def align_quats(pred_gq, gt_gq):
    """Signs fixed for comparing global quaternions: the ground truth's made continuous over time
    (axis 1), each predicted quaternion put in its ground-truth partner's hemisphere. Feed NPSS
    these too: a sign flip is the same rotation but a jump in the signal."""
    gt_gq = quat_continuity(gt_gq, axis=1)
    pred_gq = np.where(np.sum(pred_gq * gt_gq, axis=-1, keepdims=True) < 0, -pred_gq, pred_gq)
    return pred_gq, gt_gq


def l2q(pred_gq, gt_gq, known):
    """LaFAN1's L2Q, unitless: mean over (window, generated frame) of the L2 norm over (J, 4) of the
    global quaternion difference, after align_quats, so that q / -q ambiguity costs nothing."""
    pred_gq, gt_gq, known = _check(pred_gq, gt_gq, known, 4)
    pred_gq, gt_gq = align_quats(pred_gq, gt_gq)
    dist = np.linalg.norm((pred_gq - gt_gq).reshape(known.shape + (-1,)), axis=-1)  # (B, N)
    return float(dist[~known].mean())


def position_stats(train_pos):
    """(mean, std), each (J*3,), of training global positions (..., J, 3) for l2p; std is floored
    at 1e-6 m so that a constant feature does not divide by zero."""
    train_pos = np.asarray(train_pos, dtype=np.float64)
    if train_pos.ndim < 2 or train_pos.shape[-1] != 3:
        raise ValueError(f"training positions must be (..., J, 3), got {train_pos.shape}")
    flat = train_pos.reshape(-1, train_pos.shape[-2] * 3)
    return flat.mean(axis=0), np.maximum(flat.std(axis=0), 1e-6)


def l2p(pred_pos, gt_pos, known, mean, std):
    """LaFAN1's L2P, in training standard deviations: positions flattened to (J*3,) and z-scored
    with position_stats' (mean, std), then the mean over (window, generated frame) of the L2 norm."""
    pred_pos, gt_pos, known = _check(pred_pos, gt_pos, known, 3)
    shape = known.shape + (-1,)
    mean, std = np.ravel(mean), np.ravel(std)
    if mean.shape != std.shape or mean.size != pred_pos.shape[2] * 3:
        raise ValueError(f"mean/std must have J*3 = {pred_pos.shape[2] * 3} values, got {mean.size} and {std.size}")
    z_pred = (pred_pos.reshape(shape) - mean) / std
    z_gt = (gt_pos.reshape(shape) - mean) / std
    return float(np.linalg.norm(z_pred - z_gt, axis=-1)[~known].mean())


# ---- smoothness ----------------------------------------------------------------------------
# MPJPE and NPSS do not see a one-frame pop: a frame 3 cm off among good ones moves the mean
# little. These compare the prediction's time differences with the motion capture's instead.

def _with_known(pred_pos, gt_pos, known):
    return np.where(known[..., None, None], gt_pos, pred_pos)


def _touching(known, order):
    """(B, N - order) True where a difference of `order` over frames n..n+order reaches a
    generated frame."""
    gen = ~known
    out = np.zeros((known.shape[0], known.shape[1] - order), dtype=bool)
    for i in range(order + 1):
        out |= gen[:, i:known.shape[1] - order + i]
    return out


def jerk_ratio(pred_pos, gt_pos, known):
    """Mean jerk (norm of the third difference of each joint's position, per frame) of the
    prediction over the differences that reach a generated frame, divided by the ground truth's
    on the same ones: 1 moves as the capture does, above 1 is jitter, near 0 is too smooth."""
    pred_pos, gt_pos, known = _check(pred_pos, gt_pos, known, 3)
    if known.shape[1] < 4:
        raise ValueError("jerk needs windows of at least 4 frames")
    pred_pos = _with_known(pred_pos, gt_pos, known)
    jp, jg = (np.linalg.norm(np.diff(p, 3, axis=1), axis=-1).mean(-1) for p in (pred_pos, gt_pos))
    touch = _touching(known, 3) & np.isfinite(jp) & np.isfinite(jg)  # NaN frames pad short clips
    return float(jp[touch].mean() / jg[touch].mean())


def frame_jerk(pos):
    """(B, N) largest joint jerk at each frame: the third difference p[n+1] - 3p[n] + 3p[n-1] -
    p[n-2] (the one centred nearest frame n), NaN on the two first frames and the last."""
    pos = np.asarray(pos, dtype=np.float64)
    out = np.full(pos.shape[:2], np.nan)
    out[:, 2:-1] = np.linalg.norm(np.diff(pos, 3, axis=1), axis=-1).max(-1)
    return out


def pop_threshold(gt_pos, known, q=99.0):
    """The ground truth's `q`th percentile of frame_jerk over the generated frames of a whole
    evaluated set: a pop is a frame that jerks more than the capture does on all but 1 %."""
    gt_pos, _, known = _check(gt_pos, gt_pos, known, 3)
    j = frame_jerk(gt_pos)[~known]
    return float(np.percentile(j[np.isfinite(j)], q))


def pop_rate(pred_pos, gt_pos, known, threshold):
    """Share of generated frames whose frame_jerk exceeds `threshold` (pop_threshold's); the
    capture's own rate is 1 - q/100 on the set the threshold came from."""
    pred_pos, gt_pos, known = _check(pred_pos, gt_pos, known, 3)
    j = frame_jerk(_with_known(pred_pos, gt_pos, known))
    ok = ~known & np.isfinite(j)
    return float((j[ok] > threshold).mean())


def key_hitch(pred_pos, gt_pos, known):
    """Mean joint acceleration (norm of p[k+1] - 2p[k] + p[k-1]) on the interior keys (known
    frames with a generated neighbour) of the prediction, divided by the ground truth's there:
    a break in speed at a key, where two fills meet, shows as a ratio above 1. NaN without
    interior keys."""
    pred_pos, gt_pos, known = _check(pred_pos, gt_pos, known, 3)
    pred_pos = _with_known(pred_pos, gt_pos, known)
    inner = known[:, 1:-1] & ~(known[:, :-2] & known[:, 2:])  # (B, N-2), frame k = index + 1
    ap, ag = (np.linalg.norm(np.diff(p, 2, axis=1), axis=-1).mean(-1) for p in (pred_pos, gt_pos))
    inner &= np.isfinite(ap) & np.isfinite(ag)
    if not inner.any():
        return float("nan")
    return float(ap[inner].mean() / ag[inner].mean())


def canonical_positions(pos, ref, root, hips):
    """Positions (B, N, J, 3) in each window's frame at frame `ref`: root over the origin (height
    kept), facing +Z, the facing being cross(across, up) with across = left hip - right hip (the hip
    offsets turned by the root's rotation), as the model's own canonical frame."""
    pos = np.asarray(pos, dtype=np.float64)
    across = pos[:, ref, hips[0]] - pos[:, ref, hips[1]]  # (B, 3)
    yaw = np.arctan2(-across[:, 2], across[:, 0])  # heading of (-a_z, 0, a_x) about +Y
    c, s = np.cos(yaw)[:, None, None], np.sin(yaw)[:, None, None]
    p = pos - pos[:, ref, root][:, None, None] * np.array([1.0, 0.0, 1.0])
    return np.stack([c * p[..., 0] - s * p[..., 2], p[..., 1], s * p[..., 0] + c * p[..., 2]], axis=-1)
