"""What a training step is given: the known frames (the tasks, shared by a batch or, for keys
at each window's own extremes, per window), which body parts are known apart from the keys, and
the windows themselves (drawn per library weight, slowed, held, mirrored). Numpy, the windows
handed back as torch tensors; every draw comes from the run's one generator, so that a resumed
run and a run over several processes draw what one uninterrupted process draws.
"""
import numpy as np
import torch

from sar_addon.core import sequence
from sar_addon.core.mapping import PARTS
from sar_addon.core.skeleton import forward_kinematics, mirror
from model.train.data import gather_windows


def joint_parts(skeleton):
    """The joint indices of each body part (mapping.PARTS), the root's position (index J) with
    the root part's rotations."""
    index = {n: j for j, n in enumerate(skeleton.names)}
    out = [[index[n] for n in names if n in index] for names in PARTS.values()]
    out[list(PARTS).index("root")].append(len(skeleton.names))
    return out


def sample_task(rng, tc, max_frames: int):
    """A known-frame set shared by the batch: context + end key (or + context after the gap),
    keys at a near-regular spacing, two keys, or several keys anywhere."""
    u = rng.random()
    rest = tc.context_tasks + tc.key_tasks
    if tc.context_tasks <= u < rest:
        m = int(rng.integers(2, 5))
        k = int(rng.integers(tc.min_gap, (max_frames - 1) // m + 1))
        gaps = np.clip(k + rng.integers(-(k // 4), k // 4 + 1, size=m), 2, None)
        while gaps.sum() + 1 > max_frames:
            gaps[np.argmax(gaps)] -= 1
        known = np.zeros(int(gaps.sum()) + 1, bool)
        known[np.cumsum(gaps)] = True
    elif rest <= u < rest + 2 / 3 * (1 - rest):
        n = int(rng.integers(tc.min_gap, tc.max_gap + 1)) + 2
        known = np.zeros(n, bool)
    elif u >= rest:
        n = int(rng.integers(16, min(max_frames, 2 * tc.max_gap) + 1))
        known = np.zeros(n, bool)
        known[rng.choice(np.arange(2, n - 2), size=int(rng.integers(1, 4)), replace=False)] = True
    else:
        c = int(rng.integers(2, tc.max_context + 1))
        after = 1
        if rng.random() < tc.after_context:
            after = int(rng.integers(2, tc.max_context + 1))
        n = c + int(rng.integers(5, tc.max_gap + 1)) + after
        known = np.zeros(n, bool)
        known[:c] = True
        known[n - after:] = True
    known[0] = known[-1] = True
    return known


def long_task(rng, tc, max_frames: int):
    """One gap longer than the others, max_gap to long_gap frames (a key every 120 frames is one
    such gap), with 1 to 10 known frames on either side, in at most max_frames frames."""
    before, after = (int(x) for x in rng.integers(1, tc.max_context + 1, size=2))
    top = min(tc.long_gap, max_frames - before - after)
    n = before + int(rng.integers(min(tc.max_gap + 1, top), top + 1)) + after
    known = np.zeros(n, bool)
    known[:before] = True
    known[n - after:] = True
    return known


def sample_parts(rng, known, batch, joint_parts, share):
    """Per-joint knowledge (batch, N, J + 1) on top of the batch's known frames (N,): in a
    `share` of the windows one body part (`joint_parts`: the joint indices of each part, the
    root's position J with the root part's) is known apart from the rest of the pose, in one of
    three ways an animator keys: on 1 to 3 extra frames in each gap (staggered keys), on one frame
    inside a gap (a pin), or on every frame (a part kept as it is, the rest filled)."""
    n, width = len(known), 1 + max(max(p) for p in joint_parts)
    out = np.repeat(known[None, :, None], batch, 0).repeat(width, 2)
    keys = np.flatnonzero(known)
    gaps = [np.arange(a + 1, b) for a, b in zip(keys[:-1], keys[1:]) if b - a > 1]
    if not gaps:
        return out
    for i in np.flatnonzero(rng.random(batch) < share):
        joints = joint_parts[int(rng.integers(len(joint_parts)))]
        way = int(rng.integers(3))
        if way == 0:
            frames = np.concatenate([rng.choice(g, size=min(len(g), int(rng.integers(1, 4))),
                                                replace=False) for g in gaps])
        elif way == 1:
            g = gaps[int(rng.integers(len(gaps)))]
            frames = g[int(rng.integers(len(g)))][None]
        else:
            frames = np.arange(n)
        out[i, frames[:, None], np.asarray(joints)[None]] = True
    return out


def sample_batch(rng, motion, lengths, n, batch, skeleton, part=slice(None), slow=(0.0, 1.0),
                 hold=(0.0, 0.0)):
    """Windows of n frames: a global batch of `batch` drawn from `rng`, of which the rows of
    `part` (this process's share) are read; a share slow[0] of them slowed to a pace drawn from
    [slow[1], 1] (`slowed`), and a share hold[0] of the others to a pace in [0, hold[1]]."""
    ok = np.flatnonzero(lengths >= n)
    draw = lengths[ok] * motion.weight[ok]  # frames times the library's weight (--data PATH@W)
    clips = rng.choice(ok, size=batch, p=draw / draw.sum())
    starts = (rng.random(batch) * (lengths[clips] - n + 1)).astype(np.int64)
    flip = rng.random(batch) < 0.5
    pace = np.where(rng.random(batch) < slow[0], rng.uniform(slow[1], 1.0, batch), 1.0)
    pace = np.where(rng.random(batch) < hold[0], rng.uniform(0.0, hold[1], batch), pace)
    clips, starts, flip, pace = clips[part], starts[part], flip[part], pace[part]
    q, r = gather_windows(motion, np.stack([clips, starts], 1), n)
    if (pace < 1).any():
        q, r = slowed(q, r, pace)
    if flip.any():
        mq, mr = mirror(q[flip], r[flip], skeleton)
        q, r = q.copy(), r.copy()
        q[flip], r[flip] = mq, mr
    return torch.from_numpy(q.astype(np.float32)), torch.from_numpy(r.astype(np.float32))


def slowed(q, r, pace):
    """Windows quats (W, N, J, 4) and root (W, N, 3) played at `pace` (W,) times their speed from
    their first frame (sequence.resample_quats). Without it a gap of slow motion is rare in
    training, and the model adds motion where interpolation is already right."""
    rows = [sequence.resample_quats(q[i], r[i], np.arange(q.shape[1]) * pace[i])
            for i in range(len(q))]
    return np.stack([a for a, _ in rows]), np.stack([b for _, b in rows])


def motion_speed(q, r, skeleton):
    """(W, N) how fast each frame of windows q (W, N, J, 4), r (W, N, 3) moves: the mean over
    the limbs (relative to the hips) and the hips of their central difference; inf at the ends."""
    _, p = forward_kinematics(q, r, skeleton)  # (W, N, J, 3)
    root = skeleton.root
    rel = p - p[:, :, root:root + 1]
    rel[:, :, root] = p[:, :, root]
    speed = np.full(p.shape[:2], np.inf)
    speed[:, 1:-1] = np.linalg.norm(rel[:, 2:] - rel[:, :-2], axis=-1).mean(-1)
    return speed


def extremes(speed, k):
    """Key frames (K,) of one motion (speed (N,), motion_speed's) at its extremes, as animators
    pose: the ends, and each next key the slowest frame k / 2 to 3k / 2 after the last (so about
    k apart), where the limbs and hips slow to turn; the last gap at least k / 2."""
    n, half = len(speed), max(2, int(k) // 2)
    keys = [0]
    while n - 1 - keys[-1] > 3 * k // 2:
        lo, hi = keys[-1] + half, min(keys[-1] + 3 * k // 2, n - 1 - half)
        keys.append(lo + int(np.argmin(speed[lo:hi + 1])))
    return np.array(keys + [n - 1])


def extreme_keys(rng, q, r, skeleton, batch, part, min_gap, max_gap):
    """Whole keys (W, N) bool at each window's own extremes (`extremes`), k drawn per window in
    [min_gap, 2 max_gap / 3] from the global batch's draws, so every process of a run keeps its
    stream. q (W, N, J, 4), r (W, N, 3): this process's `part` of the batch."""
    spacing = rng.integers(min_gap, max(min_gap, 2 * max_gap // 3) + 1, size=batch)[part]
    speed = motion_speed(q, r, skeleton)
    known = np.zeros(speed.shape, bool)
    for i, k in enumerate(spacing):
        known[i, extremes(speed[i], k)] = True
    return known
