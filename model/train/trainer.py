"""Training (paper section 3.3): `python3 build.py train --config RECIPE --name RUN`.

A run lives in SAR_RUNS/RUN (runs/ by default): log.jsonl, and ckpt.pt with the weights, the
optimiser, the draws and the recipe, so that the same command resumes it. `--budget 150m` stops
at a checkpoint before that much time has passed, for a run that spans sessions. `--nproc N`
trains in N processes under torchrun (distributed.py), `--device cuda` on GPUs.
"""
import argparse
import json
import math
import os
import sys
import time
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np
import torch

from model.net import graph as G
from model.net.build import make_model
from model.net.inbetween import PER_JOINT_WEIGHTS, config_of, load_weights
from model.net.network import SARConfig
from model.net.rotations import quat_to_matrix
from model.train import distributed
from model.train.config import TrainConfig, check, parse_budget, read_recipe
from model.train.data import (DATA_HELP, gather_windows, library_shares, load_motion,
                              parse_sources, split_names)
from model.train.objective import Objective, fk, predicted_by
from model.train.tasks import (extreme_keys, joint_parts, long_task, sample_batch, sample_parts,
                               sample_task)
from sar_addon.core import models

ROOT = Path(__file__).resolve().parents[2]
# runs/ by default; SAR_RUNS puts them elsewhere, e.g. outside a work tree that is laid anew
RUNS = Path(os.environ.get("SAR_RUNS", ROOT / "runs"))
# the net fields that a fine-tune (init) takes from its recipe: they leave the weights' shapes
# alone; the others come from the weights it starts from
FINE_TUNE_NET = ("base", "dropout")


def lr_at(step, tc):
    if step < tc.warmup:
        return tc.lr * (step + 1) / tc.warmup
    return tc.lr * 0.5 * (1 + math.cos(math.pi * (step - tc.warmup) / max(1, tc.steps - tc.warmup)))


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", metavar="RECIPE", default=None,
                   help="recipe: a TOML file or a name under model/train/configs/ (default: "
                        "TrainConfig's and SARConfig's defaults); ignored when resuming")
    p.add_argument("--name", default=None, help="run folder under SAR_RUNS (default: the mode)")
    for f in fields(TrainConfig):  # given ones override the recipe's, and a checkpoint's
        if f.type in (int, float, str, bool):  # graph_shares is the recipe's alone
            p.add_argument(f"--{f.name.replace('_', '-')}", default=None,
                           type=(lambda v: v.lower() in ("1", "true", "yes")) if f.type is bool
                           else f.type)
    for f in fields(SARConfig):
        p.add_argument(f"--net-{f.name.replace('_', '-')}", type=f.type, default=None)
    p.add_argument("--data", action="append", metavar="DIR_OR_ZIP[@W]", help=DATA_HELP)
    p.add_argument("--cache", default=None, help="folder of the array cache (default cache/)")
    p.add_argument("--device", default="cpu", help="cpu, or cuda: one GPU per process")
    p.add_argument("--init", metavar="RUN|MODEL.pt", default=None,
                   help="start a new run from RUN's weights and network config (but its recipe's "
                        + " and ".join(FINE_TUNE_NET) + "), or from an exported model file's "
                        "(a fine-tune: fresh optimiser and schedule); ignored when resuming")
    p.add_argument("--init-blocks", metavar="I,J,...", default=None,
                   help="with --init: keep only these temporal blocks of its weights, in this "
                        "order (a shallower network)")
    p.add_argument("--carry", default=None, metavar="DIR",
                   help="also keep a compact copy of each checkpoint in DIR (in the repository, "
                        "to commit), and resume from it where SAR_RUNS has no checkpoint")
    p.add_argument("--budget", default=None, metavar="TIME",
                   help="stop at a checkpoint before TIME (150m, 2.5h) has passed; the same "
                        "command resumes")
    distributed.add_launch_options(p)
    args = p.parse_args(argv)
    args.given = {f.name: getattr(args, f.name) for f in fields(TrainConfig)
                  if getattr(args, f.name, None) is not None}
    args.net = {f.name: getattr(args, f"net_{f.name}") for f in fields(SARConfig)
                if getattr(args, f"net_{f.name}") is not None}
    return args


def read_init(name):
    """What a fine-tune starts from: run NAME's checkpoint, or an exported model file (NAME ends
    in .pt), whose weights and version are all that is left of a run once its folder is gone (the
    shipped models'). A file's network config is read from its weights (config_of)."""
    if name.endswith(".pt"):
        if not Path(name).is_file():
            raise SystemExit(f"train: --init {name}: no such model file; give an exported .pt "
                             f"or a run under {RUNS}")
        scripted = models.load_torchscript(name)
        step = str(scripted.version).rpartition(".")[2]  # 0.1.0+sar-v12.800: run sar-v12, step 800
        return {"model": scripted.state_dict(), "step": int(step) if step.isdigit() else 0,
                "config": {"net": asdict(config_of(scripted))}, "elapsed": None}
    path = RUNS / name / "ckpt.pt"
    if not path.is_file():
        raise SystemExit(f"train: --init {name}: {path} does not exist; give a run under {RUNS} "
                         f"or an exported model file (.pt)")
    return read_checkpoint(path)


def keep_blocks(init, blocks):
    """`init` (read_init) with only the temporal blocks `blocks` (indices, in order) of its
    weights, renumbered from 0, and its config's layers to match: a shallower network that starts
    from a deeper one's weights (docs/MODEL.md, "Runs not shipped: v23 and v24")."""
    layers = init["config"]["net"]["layers"]
    if not blocks or len(set(blocks)) != len(blocks) or not all(0 <= b < layers for b in blocks):
        raise SystemExit(f"train: --init-blocks: give distinct temporal blocks of the --init "
                         f"weights, 0 to {layers - 1}")
    new = {b: i for i, b in enumerate(blocks)}
    state = {}
    for k, v in init["model"].items():
        if k.startswith("net.blocks."):
            b, rest = k[len("net.blocks."):].split(".", 1)
            if int(b) not in new:
                continue
            k = f"net.blocks.{new[int(b)]}.{rest}"
        state[k] = v
    return {**init, "model": state,
            "config": {**init["config"], "net": {**init["config"]["net"], "layers": len(blocks)}}}


def read_checkpoint(path):
    return torch.load(path, map_location="cpu", weights_only=False)


def write_carry(state, folder, name, log):
    """A compact copy of checkpoint `state` in the repository's `folder` (its optimiser moments in
    bf16, a third of the file), beside the run's log: committed at the end of a session, it is how
    a run goes on when the next session gets a new machine, whose SAR_RUNS is empty."""
    def small(x):
        return x.to(torch.bfloat16) if torch.is_tensor(x) and x.is_floating_point() and x.dim() else x
    optim = {**state["optim"], "state": {k: {n: small(v) for n, v in s.items()}
                                         for k, s in state["optim"]["state"].items()}}
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f".{name}.pt"
    torch.save({**state, "optim": optim}, tmp)
    tmp.replace(folder / f"{name}.pt")
    if log.exists():
        (folder / f"{name}.log.jsonl").write_bytes(log.read_bytes())


def read_carry(folder, name, run):
    """A run's state from its carried copy (write_carry), its log restored to `run`; None if
    there is none. The moments come back as fp32, rounded to bf16 once."""
    path = folder / f"{name}.pt"
    if not path.is_file():
        return None
    state = read_checkpoint(path)
    for s in state["optim"]["state"].values():
        for n, v in s.items():
            if torch.is_tensor(v) and v.dtype == torch.bfloat16:
                s[n] = v.float()
    run.mkdir(parents=True, exist_ok=True)
    log = folder / f"{name}.log.jsonl"
    if log.is_file():
        (run / "log.jsonl").write_bytes(log.read_bytes())
    return state


def recipe_of(args, state, say):
    """(TrainConfig, SARConfig, data, init) of a new run (its recipe, then the options given)
    or of a resumed one (its checkpoint's, then the options given, which the log names)."""
    if state is not None:
        saved = state["config"]
        train = {**asdict(TrainConfig()), **saved["train"]}
        changed = {k: (train[k], v) for k, v in args.given.items() if train[k] != v}
        if changed:
            say("resuming with " + ", ".join(f"{k} {a} -> {b}" for k, (a, b) in changed.items()),
                flush=True)
        return (TrainConfig(**{**train, **args.given}), SARConfig(**saved["net"]),
                saved.get("data") or args.data, None)
    recipe = read_recipe(args.config) if args.config else {"train": {}, "net": {}, "data": [],
                                                            "init": None}
    return (TrainConfig(**{**recipe["train"], **args.given}),
            SARConfig(**{**recipe["net"], **args.net}), args.data or recipe["data"] or None,
            args.init or recipe["init"])


def validation_windows(val, dev, count, seed=1234):
    """Fixed windows of 31 frames from the clips of `val`, the same for every run."""
    vrng = np.random.default_rng(seed)
    lengths = np.diff(val.starts)
    ok = np.flatnonzero(lengths >= 31)
    clips = ok[vrng.integers(0, len(ok), count)]
    starts = (vrng.random(count) * (lengths[clips] - 30)).astype(np.int64)
    q, r = gather_windows(val, np.stack([clips, starts], 1), 31)
    return tuple(torch.from_numpy(a.astype(np.float32)).to(dev) for a in (q, r))


def validation_tasks(tc, body_parts, dev):
    """The known frames of the validation windows (two keys), the same with a body part known
    apart from them (fixed draws; None unless the run trains that), and the graph to fill on."""
    known = torch.zeros(1, 31, dtype=torch.bool, device=dev)
    known[0, [0, 30]] = True
    partial = None
    if tc.partial_share > 0:
        partial = torch.from_numpy(sample_parts(np.random.default_rng(4321), known[0].cpu().numpy(),
                                                tc.val_windows, body_parts, 1.0)).to(dev)
    kind = "parallel" if tc.mode != "sar" else "pairs" if tc.graph_shares.get("pairs", 0) > 0 else "pipeline"
    return known, partial, kind


@torch.no_grad()
def validate(model, q, r, known, kind, z=None):
    """Mean joint position error (m) of the full fill on fixed windows, its SLERP's, the fill's
    jerk (third difference of joint positions) as a multiple of the motion capture's, and the
    fill's joint positions (B, N, J, 3)."""
    model.eval()
    kn = model.per_joint(known.expand(q.shape[0], *known.shape[1:]))
    fq, fr = model.fill_both(q, r, kn, kind, 8, z is None, z)
    bq, br = model.base(q, r, kn)
    args = (model.parent_list, model.offsets, model.root_joint)
    g = fk(quat_to_matrix(q), r, *args)
    p = fk(quat_to_matrix(fq), fr, *args)
    err = lambda a, b: ((a - b).norm(p=2, dim=-1).mean(-1)[~kn.all(-1)]).mean().item()
    jerk = lambda x: torch.diff(x, n=3, dim=1).norm(p=2, dim=-1).mean().item()
    model.train()
    return err(p, g), err(fk(quat_to_matrix(bq), br, *args), g), jerk(p) / jerk(g), p


def validation(model, sets, known, partial, kind):
    """The log's validation figures: per library (val_mpjpe, val_slerp, val_jerk of the first,
    as older runs logged them; val_mpjpe/NAME of each), with a body part known (val_partial),
    and, with a latent, a drawn variation's error (val_sample) and two variations' mean joint
    distance on the generated frames (val_spread)."""
    rec = {}
    for i, (name, (q, r)) in enumerate(sets.items()):
        e, s, j, p = validate(model, q, r, known, kind)
        rec[f"val_mpjpe/{name}"] = e
        if i == 0:
            rec["val_mpjpe"], rec["val_slerp"], rec["val_jerk"] = e, s, j
            if partial is not None:
                rec["val_partial"] = validate(model, q, r, partial, kind)[0]
            if model.latent:
                g = torch.Generator().manual_seed(99)
                za, zb = (torch.randn(len(q), model.latent, generator=g) for _ in range(2))
                ea, _, _, pa = validate(model, q, r, known, kind, za.to(q.device))
                pb = validate(model, q, r, known, kind, zb.to(q.device))[3]
                rec["val_sample"] = ea
                rec["val_spread"] = (pa - pb)[:, ~known[0]].norm(p=2, dim=-1).mean().item()
    return rec


class Data:
    """The training clips, drawn per library weight, and each library's validation windows."""

    def __init__(self, data, cache, dev, say, val_windows):
        self.sources, self.weights = parse_sources(data)
        motion = load_motion(self.sources, cache_dir=cache)
        split = split_names(motion.names)
        self.train = motion.subset(split["train"])
        self.train.weight = self.weights[self.train.library]
        if len(self.sources) > 1:
            shares = library_shares(motion, self.weights, split["train"])
            say("training draws per library: " + ", ".join(
                f"{s} {w:.1%}" for s, w in zip(self.sources, shares)), flush=True)
        self.skeleton = motion.skeleton
        self.lengths = np.diff(self.train.starts)
        names = np.array(motion.names)
        self.val = {Path(s.rstrip("/")).stem.split(".")[0]: validation_windows(
            motion.subset([n for n in split["val"] if n in set(names[motion.library == i])]), dev,
            val_windows)
            for i, s in enumerate(self.sources)}

    def recipe(self):
        return [f"{s}@{w:g}" for s, w in zip(self.sources, self.weights)]


def build(tc, cfg, skeleton, state, init_name, args, world, say, name):
    """The model, its optimiser and the run's progress (step, elapsed, rng, origin): fresh, a
    fine-tune's start (`init_name`), or a checkpoint's (`state`)."""
    init = None
    if state is None and init_name:
        init = world.from_main(read_init(init_name) if world.main else None)
        if args.init_blocks:
            init = keep_blocks(init, [int(b) for b in args.init_blocks.split(",")])
        cfg = SARConfig(**{**init["config"]["net"], **{f: getattr(cfg, f) for f in FINE_TUNE_NET}})
    torch.set_num_threads(tc.threads)
    torch.manual_seed(tc.seed)
    model = make_model(cfg, skeleton).to(world.device)
    origin = state["config"].get("init") if state is not None else None
    if init is not None:
        load_weights(model, init["model"])
        origin = {"run": init_name, "step": init["step"], "elapsed": init["elapsed"]}
        say(f"{name}: starting from {init_name} at step {init['step']}", flush=True)
    for pname, p in model.named_parameters():
        p.requires_grad_(tc.tune == "all" or pname in PER_JOINT_WEIGHTS)
    if tc.compile:  # in place: the state dict's names stay; the generation's steps stay eager
        for blk in (*model.net.blocks, *model.net.encoder.blocks):
            blk.compile(dynamic=True)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=tc.lr,
                            weight_decay=0.01)
    progress = {"step": 0, "elapsed": 0.0, "rng": np.random.default_rng(tc.seed), "origin": origin}
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optim"])
        progress.update(step=state["step"], elapsed=state["elapsed"])
        progress["rng"].bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        say(f"resumed {name} at step {state['step']}", flush=True)
    n_params = sum(p.numel() for p in model.parameters())
    n_tuned = sum(p.numel() for p in model.parameters() if p.requires_grad)
    say(f"{name}: {n_params / 1e6:.2f}M parameters"
        + (f" ({n_tuned:,} tuned)" if n_tuned < n_params else "") + f", {tc.steps} steps" + (
        f", {world.size} processes of {tc.batch // world.size} windows on {world.device.type}"
        if world.size > 1 else ""), flush=True)
    return model, cfg, opt, progress


def batch_size(tc, n, processes):
    """Windows of n frames in a step: the batch, or fewer under batch_frames (a multiple of the
    processes, which share it)."""
    if not tc.batch_frames:
        return tc.batch
    b = max(8, min(tc.batch, tc.batch_frames // n))
    return max(processes, b - b % processes)


def draw(rng, tc, cfg, model, data, step, world, body_parts):
    """One step's batch, from the run's generator: the task (extremes, a long gap or sample_task),
    the windows (this process's part of them), the parts known apart, the variation draws and
    the graph."""
    u = rng.random()
    if u < tc.extreme_share:
        known_np, n = None, int(rng.integers(3 * tc.min_gap, cfg.max_frames + 1))
    else:
        known_np = (long_task if u < tc.extreme_share + tc.long_share else sample_task)(
            rng, tc, cfg.max_frames)
        n = len(known_np)
    b, dev = batch_size(tc, n, world.size), world.device
    part = world.part(b)
    q, r = sample_batch(rng, data.train, data.lengths, n, b, data.skeleton, part,
                        (tc.slow_share, tc.slow_pace), (tc.hold_share, tc.hold_pace))
    if known_np is None:  # per window, so no part known apart: the draws would differ by process
        known = model.per_joint(torch.from_numpy(extreme_keys(
            rng, q.numpy(), r.numpy(), data.skeleton, b, part, tc.min_gap,
            tc.max_gap)).to(dev))
    else:
        known = torch.from_numpy(sample_parts(rng, known_np, b, body_parts,
                                              tc.partial_share)[part]).to(dev)
    eps = torch.from_numpy(rng.standard_normal((b, cfg.latent))[part]).float().to(dev)
    keep = torch.from_numpy(rng.random(b)[part] < tc.latent_share).to(dev)
    graph, source, smooth = None, None, False
    if tc.mode != "parallel":
        shares = tc.graph_shares
        kind = str(rng.choice(list(shares), p=list(shares.values())))
        spacing = int(rng.integers(4, 13))
        graph = (*model.graphs(known, kind, spacing), G.lag(kind))  # per window: lone pins lead
        source = predicted_by(graph[0], graph[3])
        smooth = step >= tc.tf_fraction * tc.steps and step % tc.smooth_every == 0
    return n, (q.to(dev), r.to(dev), known, graph, source, smooth, eps, keep)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    launch, argv = distributed.launch_options(argv)
    if launch.nproc is not None or launch.nnodes or launch.rdzv_endpoint:
        return distributed.torchrun(launch, argv)
    args, started = parse(argv), time.time()
    budget = parse_budget(args.budget) if args.budget else None
    world = distributed.init(args.device)
    say = print if world.main else (lambda *a, **k: None)
    run = RUNS / (args.name or args.given.get("mode", TrainConfig.mode))
    ckpt_path, carry = run / "ckpt.pt", Path(args.carry) if args.carry else None
    state = world.from_main(None if not world.main else read_checkpoint(ckpt_path)
                            if ckpt_path.exists() else read_carry(carry, run.name, run)
                            if carry else None)
    tc, cfg, data_args, init_name = recipe_of(args, state, say)
    check(tc)
    if world.main:
        run.mkdir(parents=True, exist_ok=True)
    data = Data(data_args, args.cache, world.device, say, tc.val_windows)
    model, cfg, opt, progress = build(tc, cfg, data.skeleton, state, init_name, args, world, say,
                                      run.name)
    step, elapsed, rng = progress["step"], progress["elapsed"], progress["rng"]
    body_parts = joint_parts(data.skeleton)
    vknown, vpartial, vkind = validation_tasks(tc, body_parts, world.device)
    objective = world.wrap(Objective(model, tc))
    log = open_log(run / "log.jsonl", step) if world.main else None

    def save():
        state = {"model": model.state_dict(), "optim": opt.state_dict(), "step": step,
                 "elapsed": elapsed, "rng": rng.bit_generator.state,
                 "torch_rng": torch.get_rng_state(),
                 "config": {"net": asdict(cfg), "train": asdict(tc), "data": data.recipe(),
                            "init": progress["origin"]}}
        torch.save(state, ckpt_path)
        if carry:
            write_carry(state, carry, run.name, run / "log.jsonl")

    t_last, slowest = time.time(), 0.0
    while step < tc.steps:
        if budget is not None and time.time() - started + 2 * slowest + 5 > budget:
            if world.main:
                save()
            say(f"budget: stopped at step {step} ({elapsed / 3600:.2f} h of training in all); "
                f"the same command resumes", flush=True)
            break
        t_step = time.time()
        for g in opt.param_groups:
            g["lr"] = lr_at(step, tc)
        n, batch = draw(rng, tc, cfg, model, data, step, world, body_parts)
        loss, parts = objective(*batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        step += 1
        elapsed += time.time() - t_last
        total, *values = world.mean([loss.item(), *(v.item() for v in parts.values())])
        rec = {"step": step - 1, "n": n, **dict(zip(parts, values)),
               "lr": lr_at(step - 1, tc), "elapsed": round(elapsed, 1)}
        validating = step % tc.val_every == 0 or step == tc.steps
        if world.main and validating:
            rec.update(validation(model, data.val, vknown, vpartial, vkind))
        if world.main:
            log.write(json.dumps(rec) + "\n")
            log.flush()
        if world.main and validating:
            save()
            print(report(step, tc.steps, total, rec, elapsed), flush=True)
        t_last = time.time()  # validation is not training time
        slowest = max(slowest, t_last - t_step)
    else:
        say(f"done: {step} steps in {elapsed / 60:.1f} min -> {ckpt_path}", flush=True)
    world.close()


def open_log(path, step):
    """The run's log for appending, without the lines of steps after its checkpoint's `step`,
    which a killed run wrote and its resumption writes again."""
    if path.exists():
        lines = path.read_text().splitlines(keepends=True)
        path.write_text("".join(x for x in lines if json.loads(x)["step"] < step))
    return open(path, "a")


def report(step, steps, loss, rec, elapsed):
    libs = " ".join(f"{k.split('/')[1]} {v:.4f}" for k, v in rec.items() if k.startswith("val_mpjpe/"))
    extra = "".join(f"{k[4:]} {rec[k]:.4f} " for k in ("val_partial", "val_sample", "val_spread")
                    if k in rec)
    return (f"step {step}/{steps} loss {loss:.4f} val MPJPE {libs} m (SLERP {rec['val_slerp']:.4f}) "
            f"jerk {rec['val_jerk']:.2f} x mocap {extra}{elapsed / 60:.1f} min")


if __name__ == "__main__":
    sys.exit(main())
