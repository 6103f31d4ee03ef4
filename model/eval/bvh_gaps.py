"""Where the batch command's fills of one BVH clip miss it: keys every K frames, each method's
fill scored against the file under the project's own BVH reader and forward kinematics, in the
file's units, over the generated frames: in all, for the hips and relative to them, per joint and
per gap. A rig outside the training data (tests/fixtures/cmu) has no canonical ground truth to
score in metres, so this is how docs/MODEL.md diagnoses CMU's slow walk.

    python -m model.eval.bvh_gaps tests/fixtures/cmu/131_02.bvh --key-every 60 [--model OTHER.pt]
"""
import argparse
import contextlib
import io
import tempfile
from pathlib import Path

import numpy as np

from sar_addon import batch
from sar_addon.core.bvh import read_bvh
from sar_addon.core.skeleton import Skeleton, forward_kinematics

# label -> the batch command's options: its methods, and SAR without Foot Lock (on by default)
METHODS = {"sar": ["--method", "sar"], "sar, no foot lock": ["--method", "sar", "--no-foot-lock"],
           "bezier": ["--method", "bezier"], "slerp": ["--method", "slerp"]}
# --by-part: SAR without Foot Lock but with one part as Blender interpolates it (strength 0), to
# show which part's fill wins or loses against Bezier
PARTS = ("root", "spine", "arms", "legs")


def positions(bvh):
    """Joint positions (F, J, 3) of a parsed BVH, in the file's units."""
    skeleton = Skeleton.from_bvh(bvh, scale=1.0)
    return forward_kinematics(bvh.rotations, bvh.positions[:, skeleton.root], skeleton)[1]


def kept_and_filled(frames, every):
    """File frames kept as keys (0, K, 2K, ...) and those filled between the first and last."""
    keep = np.arange(0, frames, every)
    return keep, np.setdiff1d(np.arange(keep[0], keep[-1] + 1), keep)


def at_gaps(bvh, every):
    """Joint positions (n, J, 3) on the filled frames alone."""
    return positions(bvh)[kept_and_filled(len(bvh.values), every)[1]]


def errors(source, filled, every):
    """Per filled frame and joint (n, J), the distance between a fill's joints and the source's."""
    return np.linalg.norm(at_gaps(filled, every) - at_gaps(source, every), axis=-1)


def fill(path, every, options, out):
    """Run the batch command on `path` into `out`; its output BVH, parsed."""
    with contextlib.redirect_stdout(io.StringIO()):
        code = batch.main([str(path), "--key-every", str(every), "--output", str(out),
                           "--overwrite", *options])
    if code:
        raise SystemExit(f"bvh_gaps: the batch command failed on {path} with {options}")
    return read_bvh(out)


def report(path, every, methods=METHODS):
    """Markdown tables of each method's errors on the clip at `path`."""
    source = read_bvh(path)
    keep, gaps = kept_and_filled(len(source.values), every)
    truth = at_gaps(source, every)
    err, local = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for i, (label, options) in enumerate(methods.items()):
            mine = at_gaps(fill(path, every, options, Path(tmp) / f"{i}.bvh"), every)
            err[label] = np.linalg.norm(mine - truth, axis=-1)
            local[label] = np.linalg.norm((mine - mine[:, :1]) - (truth - truth[:, :1]),
                                          axis=-1).mean()
    labels = list(methods)
    lines = [f"`{Path(path).name}`, a key every {every} frames ({len(keep)} keys, {len(gaps)} "
             f"filled frames); distances in the file's units", "",
             "| method | MPJPE | hips | relative to the hips |", "|---|---|---|---|"]
    lines += [f"| {m} | {err[m].mean():.4f} | {err[m][:, 0].mean():.4f} | {local[m]:.4f} |"
              for m in labels]
    lines += ["", "| joint | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    lines += [f"| {name} | " + " | ".join(f"{err[m][:, j].mean():.3f}" for m in labels) + " |"
              for j, name in enumerate(source.names)]
    gap = np.searchsorted(keep, gaps) - 1  # the key before each filled frame
    lines += ["", "| gap (frames) | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    lines += [f"| {keep[g]}-{keep[g + 1]} | " + " | ".join(
        f"{err[m][gap == g].mean():.3f}" for m in labels) + " |" for g in range(len(keep) - 1)]
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("bvh")
    p.add_argument("--key-every", type=int, default=60)
    p.add_argument("--by-part", action="store_true",
                   help="add SAR without Foot Lock with each of " + ", ".join(PARTS)
                        + " interpolated by Blender instead (--strength PART=0)")
    p.add_argument("--model", action="append", default=[], metavar="FILE.pt",
                   help="add SAR with and without Foot Lock from this model file too (repeatable)")
    args = p.parse_args(argv)
    methods = dict(METHODS)
    for f in args.model:
        methods[f"sar, {Path(f).name}"] = ["--method", "sar", "--model", f]
        methods[f"sar, no foot lock, {Path(f).name}"] = ["--method", "sar", "--no-foot-lock",
                                                         "--model", f]
    if args.by_part:
        methods.update({f"sar, no foot lock, {part} as Bezier": [
            "--method", "sar", "--no-foot-lock", "--strength", f"{part}=0"] for part in PARTS})
    print(report(args.bvh, args.key_every, methods))


if __name__ == "__main__":
    main()
