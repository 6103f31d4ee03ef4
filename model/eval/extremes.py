"""Keys at the motion's extremes, as animators pose: whole test clips keyed where the limbs and
hips slow to turn (model.train.tasks.extremes: each next key the slowest frame K / 2 to 3K / 2
after the last), filled as the long-sequence setting fills a key every K frames. Uneven gaps, and
keys where Blender's auto-clamped handles lie flat, which suits Bezier: the setting that tells
whether SAR is ahead of Bezier where an animator would key. Part of `build.py eval`.
"""
import functools

import numpy as np

from model.eval import long_sequences as L
from model.train.tasks import extremes, motion_speed

EVERY = (30,)
ROWS = ("Blender default (auto-clamped Bezier)", "SLERP", "BERT-like (full attention)",
        "SAR (ours)", "SAR + foot lock")


def placement(test):
    """placement(c, K) for evaluate_long: clip c's keys at its extremes about K apart (None
    where the clip is shorter than one gap); each clip's forward kinematics runs once, however
    often the fills, Blender's and the gap figures ask for its keys."""
    @functools.lru_cache(maxsize=None)
    def keys(c, every):
        q, r = test.clip(c)
        if len(r) < every + 1:
            return None
        return extremes(motion_speed(np.asarray(q)[None], np.asarray(r)[None], test.skeleton)[0],
                        every)
    return keys


def evaluate_extremes(test, sources, models, feet, root_joint, log=print):
    """{K: {"clips", "frames", "gaps", "results"}}, as evaluate_long's with keys at the extremes;
    "gaps" gives the shortest, median and longest gap."""
    where = placement(test)
    report, _ = L.evaluate_long(test, sources, models, test.skeleton, feet, root_joint, log=log,
                                key_every=EVERY, methods={m: L.METHODS[m] for m in ROWS},
                                placement=where)
    for every, v in report.items():
        gaps = np.concatenate([np.diff(k) for c in range(len(test.names))
                               if (k := where(c, every)) is not None])
        v["gaps"] = [int(gaps.min()), float(np.median(gaps)), int(gaps.max())]
    return {str(k): v for k, v in report.items()}
