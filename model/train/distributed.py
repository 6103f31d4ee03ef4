"""Data-parallel training with torch's own DistributedDataParallel, started by torchrun.

Every process draws the single-process run's global batch from the same seeded stream and keeps
its own slice of it (`World.part`), so N processes train on exactly the batches, the batch size
and the learning-rate schedule of one. Every task shares one known-frame set, so each slice's
masked means weigh their frames alike and DDP's average of the slices' gradients is the
global batch's gradient. Rank 0 alone reads and writes the run folder; the others are handed the
state it read, so a run resumes on any number of processes and the run folder need not be shared
between machines.
"""
import argparse
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel


@dataclass
class World:
    rank: int = 0
    size: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def main(self) -> bool:
        """The process that validates, logs and writes checkpoints."""
        return self.rank == 0

    def part(self, batch: int) -> slice:
        """This process's rows of a global batch of `batch`."""
        if batch % self.size:  # said once, by rank 0; torchrun then reports every rank's exit
            raise SystemExit(f"train: --batch {batch} does not split over {self.size} processes; "
                             f"use a multiple of {self.size}" if self.main else 1)
        n = batch // self.size
        return slice(self.rank * n, (self.rank + 1) * n)

    def wrap(self, module: torch.nn.Module) -> torch.nn.Module:
        """`module` with its gradients averaged over the processes (itself when alone)."""
        if self.size == 1:
            return module
        ids = [self.device.index] if self.device.type == "cuda" else None
        # the model's buffers (parents, offsets) never change: no need to send them every step
        return DistributedDataParallel(module, device_ids=ids, forward_sync_buffers=False)

    def mean(self, values: list) -> list:
        """The processes' mean of each float in `values` (for the log)."""
        if self.size == 1:
            return values
        t = torch.tensor(values, dtype=torch.float64, device=self.device)
        dist.all_reduce(t)
        return (t / self.size).tolist()

    def from_main(self, obj):
        """Rank 0's `obj` in every process (e.g. the checkpoint only rank 0 read)."""
        if self.size == 1:
            return obj
        box = [obj]
        dist.broadcast_object_list(box, src=0, device=self.device)
        return box[0]

    def close(self):
        """Leave together: rank 0 validates and writes the last checkpoint after the others are
        done, and a rank that tore gloo down meanwhile was seen to abort under load."""
        if self.size > 1:
            dist.barrier()
            dist.destroy_process_group()


def init(device: str = "cpu") -> World:
    """The world of this process: torchrun's (RANK, WORLD_SIZE, LOCAL_RANK in the environment;
    gloo on CPU, NCCL on GPUs, one GPU per process) or this process alone."""
    size, rank = int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("RANK", 0))
    local, local_size = int(os.environ.get("LOCAL_RANK", 0)), int(os.environ.get("LOCAL_WORLD_SIZE", 1))
    if device == "cuda":
        if not torch.cuda.is_available():
            raise SystemExit(f"train: --device cuda, but torch {torch.__version__} sees no CUDA GPU; "
                             f"leave out --device or install a CUDA build of torch")
        if local_size > torch.cuda.device_count():
            raise SystemExit(f"train: {local_size} processes on this machine need as many GPUs, "
                             f"found {torch.cuda.device_count()}; lower --nproc")
        dev = torch.device("cuda", local)
        torch.cuda.set_device(dev)
    elif device == "cpu":
        dev = torch.device("cpu")
    else:
        raise SystemExit(f"train: unknown --device {device!r}; use cpu or cuda")
    if size > 1:
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo")
    return World(rank, size, dev)


def add_launch_options(p):
    """torchrun's options as `build.py train` takes them (its --help lists them)."""
    g = p.add_argument_group("distributed (torchrun)")
    g.add_argument("--nproc", type=int, default=None,
                   help="processes on this machine (one per GPU with --device cuda); the global "
                        "--batch is split between all of them")
    g.add_argument("--nnodes", default=None, help="machines taking part (with --rdzv-endpoint)")
    g.add_argument("--rdzv-endpoint", default=None,
                   help="HOST:PORT of a machine every one of them reaches (the rendezvous)")
    g.add_argument("--rdzv-id", default="sar", help="a job name shared by the machines of one run")


def launch_options(argv):
    """(launch options, the rest of argv)."""
    p = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    add_launch_options(p)
    return p.parse_known_args(argv)


def torchrun(opts, argv) -> int:
    """Run the trainer with `argv` in opts.nproc processes per machine under torchrun."""
    if opts.nproc is None:
        raise SystemExit("train: --nnodes and --rdzv-endpoint go with --nproc N, the processes "
                         "on each machine")
    if opts.nproc < 1:
        raise SystemExit(f"train: --nproc {opts.nproc}: give one process or more")
    if opts.rdzv_endpoint:
        rdzv = ["--nnodes", opts.nnodes or "1", "--rdzv-backend", "c10d",
                "--rdzv-endpoint", opts.rdzv_endpoint, "--rdzv-id", opts.rdzv_id]
    elif opts.nnodes not in (None, "1"):
        raise SystemExit(f"train: --nnodes {opts.nnodes} needs --rdzv-endpoint HOST:PORT, a "
                         f"machine that all of them reach")
    else:
        rdzv = ["--standalone"]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", str(opts.nproc),
           *rdzv, "-m", "model.train.trainer", *argv]
    return subprocess.call(cmd, cwd=Path(__file__).resolve().parents[2])
