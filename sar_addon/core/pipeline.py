"""A fill from the keys it has read to its finished poses, in the one order that ships.

The model fills the gaps (sequence.fill_chains), each joint keyed on a partly known frame is
eased onto its key (joint_keys), limbs keyed alone are met as pins (pins), Foot Lock holds the
planted feet (footlock) and the limit on holds keeps a pose keyed twice still (holds). The
add-on fills through it (blender/fill.py reads the keys and writes what it returns), and so does
`build.py eval`, so what the evaluation scores is what ships. Strength per body part comes after,
in the rig's channels, because it blends toward Blender's own curves there.
"""
from dataclasses import dataclass

import numpy as np

from . import rotations as rot, sequence, variation
from .errors import FillError
from .footlock import lock_feet
from .holds import limit_holds
from .joint_keys import meet_joint_keys
from .mapping import PARTS
from .models import DEFAULT_GRAPH
from .pins import meet_pins, pin_targets
from .skeleton import Skeleton

LEGS = ("leg_l", "leg_r")  # a frame where any of their joints is keyed holds its feet: Foot Lock


@dataclass
class Partial:
    """The partly known frames between a clip's keys, as the animator's curves show them."""
    frames: np.ndarray   # (P,) frames strictly between whole-pose keys
    quats: np.ndarray    # (P, J, 4)
    root: np.ndarray     # (P, 3)
    known: np.ndarray    # (P, J + 1) the joints keyed there, the root's position last


@dataclass
class Clip:
    """A clip's keys as a fill reads them. Frames are whole numbers, increasing, in the clip's own
    count (the scene's frames in the add-on)."""
    frames: np.ndarray       # (K,) the whole-pose keys the model sees, context keys among them
    quats: np.ndarray        # (K, J, 4) canonical local rotations there
    root: np.ndarray         # (K, 3) the hips' position, metres
    partial: Partial = None  # none where every keyed frame is a whole key
    span: tuple = None       # (first, last) frame returned: the chosen keys; default all of them
    pins: list = None        # [(frame, end joint, target (3,))] to meet; None: pin_targets' reading
    fixed: tuple = ()        # joints given on every frame (no bone carries them): never a pin

    def __post_init__(self):
        if self.partial is not None and not len(self.partial.frames):
            self.partial = None
        if self.span is None:
            self.span = (int(self.frames[0]), int(self.frames[-1]))


def skeleton_of(model):
    """The model's skeleton, or None for a model without one (SLERP)."""
    if model.offsets is None:
        return None
    return Skeleton.of_model(model.joint_names, model.parents, model.offsets)


def fill(model, clips, *, fps, graph=DEFAULT_GRAPH, spacing=8, foot_lock=False, progress=None,
         seed=0, source=None):
    """Each clip's finished poses [(quats (F, J, 4), root (F, 3))] on every frame of its span.
    `fps` is the clips' frame rate; clips filled together share the model's calls. `seed`: the
    variation (core.variation; 0 the one fill), drawn from `source` (default its choice for
    the model); every seed is finished alike, so it keeps the keys, holds, pins and Foot Lock."""
    if foot_lock and model.offsets is None:
        raise FillError("Foot Lock needs the SAR model's skeleton; turn it off to fill by SLERP")
    raw = generate(model, clips, fps=fps, graph=graph, spacing=spacing, progress=progress,
                   seed=seed, source=source)
    return [finish(model, c, q, r, fps=fps, foot_lock=foot_lock) for c, (q, r) in zip(clips, raw)]


def ratio(model, fps):
    """Model frames per clip frame."""
    return 1.0 if model.fps is None else model.fps / fps


def generate(model, clips, *, fps, graph=DEFAULT_GRAPH, spacing=8, progress=None, seed=0,
             source=None):
    """The model's fill of each clip, before it is finished: [(quats, root)] on every frame from
    its first key to its last. The model runs on its own time grid, one window per gap; the gaps
    outside a clip's span are context, which their first fill alone serves. Each gap's variation
    under `seed` is drawn from its first key's frame in the clip (core.variation)."""
    draws = [variation.draws(model, c.frames, seed, graph, spacing, source) for c in clips]
    step = [ratio(model, fps) for _ in clips]
    chains, only = [], []
    for c, k in zip(clips, step):
        chain = [rot.quat_to_aa(c.quats).astype(np.float32), c.root.astype(np.float32)]
        if c.partial is not None:
            p = c.partial
            both = np.union1d(c.frames, p.frames)
            grid = sequence.model_grid(both, k)  # no two frames on one model frame
            chain += [grid[np.isin(both, c.frames)],
                      (grid[np.isin(both, p.frames)], rot.quat_to_aa(p.quats).astype(np.float32),
                       p.root.astype(np.float32), p.known)]
        else:
            chain.append(sequence.model_grid(c.frames, k))
        chains.append(tuple(chain))
        keys = c.frames
        only.append(np.flatnonzero((keys[:-1] >= c.span[0]) & (keys[1:] <= c.span[1])).tolist())
    outs = sequence.fill_chains(model, chains, graph=graph, spacing=spacing, progress=progress,
                                only=only, draws=None if seed == 0 else draws)
    return [sequence.resample(r, t, np.arange(c.frames[-1] - c.frames[0] + 1) * k)
            for (r, t), c, k in zip(outs, clips, step)]


def finish(model, clip, quats, root, *, fps, foot_lock=False):
    """`generate`'s fill of `clip` finished as the add-on finishes it, cut to the clip's span:
    joints met on their own keys and pins met (a model with a skeleton), Foot Lock where asked,
    then the limit on holds (a model with a skeleton). Keyed frames come back unchanged; Foot
    Lock needs the model's skeleton (`fill` says so)."""
    sk = skeleton_of(model)
    first, p = int(clip.frames[0]), clip.partial
    frame = np.arange(first, clip.frames[-1] + 1)
    known = np.isin(frame, clip.frames)
    keys = np.flatnonzero(known)
    if p is not None and sk is not None:  # SLERP keeps its corners at every key
        quats, root = meet_joint_keys(quats, root, keys, p.frames - first, p.known)
        pins = clip.pins
        if pins is None:
            pins = pin_targets(sk, p.frames, p.quats, p.root, p.known, clip.fixed)
        quats, root = meet_pins(quats, root, keys, [(f - first, j, t) for f, j, t in pins], sk)
    partly = p.frames if p is not None else np.zeros(0, int)
    if foot_lock:
        legs = [sk.names.index(j) for part in LEGS for j in PARTS[part]]
        held = np.isin(frame, partly[p.known[:, legs].any(1)]) if p is not None else False
        quats, root = lock_feet(quats, root, known | held, sk, fps)
    if sk is not None:
        quats, root = limit_holds(quats, root, known | np.isin(frame, partly), sk)
    span = slice(clip.span[0] - first, clip.span[1] - first + 1)
    return quats[span], root[span]
