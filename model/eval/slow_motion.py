"""Slow motion: held-out clips played slower, a key every 15 frames, filled the way the add-on
fills a sequence. Between close keys slow motion is nearly a straight line, which interpolation
already gets right; this measures whether a model adds motion that is not there (a slow walk, an
idle, a gesture keyed densely). `python -m model.eval.slow_motion` prints a Markdown table for
docs/MODEL.md; it is not part of `build.py eval`, which it would make 10 minutes longer.
"""
import argparse

import numpy as np

from model.eval import metrics as M
from model.eval.evaluate import DEFAULT_BERT, load_model
from model.eval.long_sequences import addon_fill, clip_keys, padded, padded_known
from model.train.data import DEFAULT_DATA, load_motion, split_names
from sar_addon.core import models, sequence
from sar_addon.core.skeleton import forward_kinematics

PACES = (1.0, 0.5, 0.3)  # times the capture's speed
EVERY = 15               # frames between keys, at the slowed pace
FRAMES = 300             # source frames per clip (10 s): the slowest pace makes 1,000 of them


def played_at(quats, root, pace):
    """A clip (F, J, 4), (F, 3) at `pace` times its speed, frame 0 first: SLERP and lerp between
    the two nearest frames."""
    u = np.arange(0.0, len(root) - 1 + 1e-9, pace)
    return sequence.resample_quats(quats, root, u)


def evaluate(clips, methods, skeleton, paces=PACES, every=EVERY):
    """{pace: {method: (MPJPE m, jerk ratio)}} over clips [(quats, root)], methods
    {label: (model, graph)}: generated frames only, MPJPE on the body joints, as in the long
    sequences of `build.py eval`."""
    out, body = {}, skeleton.body
    for pace in paces:
        slow = [played_at(q, r, pace) for q, r in clips]
        keys = [clip_keys(len(r), every) for _, r in slow]
        slow = [(q[:k[-1] + 1], r[:k[-1] + 1], k) for (q, r), k in zip(slow, keys) if k is not None]
        n = max(len(r) for _, r, _ in slow)
        gt = padded([forward_kinematics(q, r, skeleton)[1] for q, r, _ in slow], n)
        known = padded_known([len(r) for _, r, _ in slow], [k for _, _, k in slow], n)
        out[pace] = {}
        for label, (model, graph) in methods.items():
            _, fills = addon_fill(model, [q for q, _, _ in slow], [r for _, r, _ in slow],
                                  [k for _, _, k in slow], graph)
            pred = padded([forward_kinematics(q, r, skeleton)[1] for q, r in fills], n)
            out[pace][label] = (M.mpjpe(pred, gt, known, body), M.jerk_ratio(pred, gt, known))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--split", default="test", choices=["train", "val", "test"])
    p.add_argument("--limit", type=int, help="only the first N clips of the split")
    p.add_argument("--sar", default=str(models.DEFAULT_MODEL))
    p.add_argument("--bert", default=str(DEFAULT_BERT))
    args = p.parse_args(argv)
    motion = load_motion(DEFAULT_DATA)
    names = split_names(motion.names)[args.split][:args.limit]
    index = {n: i for i, n in enumerate(motion.names)}
    clips = [tuple(np.asarray(x[:FRAMES], np.float64) for x in motion.clip(index[n]))
             for n in names]
    sar, bert = (models.TorchModel(load_model(m), m) for m in (args.sar, args.bert))
    methods = {"SLERP": (models.SlerpModel(), "pipeline"),
               f"BERT-like ({bert.version})": (bert, "parallel"),
               f"SAR ({sar.version})": (sar, models.DEFAULT_GRAPH)}
    res = evaluate(clips, methods, motion.skeleton)
    print(f"{len(clips)} {args.split} clips, their first {FRAMES} frames, a key every {EVERY} "
          f"frames at each pace; MPJPE (m) / jerk ratio on the generated frames\n")
    print("| method | " + " | ".join(f"pace {p:g}" for p in res) + " |")
    print("|---|" + "---|" * len(res))
    for label in methods:
        print(f"| {label} | " + " | ".join(f"{res[p][label][0]:.4f} / {res[p][label][1]:.2f}"
                                           for p in res) + " |")


if __name__ == "__main__":
    main()
