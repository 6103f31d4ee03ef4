"""Distributed training: 2 CPU processes under torchrun train the weights of one process with
the same global batch, write alone from rank 0, and resume exactly on any number of processes."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from model.net.network import SARConfig
from model.train import data, distributed
from model.net.build import make_model
from model.train import trainer as T
from test_train import TINY, clips  # noqa: F401  (the fixture: tiny clips, isolated cache and runs)

ROOT = Path(__file__).resolve().parents[1]
# Largest weight difference allowed between 2 processes and 1 (measured: 1.1e-7 here after 4
# steps, which move the weights by 3e-3; 1.9e-7 after 6).
# DDP adds the two halves' gradients where one process sums the whole batch: the same terms in
# another order, so the weights agree to float32 rounding, not bit for bit.
TOL = 1e-5
STEPS = ["--steps", "4", "--tf-fraction", "0.5", "--smooth-every", "1"]  # steps 2, 3: generation + smoothing
HALF = ["--steps", "2", "--tf-fraction", "1.0"]  # its steps 0, 1 are STEPS' (warm-up LR, no smoothing)


def torchrun(folder, run, *extra):
    """2 processes through the launcher (`python -m model.train --nproc 2`, as build.py runs it)."""
    cmd = [sys.executable, "-m", "model.train", "--nproc", "2", "--data", str(folder),
           "--cache", str(data.CACHE_DIR), "--name", str(run), *TINY, *extra]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout


def single(folder, run, *extra):
    T.main(["--data", str(folder), "--name", str(run), *TINY, *extra])


def result(run):
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    return torch.load(run / "ckpt.pt", weights_only=False), log


def gap(a, b):
    return max((a[k] - b[k]).abs().max().item() for k in a if a[k].numel())


def test_two_processes_train_one_process_weights_and_resume_exactly(clips):
    runs = T.RUNS
    single(clips, runs / "one", *STEPS)
    one, one_log = result(runs / "one")
    out = torchrun(clips, runs / "two", *STEPS)
    two, two_log = result(runs / "two")
    assert out.count("2 processes of 2 windows on cpu") == 1 and out.count("done: 4 steps") == 1
    assert sorted(p.name for p in (runs / "two").iterdir()) == ["ckpt.pt", "log.jsonl"]
    assert [r["step"] for r in two_log] == list(range(4))  # rank 0's lines only
    assert "smooth" in two_log[-1] and "val_mpjpe" in two_log[-1]
    for a, b in zip(one_log, two_log):  # each line: the mean of the two halves' losses
        assert a["n"] == b["n"] and abs(a["tf"] - b["tf"]) < 1e-6 * a["tf"]

    torch.manual_seed(0)
    untrained = make_model(SARConfig(**one["config"]["net"]), data.load_motion(clips).skeleton)
    assert gap(one["model"], untrained.state_dict()) > 100 * TOL  # the steps did move the weights
    assert gap(two["model"], one["model"]) < TOL
    assert two["step"] == 4 and two["rng"] == one["rng"] and two["config"] == one["config"]

    torchrun(clips, runs / "half", *HALF)
    shutil.copytree(runs / "half", runs / "half-on-one")
    out = torchrun(clips, runs / "half", *STEPS)
    assert "resuming with steps 2 -> 4, tf_fraction 1.0 -> 0.5" in out and "resumed" in out
    resumed, log = result(runs / "half")
    assert [r["step"] for r in log] == list(range(4)) and resumed["config"] == two["config"]
    for k, v in two["model"].items():
        assert torch.equal(v, resumed["model"][k]), k  # 2 processes, interrupted or not: bit for bit

    single(clips, runs / "half-on-one", *STEPS)  # 2 processes' checkpoint, 1 process goes on
    on_one, _ = result(runs / "half-on-one")
    assert on_one["step"] == 4 and gap(on_one["model"], two["model"]) < TOL


def test_the_launcher_hands_torchrun_the_processes_and_the_rendezvous(monkeypatch):
    calls = []
    monkeypatch.setattr(distributed.subprocess, "call", lambda cmd, cwd: calls.append(cmd) or 0)
    assert T.main(["--nproc", "8", "--nnodes", "2", "--rdzv-endpoint", "node0:29400", "--rdzv-id",
                   "big", "--name", "big", "--device", "cuda"]) == 0
    assert T.main(["--steps", "3", "--nproc", "2"]) == 0
    assert [c[1:] for c in calls] == [
        ["-m", "torch.distributed.run", "--nproc-per-node", "8", "--nnodes", "2", "--rdzv-backend",
         "c10d", "--rdzv-endpoint", "node0:29400", "--rdzv-id", "big", "-m", "model.train.trainer",
         "--name", "big", "--device", "cuda"],
        ["-m", "torch.distributed.run", "--nproc-per-node", "2", "--standalone", "-m",
         "model.train.trainer", "--steps", "3"]]
    with pytest.raises(SystemExit, match="--nnodes 2 needs --rdzv-endpoint HOST:PORT"):
        T.main(["--nproc", "2", "--nnodes", "2"])
    with pytest.raises(SystemExit, match="--nproc 0: give one process or more"):
        T.main(["--nproc", "0"])
    with pytest.raises(SystemExit, match="--nnodes and --rdzv-endpoint go with --nproc N"):
        T.main(["--rdzv-endpoint", "node0:29400"])


def test_bad_worlds_are_refused_in_one_line():
    assert distributed.World(1, 2).part(64) == slice(32, 64)
    with pytest.raises(SystemExit, match="--batch 63 does not split over 2 processes; use a multiple of 2"):
        distributed.World(0, 2).part(63)
    if not torch.cuda.is_available():
        with pytest.raises(SystemExit, match="--device cuda, but torch .* sees no CUDA GPU"):
            distributed.init("cuda")
    with pytest.raises(SystemExit, match="unknown --device 'tpu'; use cpu or cuda"):
        distributed.init("tpu")
