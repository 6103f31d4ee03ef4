"""The pilot's curves: validation MPJPE per library against training hours, one line a network size.

`python -m model.tools.scaling RUN [RUN ...] --out docs/scaling.png` reads each run's log.jsonl
(under SAR_RUNS) and its checkpoint's parameter count, plots each library's curve, and prints, per
run, the last validation and a fit err(h) = a + b h^-c of the first library's curve (scipy-free:
c on a grid, a and b by least squares), extrapolated to --hours.
"""
import argparse
import json
from pathlib import Path

import numpy as np
import torch

from model.train.trainer import RUNS


def curve(run):
    """(hours, {library: errors}) of a run's validations."""
    log = [json.loads(x) for x in (RUNS / run / "log.jsonl").read_text().splitlines()]
    vals = [r for r in log if "val_mpjpe" in r]
    libs = sorted({k.split("/", 1)[1] for r in vals for k in r if k.startswith("val_mpjpe/")})
    return (np.array([r["elapsed"] / 3600 for r in vals]),
            {lib: np.array([r[f"val_mpjpe/{lib}"] for r in vals]) for lib in libs})


def fit(h, e):
    """a, b, c of e = a + b h^-c, least squares over c in (0, 2]."""
    best = None
    for c in np.linspace(0.05, 2.0, 40):
        x = np.stack([np.ones_like(h), h ** -c], 1)
        (a, b), *_ = np.linalg.lstsq(x, e, rcond=None)
        loss = ((x @ [a, b] - e) ** 2).sum()
        if best is None or loss < best[0]:
            best = (loss, a, b, c)
    return best[1:]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--out", default="docs/scaling.png")
    p.add_argument("--hours", type=float, default=27.0,
                   help="training hours of one pilot process to extrapolate to")
    p.add_argument("--skip", type=int, default=2, help="early validations left out of the fit")
    a = p.parse_args(argv)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    curves = {r: curve(r) for r in a.runs}
    libs = sorted({lib for _, c in curves.values() for lib in c})
    fig, axes = plt.subplots(1, len(libs), figsize=(4.5 * len(libs), 3.6), squeeze=False)
    for run, (h, c) in curves.items():
        state = torch.load(RUNS / run / "ckpt.pt", map_location="cpu", weights_only=False)
        size = sum(v.numel() for v in state["model"].values()) / 1e6
        label = f"{size:.1f} M ({run})"
        for ax, lib in zip(axes[0], libs):
            ax.plot(h, c[lib], marker=".", label=label)
        first = c[libs[0]] if libs[0] in c else next(iter(c.values()))
        line = f"{run}: {size:.2f} M, {state['step']} steps in {h[-1]:.2f} h; last " + ", ".join(
            f"{lib} {c[lib][-1]:.4f}" for lib in c)
        if len(h) > a.skip + 2:
            fa, fb, fc = fit(h[a.skip:], first[a.skip:])
            line += (f"; fit {fa:.4f} + {fb:.4f} h^-{fc:.2f}: {fa + fb * a.hours ** -fc:.4f} at "
                     f"{a.hours:g} h")
        print(line)
    for ax, lib in zip(axes[0], libs):
        ax.set_title(f"validation, {lib}")
        ax.set_xlabel("training hours (one pilot process)")
        ax.set_ylabel("MPJPE (m), two keys, 29-frame gap")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(a.out, dpi=110)
    print(f"-> {a.out}")


if __name__ == "__main__":
    main()
