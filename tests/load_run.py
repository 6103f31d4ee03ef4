"""Load run for docs/RELIABILITY.md (not a test: no test_ prefix, pytest never collects it).

    OMP_NUM_THREADS=1 .venv/bin/python tests/load_run.py [--frames 30000] [--key-every 30]

Writes a synthetic clip of FRAMES frames on the Bandai skeleton, then runs the batch command on it
once per method, each in its own process, and prints the wall time and peak memory (the child's
maximum resident set) of each run as a Markdown table.
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]


def measure(cmd):
    """(seconds, peak resident MB, return code, stderr) of one child process."""
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    seconds = time.perf_counter() - start
    err = proc.stderr.read()
    return seconds, usage.ru_maxrss / 1024, os.waitstatus_to_exitcode(status), err


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--frames", type=int, default=30_000)
    p.add_argument("--key-every", type=int, default=30)
    p.add_argument("--methods", default="sar,slerp,bezier")
    args = p.parse_args()
    from addon_clip import synthetic_bvh
    with tempfile.TemporaryDirectory() as tmp:
        clip = Path(tmp) / "long.bvh"
        synthetic_bvh(clip, n_frames=args.frames)
        print(f"{args.frames}-frame clip, keys every {args.key_every} frames, "
              f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}\n")
        print("| method | time (s) | peak memory (MB) |\n|---|---|---|")
        for method in args.methods.split(","):
            out = Path(tmp) / f"{method}.bvh"
            seconds, mb, rc, err = measure([sys.executable, "-m", "sar_addon.batch", str(clip),
                                            "--key-every", str(args.key_every), "--method", method,
                                            "--output", str(out)])
            if rc:
                sys.exit(f"{method} failed (exit {rc}): {err.strip()}")
            print(f"| {method} | {seconds:.1f} | {mb:.0f} |", flush=True)


if __name__ == "__main__":
    main()
