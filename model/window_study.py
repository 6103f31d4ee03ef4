"""How the shipped model's accuracy depends on the window it is given: one gap, or several keys.

    python -m model.window_study [--windows 300]

The add-on's choice of one window per gap (sar_addon/fill.py, `windows`) rests on this table:
MPJPE of SAR and SLERP on random test-split windows (fixed seed) for several key layouts.
"""
import argparse

import numpy as np

from model import metrics
from model.baselines import slerp
from model.data import gather_windows, load_motion, split_names
from model.evaluate import load_model, model_fill
from sar_addon.motion.skeleton import forward_kinematics
from sar_addon.operators import DEFAULT_MODEL

LAYOUTS = [(31, [0, 30]), (61, [0, 60]), (61, [0, 30, 60]), (91, [0, 45, 90]),
           (91, [0, 30, 60, 90])]  # (window frames, known frames)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--windows", type=int, default=300)
    args = p.parse_args(argv)
    motion = load_motion()
    test = motion.subset(split_names(motion.names)["test"])
    model = load_model(DEFAULT_MODEL)
    sk, rng = motion.skeleton, np.random.default_rng(0)
    lengths = np.diff(test.starts)
    print("| frames | keys | SAR MPJPE (m) | SLERP MPJPE (m) | SAR / SLERP |\n|---|---|---|---|---|")
    for n, keys in LAYOUTS:
        clips = rng.choice(np.flatnonzero(lengths >= n), args.windows)
        starts = (rng.random(args.windows) * (lengths[clips] - n + 1)).astype(int)
        q, r = gather_windows(test, np.stack([clips, starts], 1), n)
        known = np.zeros((args.windows, n), bool)
        known[:, keys] = True
        gt = forward_kinematics(q, r, sk)[1]
        err = [metrics.mpjpe(forward_kinematics(pq, pr, sk)[1], gt, known, sk.body)
               for pq, pr in (model_fill(model, q, r, known, "pipeline"), slerp(q, r, known))]
        print(f"| {n} | {', '.join(map(str, keys))} | {err[0]:.4f} | {err[1]:.4f} | "
              f"{err[0] / err[1]:.2f} |")


if __name__ == "__main__":
    main()
