"""What the limit on holds costs on motion capture, by tolerance: the figures behind
sar_addon.core.holds.HOLD.

    python -m model.tools.hold_tolerance [--clips 150] [--tolerances 0,0.01,0.02,0.03,inf]

The first CLIPS test clips of the Bandai split, a key every 30 and every 60 frames, filled by the
shipped SAR file as the add-on fills a sequence (long_sequences.addon_fill) with Foot Lock; then
the limit on holds applied to gaps whose keys lie within each tolerance (0: none, inf: every gap).
Prints the MPJPE over the frames between keys and how many clips the limit changed. Keys in
motion capture repeat a pose only by chance, so what the limit changes here is what it costs.
"""
import argparse

import numpy as np

from model.eval import long_sequences as L
from model.train.data import DEFAULT_DATA, load_motion, parse_sources, split_names
from sar_addon.core import models
from sar_addon.core.footlock import lock_feet
from sar_addon.core.holds import limit_holds
from sar_addon.core.pipeline import skeleton_of
from sar_addon.core.skeleton import forward_kinematics


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--clips", type=int, default=150)
    p.add_argument("--tolerances", default="0,0.01,0.02,0.03,inf")
    p.add_argument("--model", default=str(models.DEFAULT_MODEL))
    args = p.parse_args(argv)
    tolerances = [float(t) for t in args.tolerances.split(",")]
    motion = load_motion(parse_sources([str(DEFAULT_DATA)])[0])
    test = motion.subset(split_names(motion.names)["test"])
    model = models.TorchModel(models.load_torchscript(args.model))
    body = skeleton_of(model)
    lengths = np.diff(test.starts)[:args.clips]
    for every in (30, 60):
        clips = [c for c in range(len(lengths)) if L.clip_keys(lengths[c], every) is not None]
        keys = [L.clip_keys(lengths[c], every) for c in clips]
        spans = [slice(test.starts[c], test.starts[c] + k[-1] + 1) for c, k in zip(clips, keys)]
        quats, roots = [test.quats[s] for s in spans], [test.root[s] for s in spans]
        known = [np.isin(np.arange(len(r)), k) for r, k in zip(roots, keys)]
        locked = [lock_feet(q, r, kn, body, model.fps) for (q, r), kn in
                  zip(L.addon_fill(model, quats, roots, keys, models.DEFAULT_GRAPH)[1], known)]
        truth = [forward_kinematics(q, r, motion.skeleton)[1] for q, r in zip(quats, roots)]
        for hold in tolerances:
            total, count, changed = 0.0, 0, 0
            for (q, r), kn, gt in zip(locked, known, truth):
                if hold > 0:
                    lq, lr = limit_holds(q, r, kn, body, hold)
                    changed += int(not np.array_equal(lq, q))
                    q, r = lq, lr
                err = np.linalg.norm(forward_kinematics(q, r, motion.skeleton)[1] - gt, axis=-1)
                total += err.mean(-1)[~kn].sum()
                count += int((~kn).sum())
            print(f"a key every {every} frames, {len(clips)} clips, hold tolerance {hold:g} m: "
                  f"MPJPE {total / count:.5f} m, {changed} clips changed", flush=True)


if __name__ == "__main__":
    main()
