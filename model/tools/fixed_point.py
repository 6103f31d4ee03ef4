"""How far fixed-point (Jacobi) decoding is from SAR's step-by-step generation, for issue 27:

    python -m model.tools.fixed_point [--model PATH] [--windows 16] [--seed 0]

Every generated frame is guessed at once (the base), then all rows run in one masked pass
(`SARNet.forward` with the FDAM, as in training) and each frame takes what its row predicts from
the guesses; repeated, the guesses reach the sequential result exactly after at most as many
passes as the graph is deep. One pass costs about as much arithmetic as all the sequential steps
together, so it pays only if a few passes are enough. Printed: the largest joint distance (mm)
from the sequential fill after k passes, unmirrored, on random test-split windows of the Bandai
data: two keys 29 frames apart, and the second pass's window (a 30-frame gap with 5 known frames
either side).
"""
import argparse
import statistics
from contextlib import contextmanager

import numpy as np
import torch

from model.tools import bench
from model.tools.canonical import skeleton
from model.train.data import gather_windows, load_motion, split_names, window_starts
from sar_addon.core import rotations as rot
from sar_addon.core.models import DEFAULT_MODEL
from sar_addon.core.skeleton import forward_kinematics

PASSES = (2, 4, 6, 8, 10, 12, 15)
SETTINGS = {"two keys, 29-frame gap": (31, [0, 30]),
            "second pass: 30-frame gap, 5 known either side": (41, [*range(6), *range(35, 41)])}


def fixed_point(net, passes):
    """An Inbetween.generate that runs `passes` masked passes instead of one step per frame."""
    def generate(rot6d, root, base6d, base_root, known, order, mask, target, lag=1, z=None):
        known = net.per_joint(known)
        bb = torch.arange(known.shape[0])[:, None]
        first = int(known.all(-1).sum(1).min())
        at = torch.arange(first, known.shape[1])
        rows, frames = order[:, at - lag], order[:, at]  # row order[p - lag] predicts order[p]
        keep = known[bb, frames]
        x6, xr = rot6d.clone(), root.clone()
        for _ in range(passes):
            d6, dr = net.net(x6, xr, known, target, 0, mask, None, z)
            x6[bb, frames] = torch.where(keep[..., :-1, None], rot6d[bb, frames],
                                         base6d[bb, frames] + d6[bb, rows])
            xr[bb, frames] = torch.where(keep[..., -1:], root[bb, frames],
                                         base_root[bb, frames] + dr[bb, rows])
        return x6, xr, None  # no encodings for the smoothing to read: it encodes its own
    return generate


@contextmanager
def generating(net, generate):
    """`net` (an eager Inbetween) with `generate` in place of its own, inside the block."""
    net.generate = generate
    try:
        yield net
    finally:
        net.__dict__.pop("generate", None)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default=str(DEFAULT_MODEL))
    p.add_argument("--windows", type=int, default=16)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    _, eager, _, _ = bench.load(a.model, 1)
    motion = load_motion()
    test = set(split_names(motion.names)["test"])
    clips = [i for i, n in enumerate(motion.names) if n in test]
    rng, sk = np.random.default_rng(a.seed), skeleton()
    for name, (n, keys) in SETTINGS.items():
        win = window_starts(motion, n, n)
        win = win[np.isin(win[:, 0], clips)]
        q, r = gather_windows(motion, win[rng.choice(len(win), a.windows, replace=False)], n)
        aa = torch.from_numpy(rot.quat_to_aa(q).astype(np.float32))
        root = torch.from_numpy(r.astype(np.float32))
        known = torch.zeros(a.windows, n, dtype=torch.bool)
        known[:, keys] = True

        def joints():
            with torch.no_grad():
                out = eager.fill(aa, root, known, "pipeline", 8, False)
            return forward_kinematics(rot.aa_to_quat(out[0].numpy()), out[1].numpy(), sk)[1]

        ref = joints()
        far = []
        for k in PASSES:
            with generating(eager, fixed_point(eager, k)):
                far.append(np.linalg.norm(joints() - ref, axis=-1).max() * 1e3)
        print(f"{name}: " + ", ".join(f"{k} passes {d:.2f} mm" for k, d in zip(PASSES, far)))
        enough = next((k for k, d in zip(PASSES, far) if d < 1.0), PASSES[-1])
        one = (aa[:1], root[:1], known[:1], "pipeline", 8, False)  # a lone window: latency
        with torch.no_grad():
            steps = statistics.median(bench.timed(lambda: eager.fill(*one), 10, 2))
            with generating(eager, fixed_point(eager, enough)):
                passes = statistics.median(bench.timed(lambda: eager.fill(*one), 10, 2))
        print(f"  one window, eager, median: step by step {1e3 * steps:.1f} ms, "
              f"{enough} passes (under 1 mm) {1e3 * passes:.1f} ms")


if __name__ == "__main__":
    main()
