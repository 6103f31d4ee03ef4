"""Export a trained run to one TorchScript file: the contract between model/ and sar_addon/.

`python3 build.py export [--run sar] [--out sar_addon/sar_model.pt]` scripts `Inbetween` with the
run's weights, checks scripted against eager outputs, and saves it; `--file MODEL.pt` instead
re-exports a file's own weights with the current code. The BERT-like baseline is
exported the same way (`--run bert --out model/checkpoints/bert.pt`) for `build.py eval`.
"""
import argparse
import warnings
from pathlib import Path

import numpy as np
import torch

from model.train.data import gather_windows, load_motion
from model.net.inbetween import config_of, load_weights
from model.net.network import SARConfig
from model.net.rotations import quat_to_aa
from model.net.build import make_model
from model.train.trainer import RUNS
from sar_addon.core.models import DEFAULT_MODEL, GRAPHS, load_torchscript

VERSION = "0.1.0"


def load_run(run: Path, skeleton):
    state = torch.load(run / "ckpt.pt", weights_only=False, map_location="cpu")
    model = make_model(SARConfig(**state["config"]["net"]), skeleton)
    model.load_state_dict(state["model"])
    model.version = f"{VERSION}+{run.name}.{state['step']}"
    return model.eval(), state


def load_file(path, skeleton):
    """An eager Inbetween with an exported file's weights, network config and version."""
    old = load_torchscript(path)
    model = make_model(config_of(old), skeleton)
    load_weights(model, old.state_dict())
    model.version = str(old.version)
    return model.eval()


def script(model):
    """torch.jit.script without its deprecation notice (a DeprecationWarning or a FutureWarning,
    by torch version); TorchScript is still the add-on's format."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"`torch\.jit\.script` is deprecated")
        return torch.jit.script(model)


def parity(model, scripted, motion, kinds):
    """Largest difference between eager and scripted fills on a few real windows, on one
    thread: on several, a sum's order can vary from call to call, and a fill's autoregressive
    steps carry that rounding on (1.2e-4 seen once), which is no fault of the scripting."""
    windows = np.array([[0, 0], [1, 5], [2, 10]])
    q, r = gather_windows(motion, windows, 40)
    aa, root = quat_to_aa(torch.from_numpy(q)).float(), torch.from_numpy(r)
    known = torch.zeros(3, 40, dtype=torch.bool)
    known[:, [0, 17, 39]] = True
    worst, threads = 0.0, torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for kind in kinds:
            a = model.fill(aa, root, known, kind)
            b = scripted.fill(aa, root, known, kind)
            worst = max(worst, (a[0] - b[0]).abs().max().item(), (a[1] - b[1]).abs().max().item())
    finally:
        torch.set_num_threads(threads)
    return worst


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", default="sar", help="run folder under runs/")
    p.add_argument("--file", metavar="MODEL.pt",
                   help="re-export an exported model's weights and version with this code (its "
                        "interface: a file from before per-joint keys gains them); not with --run")
    p.add_argument("--out", default=str(DEFAULT_MODEL))
    args = p.parse_args(argv)
    motion = load_motion()
    if args.file:
        model, kinds = load_file(args.file, motion.skeleton), list(GRAPHS) + ["smoothing", "parallel"]
    else:
        model, state = load_run(RUNS / args.run, motion.skeleton)
        kinds = ["parallel"] if state["config"]["train"]["mode"] == "parallel" else \
            list(GRAPHS) + ["smoothing"]
    scripted = script(model)
    diff = parity(model, scripted, motion, kinds)
    if diff > 1e-5:
        raise SystemExit(f"export: scripted and eager outputs differ by {diff:.2e} (> 1e-5)")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    scripted.save(str(out))
    print(f"export: {model.version} -> {out} ({out.stat().st_size / 2**20:.1f} MiB), "
          f"scripted vs eager max diff {diff:.1e}")


if __name__ == "__main__":
    main()
