"""Foot lock, in plain numpy on canonical poses: find where each foot is planted in the filled
frames and pin it there with analytic two-bone IK on the leg, blended in and out.

A foot is planted where its toe joint (the ball of the foot) is near the floor and slow: the floor
the keys stand on (the lowest toe on a key), one reference for the whole fill, so that a toe the
fill lets dip below it does not lift every other contact out of the count. Over
each such contact the toe is held on one spot: where the keys inside the contact put it (the
animator's own contacts are the anchors; between two keys it moves linearly from one to the
other), else where it is on average. A contact over which the pin would move the toe further than
STRAY is left to the fill: there the fill took a step that stays low and slow (a shuffle), and
dragging the foot to one spot would skip it. A pin lets go near every key that it does not
hold, so a contact that begins beside a key, or fades in across one, cannot pop there; where the
fades of two contacts meet, their pulls are averaged by weight. Wherever the fill lets a toe sink
below that floor, contact or not, it is lifted back onto it, the lift spread smoothly over the
frames around the dip and let go near keys. The foot is moved by the toe's
slide and keeps its world rotation; hip, knee and ankle are solved again with the knee in the
plane of the hip, the new ankle and the old knee, so the leg bends the way the fill bent it. The
shift fades in and out over BLEND frames around each contact, and keys are never moved. Being
on the canonical skeleton, it works on every rig the add-on maps.
"""
import numpy as np

from . import rotations as rot
from .skeleton import forward_kinematics

# What a contact is: chosen on held-out clips, cutting the fill's skating at next to no cost in
# accuracy.
CONTACT_HEIGHT = 0.03  # metres above the floor
CONTACT_SPEED = 1.0    # m/s horizontal: a fill's skating stance foot is slower, a swinging one faster
# Frame counts, at RATE frames per second: other frame rates scale them, so that a 120 fps rig
# fades a lock in over the same time as a 30 fps one, not a quarter of it.
RATE = 30.0
MIN_CONTACT = 6        # frames: a shorter contact is a foot brushing the floor, not planted
MERGE = 2              # frames: contacts this close are one (a flicker is no lift)
# Locking a contact whose pin moves the toe far costs accuracy where keys are far apart: such a
# contact is mostly a step the fill took low and slow, a shuffle (docs/MODEL.md, Foot Lock).
STRAY = 0.15           # metres: a contact whose pin would move the toe further is a step
BLEND = 4              # frames to fade the lock in before a contact and out after it
DIP = 0.10             # metres: a fill further below its keys' floor has keys off the floor
REACH = 0.995          # of the leg's length: a lock gives way before it straightens the knee
SOFT = 0.97            # of the leg's length: past it a lock's pull eases toward REACH (soft IK)
LEGS = tuple(tuple(f"{n}_{s}" for n in ("UpperLeg", "LowerLeg", "Foot", "Toes")) for s in "LR")


def contacts(toe, fps, height=CONTACT_HEIGHT, speed=CONTACT_SPEED, floor=None):
    """(F,) True where the toe (F, 3) is within `height` of `floor` (its own lowest Y if None)
    and slower than `speed` horizontally (speed from the frames either side)."""
    step = np.linalg.norm(np.diff(toe[:, ::2], axis=0), axis=-1) * fps  # (F - 1,)
    v = np.maximum(np.r_[step[:1], step], np.r_[step, step[-1:]])
    low = toe[:, 1].min() if floor is None else floor
    return (toe[:, 1] - low < height) & (v < speed)


def key_floor(toes, known, dip=DIP):
    """The floor the keys stand on: the lowest of the toes (F, T, 3) on the `known` (F,) frames;
    None where no frame is known, or where the fill goes further than `dip` below it: then the
    keys are off the floor (a jump between airborne keys), not the fill through it."""
    on = np.asarray(known, dtype=bool)
    if not on.any():
        return None
    floor = float(toes[on, :, 1].min())
    return floor if floor - toes[:, :, 1].min() <= dip else None


def floor_lift(height, known, floor, blend):
    """(F,) how far to lift a toe at `height` (F,) so that it stays on `floor`: the dip's depth,
    spread by a running maximum and then a running mean over 2 * blend + 1 frames (which covers
    the dip on every frame and has no step), let go near each key as a contact's pin is, but
    never less than the dip itself. A key's toes stand on the floor or above it (it is the keys'
    lowest toe), so a dip beside a key is the fill's own, a drop within a frame or two, which
    the lift takes out: let go in full, it left toes 2.6 cm under the floor beside keys."""
    width = 2 * blend + 1
    depth = np.maximum(floor - height, 0.0)
    spread = np.lib.stride_tricks.sliding_window_view(np.pad(depth, blend, mode="edge"),
                                                      width).max(-1)
    spread = np.lib.stride_tricks.sliding_window_view(np.pad(spread, blend, mode="edge"),
                                                      width).mean(-1)
    return np.maximum(spread * _let_go(np.arange(len(height)), np.flatnonzero(known), blend),
                      depth)


def contact_runs(mask, min_len, merge=MERGE):
    """[(start, stop)] of the runs of True at least `min_len` long, once runs at most `merge`
    frames apart are joined."""
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
    runs = []
    for s, e in zip(edges[0::2], edges[1::2]):
        if runs and s - runs[-1][1] <= merge:
            s = runs.pop()[0]
        runs.append((s, e))
    return [(s, e) for s, e in runs if e - s >= min_len]


def toe_shift(toe, known, fps, blend=BLEND, height=CONTACT_HEIGHT, speed=CONTACT_SPEED,
              stray=STRAY, floor=None):
    """(F, 3) shift of the toe: horizontal, pinning it over each contact, faded in and out; up,
    lifting it onto `floor` where it dips below (none if None, and contacts then measured from
    its own lowest point); zero on every known frame. `blend` counts frames at RATE."""
    F = len(toe)
    pull, weight = np.zeros((F, 2)), np.zeros(F)  # sums over contacts of w (anchor - toe) and w
    keys = np.flatnonzero(known)
    blend, least, merge = (max(1, round(n * fps / RATE)) for n in (blend, MIN_CONTACT, MERGE))
    ends = np.arange(1, blend + 1)  # frames before a contact and after it that fade
    fade = _smooth(1 - ends / (blend + 1))
    for s, e in contact_runs(contacts(toe, fps, height, speed, floor), least, merge):
        inside = keys[(keys >= s) & (keys < e)]
        frames = np.arange(s, e)
        if len(inside):
            anchor = np.stack([np.interp(frames, inside, toe[inside, i]) for i in (0, 2)], -1)
        else:
            anchor = np.repeat(toe[s:e, ::2].mean(axis=0, keepdims=True), e - s, axis=0)
        if np.linalg.norm(anchor - toe[s:e, ::2], axis=-1).max() > stray:
            continue
        f = np.r_[s - ends[::-1], frames, e - 1 + ends]
        a = np.r_[np.repeat(anchor[:1], blend, 0), anchor, np.repeat(anchor[-1:], blend, 0)]
        w = np.r_[fade[::-1], np.ones(e - s), fade]
        outside = keys[(keys < s) | (keys >= e)]
        w = w * _let_go(f, outside, blend)  # near a key that the pin does not hold
        ok = (f >= 0) & (f < F)
        np.add.at(pull, f[ok], w[ok, None] * (a[ok] - toe[f[ok]][:, ::2]))
        np.add.at(weight, f[ok], w[ok])
    shift = np.zeros((F, 3))
    shift[:, ::2] = pull / np.maximum(weight, 1.0)[:, None]
    if floor is not None:
        shift[:, 1] = floor_lift(toe[:, 1], known, floor, blend)
    shift[known] = 0.0
    return shift


def _let_go(frames, keys, blend):
    """(len(frames),) weights that take a shift to nothing at each of the sorted `keys`, over the
    blend + 1 frames beside it; all ones without keys."""
    if not len(keys):
        return np.ones(len(frames))
    return np.minimum(1.0, key_distance(frames, keys) / (blend + 1))


def key_distance(frames, keys):
    """Distance of each of `frames` to the nearest of the sorted `keys`, in O(n log k)."""
    i = np.searchsorted(keys, frames)
    before = keys[np.maximum(i - 1, 0)]
    after = keys[np.minimum(i, len(keys) - 1)]
    return np.minimum(np.abs(frames - before), np.abs(after - frames))


def _smooth(x):
    return x * x * (3 - 2 * x)


def _between(a, b):
    """Quaternions (F, 4) of the smallest rotations taking directions a to b (F, 3)."""
    a, b = rot.normalize(a), rot.normalize(b)
    q = np.concatenate([1.0 + np.sum(a * b, -1, keepdims=True), np.cross(a, b)], -1)
    return rot.normalize(q)


def two_bone(hip, knee, ankle, target, toe):
    """New (knee, ankle) positions (F, 3) for a leg reaching for `target`: bone lengths kept, the
    knee in the plane of the hip, the target and the old knee (the toes' side if the leg is
    straight), the target clamped to the leg's reach."""
    a = np.linalg.norm(knee - hip, axis=-1)
    b = np.linalg.norm(ankle - knee, axis=-1)
    d_vec = target - hip
    u = rot.normalize(d_vec)
    d = np.clip(np.linalg.norm(d_vec, axis=-1), np.abs(a - b) + 1e-6, (a + b) * (1 - 1e-6))
    pole = knee - hip
    pole = pole - np.sum(pole * u, -1, keepdims=True) * u
    fallback = toe - ankle
    fallback = fallback - np.sum(fallback * u, -1, keepdims=True) * u
    bent = np.linalg.norm(pole, axis=-1, keepdims=True) > 1e-6
    v = rot.normalize(np.where(bent, pole, fallback))
    cos = np.clip((a * a + d * d - b * b) / (2 * a * d), -1.0, 1.0)
    sin = np.sqrt(1 - cos * cos)
    new_knee = hip + a[:, None] * (cos[:, None] * u + sin[:, None] * v)
    return new_knee, hip + d[:, None] * u


def soft_reach(x, start, limit):
    """Distances x eased from `start` toward `limit` (all (F,)), which they never reach: x itself
    below `start`, with a continuous slope past it. A hard clamp at `limit` would hold the knee
    at one angle for as long as the pin stays out of reach, then let go with a kink."""
    span = limit - start
    return np.where(x <= start, x, start + span * (1 - np.exp(-(x - start) / span)))


def within_reach(hip, knee, ankle, shift, reach=REACH, soft=SOFT, start=None):
    """`shift` (F, 3) of the ankle scaled down where it would take the ankle further from the hip
    than `soft` x the leg's length: there the distance eases toward `reach` x the length
    (soft_reach), but never pulls in an ankle the fill itself has further out. A pin out of
    reach would snap the knee straight, so the foot slides there instead. The scale is
    continuous in the pose, so giving way adds no pop. `start`: where the shift starts from,
    if not the ankle (the leg's length is the pose's all the same)."""
    d0 = (ankle if start is None else start) - hip
    length = np.linalg.norm(knee - hip, axis=-1) + np.linalg.norm(ankle - knee, axis=-1)
    want = np.linalg.norm(d0 + shift, axis=-1)
    r = np.maximum(soft_reach(want, soft * length, reach * length), np.linalg.norm(d0, axis=-1))
    ss, ds = np.sum(shift * shift, -1), np.sum(d0 * shift, -1)
    # largest w in [0, 1] with |d0 + w shift| <= r: the larger root of the quadratic in w
    disc = np.maximum(ds * ds - ss * (np.sum(d0 * d0, -1) - r * r), 0.0)
    w = np.where(want > r, (-ds + np.sqrt(disc)) / np.maximum(ss, 1e-300), 1.0)
    return shift * np.clip(w, 0.0, 1.0)[:, None]


def ankle_target(hip, knee, ankle, shift):
    """Where the ankle goes (F, 3) for the toe's `shift`: its lift onto the floor whole, its
    pull over a contact within_reach of the lifted ankle. Out of reach the pin gives way, not
    the lift: scaled with the pull, the lift left a toe 1.5 cm under the floor."""
    lift = shift * [0.0, 1.0, 0.0]
    return ankle + lift + within_reach(hip, knee, ankle, shift - lift, start=ankle + lift)


def lock_feet(quats, root, known, sk, fps, blend=BLEND, height=CONTACT_HEIGHT,
              speed=CONTACT_SPEED):
    """Canonical poses (quats (F, J, 4), root (F, 3)) of the Skeleton `sk` with both feet locked
    over their contacts; `known` (F,) marks the keys, which come back unchanged. Only the legs'
    rotations change."""
    quats = np.array(quats, dtype=np.float64)
    known = np.asarray(known, dtype=bool)
    names, parents = sk.names, sk.parents
    g, p = forward_kinematics(quats, root, sk)
    floor = key_floor(p[:, [names.index(leg[3]) for leg in LEGS]], known)
    for leg in LEGS:
        up, low, foot, toe = (names.index(n) for n in leg)
        shift = toe_shift(p[:, toe], known, fps, blend, height, speed, floor=floor)
        on = np.flatnonzero(np.linalg.norm(shift, axis=-1) > 0)
        if not len(on):
            continue
        H, K, A = p[on, up], p[on, low], p[on, foot]
        K2, A2 = two_bone(H, K, A, ankle_target(H, K, A, shift[on]), p[on, toe])
        r1 = _between(K - H, K2 - H)
        r2 = _between(rot.quat_rotate(r1, A - K), A2 - K2)
        g_up = rot.quat_mul(r1, g[on, up])
        g_low = rot.quat_mul(r2, rot.quat_mul(r1, g[on, low]))
        quats[on, up] = rot.quat_mul(rot.quat_conj(g[on, parents[up]]), g_up)
        quats[on, low] = rot.quat_mul(rot.quat_conj(g_up), g_low)
        quats[on, foot] = rot.quat_mul(rot.quat_conj(g_low), g[on, foot])
    return quats, np.asarray(root, dtype=np.float64)
