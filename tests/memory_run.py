"""The memory run for docs/MODEL.md: what the training data costs in memory, per hour of motion.

    .venv/bin/python tests/memory_run.py [--data DIR_OR_ZIP ...] [--batches 500]

Loads the library as the trainer does (the cache, then the train and val subsets), draws
training batches of 64 windows as it does, and prints the growth of this process's private
memory (RssAnon) and of its mapped cache pages (RssFile: the kernel's page cache, shared and
given back under pressure) over the load, per hour of motion at 30 fps.
"""
import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from model.train import data  # noqa: E402
from model.train.config import TrainConfig  # noqa: E402
from model.train.tasks import sample_batch, sample_task  # noqa: E402


def rss():
    """(RssAnon, RssFile) of this process in MiB."""
    fields = dict(line.split(":") for line in Path("/proc/self/status").read_text().splitlines())
    return tuple(int(fields[k].split()[0]) / 1024 for k in ("RssAnon", "RssFile"))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", action="append")
    p.add_argument("--batches", type=int, default=500)
    args = p.parse_args()
    before = rss()
    motion = data.load_motion(args.data or data.DEFAULT_DATA)
    split = data.split_names(motion.names)
    train, val = motion.subset(split["train"]), motion.subset(split["val"])
    loaded = rss()
    tc, rng = TrainConfig(), np.random.default_rng(0)
    lengths = np.diff(train.starts)
    for _ in range(args.batches):
        sample_batch(rng, train, lengths, len(sample_task(rng, tc, 96)), tc.batch, motion.skeleton)
    drawn = rss()
    hours = len(motion.quats) / data.FPS / 3600
    print(f"{len(motion.names)} clips, {len(motion.quats)} frames, {hours:.2f} h of motion")
    for what, (anon, file) in (("loaded", loaded), (f"after {args.batches} batches", drawn)):
        a, f = anon - before[0], file - before[1]
        print(f"{what}: private +{a:.1f} MiB ({a / hours:.1f} MiB/h), "
              f"mapped cache +{f:.1f} MiB ({f / hours:.1f} MiB/h)")


if __name__ == "__main__":
    main()
