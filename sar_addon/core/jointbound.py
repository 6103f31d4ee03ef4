"""Key Reduction's bound on joint positions, apart from Blender: what a channel's error does to
the joints below it, and which bone to key where a joint is too far from the dense fill.

A rotation error of a radians at a bone moves each joint below it by at most a times their
distance, and errors add along a limb: a bound on each channel alone lets a hand drift by the
sum. So a first tolerance per bone is the bound shared out by the bone's reach (the furthest
joint below it), and where a joint still lands too far, the bone that moves it most there is
keyed tighter (blender.keyreduce, which has Blender evaluate the curves).
"""
import numpy as np

# of the bound, what the first tolerances let one bone move the furthest joint below it (and the
# hips' location move the hips): errors of a dozen bones rarely line up, and where they do the
# check keys them tighter
SHARE = 0.25


def reach(positions, parents):
    """(B,) for each bone the largest distance from its head to a head below it over all frames
    (0 for a bone with nothing below), from `positions` (F, B, 3) and `parents` (B,) (-1 at
    the top; a parent before its children)."""
    out = np.zeros(len(parents))
    for d in range(len(parents)):
        b = parents[d]
        while b >= 0:
            out[b] = max(out[b], float(np.linalg.norm(positions[:, d] - positions[:, b], axis=-1).max()))
            b = parents[b]
    return out


def first_radians(reaches, bound, cap):
    """Each bone's first rotation tolerance, radians: the bound's SHARE over its reach, at most
    `cap` (a bone with nothing below it gets the cap)."""
    with np.errstate(divide="ignore"):
        return np.minimum(cap, SHARE * bound / np.asarray(reaches, dtype=np.float64))


def culprits(dense, got, angles, shifts, parents, root, bound):
    """Where a joint lands further than `bound` from the dense fill, the bone that moves it most
    there: (frame indices, bone indices, whether it is the location) over every offending frame
    and joint. `dense`, `got`: (F, B, 3) heads; `angles` (F, B): each bone's rotation error;
    `shifts` (F,): the location error of bone `root`, which moves its own head and all below."""
    off = np.linalg.norm(got - dense, axis=-1)  # (F, B)
    frames, joints = np.nonzero(off > bound)
    bones, location = np.empty(len(frames), dtype=int), np.zeros(len(frames), dtype=bool)
    for n, (f, d) in enumerate(zip(frames, joints)):
        best, b = -1.0, parents[d]
        under_root = d == root
        while b >= 0:
            moved = angles[f, b] * np.linalg.norm(dense[f, d] - dense[f, b])
            if moved > best:
                best, bones[n] = moved, b
            under_root |= b == root
            b = parents[b]
        if under_root and shifts[f] > best:
            bones[n], location[n] = root, True
    return frames, bones, location


def rotation_angles(a, b):
    """(...) angles between rotation matrices a and b (..., 3, 3), radians."""
    cos = (np.einsum("...ij,...ij->...", a, b) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))
