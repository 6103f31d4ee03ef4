"""Variations: other plausible fills of the same keys, one seed each.

Seed 0 is the one fill. Any other seed gives each gap its own draws, hashed from (seed, the
gap's first key frame) rather than taken from a global generator, so that a seed fills the same
on every machine and thread count, and a refill of one gap gives it what a fill of every gap
does. The draws go where the model can use them: a model with a variation code (`latent` > 0)
takes z ~ N(0, I) per window; one without takes the graph's own order, the keyframe level's
spacing, which conditions every frame generated after it.
Which source, and whether a seed's fill is mirror-averaged, is SOURCES' choice, measured by
`build.py eval --section variations` (model/eval/variations.py).
"""
import hashlib
from dataclasses import dataclass

import numpy as np

from .errors import FillError

SPACINGS = tuple(range(4, 13))  # the keyframe spacings the shipped models trained over


@dataclass(frozen=True)
class Source:
    """Where a seed's variety comes from: "latent" (z ~ N(0, I)) or "order" (the keyframe
    spacing drawn from SPACINGS and, where `graphs` names several, the graph kind among them,
    else the fill's own); `mirrored`: averaged with the mirror image's fill, which draws the
    same variation mirrored and so blurs it."""
    kind: str
    mirrored: bool
    graphs: tuple = ()


# what a seed other than 0 draws, per kind of model (model/eval/variations.py measures them).
# Not mirror-averaged: the mirror image's fill draws the same variation mirrored, and the
# average cancels it (the shipped model's spacing, 2 clips: 0.04 cm between seeds unmirrored,
# 0.00 cm averaged on Bandai; 0.16 and 0.02 cm on CMU dance); the graph kind adds nothing.
SOURCES = {"latent": Source("latent", mirrored=False), "order": Source("order", mirrored=False)}


@dataclass(frozen=True)
class Draw:
    """One gap's fill options under a seed: the graph, its spacing, the mirror average and the
    variation code (float32 (latent,) or None)."""
    graph: str
    spacing: int
    mirrored: bool = True
    z: np.ndarray = None

    def options(self):
        """What windows must share to run in one model call."""
        return self.graph, self.spacing, self.mirrored


def check_seed(seed):
    """The seed as an int, or the one-line error that names the fix."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise FillError(f"the variation seed must be a whole number, 0 or more, not {seed!r}; "
                        f"0 is the one fill, 1, 2, ... the others")
    return int(seed)


def uniforms(seed, frame, n):
    """n floats in (0, 1) from sha256 of (seed, frame, counter): the same bits everywhere."""
    words = b"".join(hashlib.sha256(f"sar-variation:{seed}:{frame}:{i}".encode()).digest()
                     for i in range((n + 3) // 4))
    u = np.frombuffer(words, dtype="<u8")[:n].astype(np.float64)
    return (u + 0.5) / 2.0 ** 64


def normals(seed, frame, n):
    """n standard normal draws (Box-Muller over `uniforms`)."""
    u = uniforms(seed, frame, 2 * n)
    return np.sqrt(-2.0 * np.log(u[:n])) * np.cos(2.0 * np.pi * u[n:])


def source_of(model):
    """The Source a seed draws from for `model`."""
    return SOURCES["latent" if getattr(model, "latent", 0) else "order"]


def draw(model, seed, frame, graph, spacing, source=None):
    """The Draw of the gap whose first key is `frame` (the clip's frames): seed 0 the one fill
    (`graph`, `spacing`, mirror-averaged, no code)."""
    if check_seed(seed) == 0:
        return Draw(graph, spacing)
    source = source or source_of(model)
    u = uniforms(seed, frame, 2)
    if source.kind == "latent":
        z = normals(seed, frame, int(model.latent)).astype(np.float32)
        return Draw(graph, spacing, source.mirrored, z)
    kinds = source.graphs or (graph,)
    return Draw(kinds[int(u[1] * len(kinds))], SPACINGS[int(u[0] * len(SPACINGS))],
                source.mirrored)


def draws(model, frames, seed, graph, spacing, source=None):
    """Per gap of the keys at `frames` (gap g: frames[g]..frames[g + 1]), its Draw; None for
    seed 0, whose fill takes no draws."""
    if check_seed(seed) == 0:
        return None
    return [draw(model, seed, int(f), graph, spacing, source) for f in frames[:-1]]


def seed_at(stored, a, b):
    """The seed of the gap a..b, from `stored` {(first key, last key): seed} of the gaps filled
    before: its own, else that of a stored gap it overlaps (a key added or moved inside a gap
    keeps the gap's seed), else 0."""
    if (a, b) in stored:
        return int(stored[a, b])
    return next((int(s) for (c, d), s in sorted(stored.items()) if c < b and a < d), 0)
