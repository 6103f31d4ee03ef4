"""Steps per hour of training variants, the same draws for each (docs/MODEL.md, "Steps per hour").

`python -m model.tools.throughput --out FILE [--steps 16]` trains each variant of VARIANTS for a
few steps of the campaign's recipe, in a scratch run folder: the first half teacher forcing alone,
the second with generation and smoothing too, and reports each half's mean seconds a step (the
first two steps of each half left out: warm-up and compilation). `--latency` instead times the
add-on's fill of one 30-frame gap end to end (model.tools.bench.fill_times, Foot Lock on) with an
untrained network of each size: what the campaign's size costs an animator. Time it on a quiet
machine.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from model.net.network import SARConfig

ROOT = Path(__file__).resolve().parents[2]
SIZES = {"2.0M": [], "4.4M": ["--net-joint-dim", "20", "--net-spatial-layers", "3",
                              "--net-width", "256", "--net-layers", "5", "--net-heads", "8"],
         "8.0M": ["--net-joint-dim", "24", "--net-spatial-layers", "4",
                  "--net-width", "320", "--net-layers", "6", "--net-heads", "8"]}
SMALL = ["--net-joint-dim", "16", "--net-spatial-layers", "2", "--net-width", "192",
         "--net-layers", "4", "--net-heads", "6"]  # today's size, in the campaign's recipe
# (size, processes, threads each, extra options). One thread a process is robust to other work on
# the machine (two OpenMP threads on one free core spin against each other); processes against
# threads wants a quiet machine: --only 2x1, --only 1x2
VARIANTS = [("2.0M", 1, 1, ["--precision", "fp32"]), ("2.0M", 1, 1, ["--precision", "bf16"]),
            ("2.0M", 1, 1, ["--precision", "fp32", "--compile", "1"]),
            ("2.0M", 1, 1, ["--precision", "fp32", "--smooth-batch", "32"]),
            ("4.4M", 1, 1, ["--precision", "fp32"]), ("8.0M", 1, 1, ["--precision", "fp32"]),
            ("2.0M", 1, 2, ["--precision", "fp32"]), ("2.0M", 2, 1, ["--precision", "fp32"])]


def name_of(size, procs, threads, extra):
    words = {"--compile": "compiled", "--smooth-batch": "smoothing on"}
    return " ".join([size, f"{procs}x{threads}", *(
        f"{words[k]} {v}".replace("compiled 1", "compiled") if k in words else v
        for k, v in zip(extra[::2], extra[1::2]))])

def measure(size, procs, threads, extra, steps):
    """(teacher forcing s/step, with generation and smoothing s/step) of one variant."""
    with tempfile.TemporaryDirectory() as runs:
        cmd = [sys.executable, "-m", "model.train", "--config", "campaign", "--name", "t",
               "--steps", str(steps), "--tf-fraction", "0.5", "--smooth-every", "1",
               "--val-every", "100000", "--val-windows", "8", "--threads", str(threads),
               *(SMALL if size == "2.0M" else SIZES[size]), *extra]
        if procs > 1:
            cmd += ["--nproc", str(procs)]
        subprocess.run(cmd, cwd=ROOT, check=True, env={**os.environ, "SAR_RUNS": runs},
                       stdout=subprocess.DEVNULL)
        log = [json.loads(x) for x in (Path(runs) / "t" / "log.jsonl").read_text().splitlines()]
    times = [b["elapsed"] - a["elapsed"] for a, b in zip(log, log[1:])]  # times[i]: step i + 1
    half = steps // 2
    tf, gen = times[2:half - 1], times[half + 1:]  # each half without its first two steps
    return sum(tf) / len(tf), sum(gen) / len(gen)


def latency(reps=7):
    """{size: (end to end, model stage) median seconds} of one 30-frame gap's fill."""
    import statistics
    from model.tools import bench
    from sar_addon.core.models import load_model
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for size, flags in SIZES.items():
            net = dict(zip((f[len("--net-"):].replace("-", "_") for f in (flags or SMALL)[::2]),
                           map(int, (flags or SMALL)[1::2])))
            path = bench.untrained_file(Path(tmp) / f"{size}.pt", SARConfig(base="spline", **net))
            model = load_model(path)
            times = [bench.fill_times(model, bench.GAP) for _ in range(reps + 2)][2:]
            out[size] = tuple(statistics.median(t[k] for t in times) for k in ("total", "model"))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", help="JSON lines, one a variant, appended")
    p.add_argument("--latency", action="store_true", help="one gap's fill time at each size instead")
    p.add_argument("--steps", type=int, default=16)
    p.add_argument("--only", default=None, help="variants whose name contains this")
    p.add_argument("--skip", action="append", default=[], help="not this variant (its whole name)")
    a = p.parse_args(argv)
    if a.latency:
        for size, (total, model) in latency().items():
            print(f"{size}: one 30-frame gap {1e3 * total:.1f} ms end to end, model {1e3 * model:.1f} ms")
        return
    if not a.out:
        p.error("--out FILE, or --latency")
    for size, procs, threads, extra in VARIANTS:
        name = name_of(size, procs, threads, extra)
        if a.only and a.only not in name or name in a.skip:
            continue
        tf, gen = measure(size, procs, threads, extra, a.steps)
        rec = {"variant": name, "tf_s": round(tf, 3), "gen_s": round(gen, 3),
               "steps_per_hour": round(3600 / ((tf + gen) / 2))}
        print(json.dumps(rec), flush=True)
        with open(a.out, "a") as f:
            f.write(json.dumps(rec) + "\n")


if __name__ == "__main__":
    main()
