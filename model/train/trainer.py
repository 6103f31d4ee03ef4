"""Training (paper section 3.3): teacher forcing, then full generation with a smoothing pass.

`python3 build.py train [--name sar] [--steps N]` trains in the background-friendly way: it logs
JSON lines to runs/NAME/log.jsonl, checkpoints to runs/NAME/ckpt.pt (config included) and resumes
from that checkpoint when run again. `--mode parallel` trains the BERT-like baseline (same
backbone, full attention, SLERP-interpolated input) under the same budget. `--nproc N` trains
in N processes under torchrun (model/train/distributed.py), `--device cuda` on GPUs.
"""
import argparse
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from model.train import distributed
from model.train.data import (DATA_HELP, gather_windows, library_shares, load_motion,
                              parse_sources, split_names)
from model.net import graph as G
from model.net.inbetween import PER_JOINT_WEIGHTS, Inbetween, config_of, load_weights
from model.net.network import SARConfig
from model.net.rotations import matrix_to_6d, quat_to_matrix, sixd_to_matrix
from sar_addon.core import models
from sar_addon.core.skeleton import mirror_map
from model.train.tasks import (extreme_keys, joint_parts, sample_batch, sample_parts,
                               sample_task)

ROOT = Path(__file__).resolve().parents[2]
# runs/ by default; SAR_RUNS puts them elsewhere, e.g. outside a work tree that is laid anew
RUNS = Path(os.environ.get("SAR_RUNS", ROOT / "runs"))
# The graph kinds (sar_addon.sequence.GRAPHS) drawn per batch, with their shares; pipeline_nosmooth
# is pipeline's graph without the smoothing pass, which training always has.
GRAPH_SHARES = {"pipeline": 0.7, "binary": 0.15, "ar": 0.15}
# the --net options that a fine-tune (--init) takes as given: they leave the weights' shapes
# alone; the others come from the weights it starts from
FINE_TUNE_NET = ("base", "dropout")


@dataclass
class TrainConfig:
    mode: str = "sar"            # "sar" or "parallel" (the BERT-like baseline)
    steps: int = 3000            # optimiser steps in all
    batch: int = 64
    lr: float = 1e-3
    warmup: int = 200
    tf_fraction: float = 0.4     # share of the steps with teacher forcing only (step one)
    smooth_every: int = 2        # in step two, a generation + smoothing loss every k steps
    min_gap: int = 8
    max_gap: int = 60
    max_context: int = 10
    pos_weight: float = 4.0      # weight of the FK position loss (metres) beside the 6D loss
    vel_weight: float = 1.0      # weight of the joints' per-frame velocity error, times pos_weight
    acc_weight: float = 4.0      # and of their acceleration error: what one-frame pops are made of
    hitch_weight: float = 32.0   # and, again, of the acceleration error on keys: the key hitch
    dist_weight: float = 0.4     # weight of the mean joint distance (m), MPJPE itself: squared
                                 # errors alone chase the mean of ambiguous poses, MPJPE the median
    context_tasks: float = 0.3   # share of tasks with 2-10 context frames (the LaFAN1 setting)
    after_context: float = 0.0   # share of those with 2-10 known frames after the gap as well:
                                 # the add-on's second pass, which sees the neighbouring fills
    key_tasks: float = 0.25      # share with 2-4 gaps of similar length: the add-on's windows
    slow_share: float = 0.0      # share of windows played slower, at a pace drawn from
    slow_pace: float = 0.25      # [slow_pace, 1]: mocap is mostly brisk, keyed gaps often not
    hold_share: float = 0.0      # share of windows played at a pace in [0, hold_pace]: 0 is a
    hold_pace: float = 0.05      # held pose (two identical keys), near 0 a "moving hold"
    partial_share: float = 0.0   # share of windows with a body part known apart from the keys
                                 # (sample_parts): staggered keys, pins, parts kept as they are
    pairs_share: float = 0.0     # share of batches on the "pairs" graph (two frames a step),
                                 # taken from the pipeline's share of GRAPH_SHARES
    extreme_share: float = 0.0   # share of batches keyed at each window's own extremes
                                 # (extreme_keys): uneven spacing, as animators pose
    tune: str = "all"            # "all", or "per_joint": only the per-joint terms learn
                                 # (PER_JOINT_WEIGHTS), so whole-pose fills stay bit for bit
    seed: int = 0
    threads: int = 2
    val_every: int = 250


def hip_pair(skeleton):
    kids = [j for j in range(len(skeleton.names)) if skeleton.parents[j] == skeleton.root]
    pairs = skeleton.mirror_pairs
    left = [j for j in kids if pairs[j] != j and ("L" in skeleton.names[j].split("_")[-1]
                                                  or "Left" in skeleton.names[j])]
    return left[0], int(pairs[left[0]])


def make_model(cfg: SARConfig, skeleton) -> Inbetween:
    return Inbetween(cfg, list(skeleton.names), [int(p) for p in skeleton.parents],
                     torch.tensor(skeleton.offsets, dtype=torch.float32), int(skeleton.root),
                     hip_pair(skeleton), _mirror_tables(skeleton))


def _mirror_tables(skeleton):
    pairs, sign, turn, factor = mirror_map(skeleton)
    return (torch.from_numpy(pairs).long(), *(torch.tensor(x, dtype=torch.float32)
                                              for x in (sign, turn, factor)))


def fk(mats, root, parents, offsets, root_joint):
    """Joint positions (B, N, J, 3) from local matrices (B, N, J, 3, 3) and the root (B, N, 3)."""
    glob, pos = [], []
    for j, p in enumerate(parents):
        t = root if j == root_joint else offsets[j].expand_as(root)
        if p < 0:
            glob.append(mats[:, :, j])
            pos.append(t)
        else:
            glob.append(glob[p] @ mats[:, :, j])
            pos.append(pos[p] + (glob[p] @ t.unsqueeze(-1)).squeeze(-1))
    return torch.stack(pos, dim=2)


class Trainer(nn.Module):
    """The loss of one step as one module's forward: what DDP needs to average its gradients."""

    def __init__(self, model: Inbetween, tc: TrainConfig):
        super().__init__()
        self.model, self.tc = model, tc
        self.parents = model.parent_list

    def forward(self, q, r, known, graph, source, smooth):
        """The step's loss and its parts for the log: teacher forcing along `graph` (order,
        FDAM, targets; None in parallel mode) and, when `smooth`, generation (no gradient) and
        the smoothing pass on its output."""
        gt6d, gt_root, base6d, base_root = self.features(q, r, known)
        if graph is None:
            loss = self.smoothing(gt6d, gt_root, base6d, base_root, known, None)
            return loss, {"smooth": loss}
        loss = self.teacher_forcing(gt6d, gt_root, base6d, base_root, known, graph[1], graph[2],
                                    source)
        parts = {"tf": loss}
        if smooth:
            parts["smooth"] = self.smoothing(gt6d, gt_root, base6d, base_root, known, graph)
            loss = loss + parts["smooth"]
        return loss, parts

    def loss(self, pred6d, pred_root, gt6d, gt_root, known):
        """MSE on 6D rotations and root, plus FK joint positions and their first and second
        differences in time, on the frames not wholly `known` (B, N, J + 1) of whole sequences
        (known joints are taken from the ground truth). Per-frame errors alone let every frame
        miss independently, which is jitter; the difference terms see it, and the speed across
        the keys."""
        tc = self.tc
        k = known.all(-1)
        valid = ~k
        pred6d = torch.where(known[..., :-1, None], gt6d, pred6d)
        pred_root = torch.where(known[..., -1:], gt_root, pred_root)
        rot = _masked_mean(((pred6d - gt6d) ** 2).mean((-1, -2)), valid)
        root = _masked_mean(((pred_root - gt_root) ** 2).mean(-1), valid)
        m = self.model
        p = fk(sixd_to_matrix(pred6d), pred_root, self.parents, m.offsets, m.root_joint)
        g = fk(sixd_to_matrix(gt6d), gt_root, self.parents, m.offsets, m.root_joint)
        e = p - g  # (B, N, J, 3)
        pos = _masked_mean((e ** 2).sum(-1).mean(-1), valid)
        dist = _masked_mean(e.norm(p=2, dim=-1).mean(-1), valid)
        de, dde = e[:, 1:] - e[:, :-1], e[:, 2:] - 2 * e[:, 1:-1] + e[:, :-2]
        vel = _masked_mean((de ** 2).sum(-1).mean(-1), valid[:, 1:] | valid[:, :-1])
        acc2 = (dde ** 2).sum(-1).mean(-1)  # (B, N - 2), centred on frames 1..N-2
        acc = _masked_mean(acc2, valid[:, 2:] | valid[:, 1:-1] | valid[:, :-2])
        hitch = _masked_mean(acc2, k[:, 1:-1] & (valid[:, 2:] | valid[:, :-2]))
        return rot + root + tc.dist_weight * dist + tc.pos_weight * (
            pos + tc.vel_weight * vel + tc.acc_weight * acc + tc.hitch_weight * hitch)

    def features(self, q, r, known):
        m = self.model
        qc, rc, _, _ = m.canonical(q, r, known)
        gt6d = matrix_to_6d(quat_to_matrix(qc))
        bq, br = m.base(qc, rc, known)
        return gt6d, rc, matrix_to_6d(quat_to_matrix(bq)), br

    def teacher_forcing(self, gt6d, gt_root, base6d, base_root, known, mask, target, source):
        """One masked pass on the ground truth; `source[f]` is the row that predicts frame f, so
        the predictions line up as a sequence in time for the loss's difference terms."""
        d6, dr = self.model.net(gt6d, gt_root, known, target, 0, mask)
        bb = torch.arange(d6.shape[0], device=d6.device)[:, None]
        return self.loss(base6d + d6[bb, source], base_root + dr[bb, source], gt6d, gt_root, known)

    def smoothing(self, gt6d, gt_root, base6d, base_root, known, graph):
        x6d = torch.where(known[..., :-1, None], gt6d, base6d)
        xr = torch.where(known[..., -1:], gt_root, base_root)
        if graph is not None:
            with torch.no_grad():
                x6d, xr, _ = self.model.generate(x6d, xr, base6d, base_root, known, *graph)
        s6d, sr = self.model.smooth(x6d, xr, base6d, base_root, known)
        return self.loss(s6d, sr, gt6d, gt_root, known)


def _masked_mean(x, m):
    """Mean of x (B, T) over the True entries of m (B, T)."""
    w = m.float()
    return (x * w).sum() / w.sum().clamp_min(1.0)


def predicted_by(order, lag=1):
    """source (B, N) long: the row whose output predicts each frame (FDAM: order[:, i-lag]
    predicts order[:, i]) in each window; the first `lag` frames in the order are known and map
    to themselves."""
    source = torch.arange(order.shape[1], device=order.device).repeat(order.shape[0], 1)
    return source.scatter(1, order[:, lag:], order[:, :-lag])


def lr_at(step, tc):
    if step < tc.warmup:
        return tc.lr * (step + 1) / tc.warmup
    return tc.lr * 0.5 * (1 + math.cos(math.pi * (step - tc.warmup) / max(1, tc.steps - tc.warmup)))


@torch.no_grad()
def validate(model, val_q, val_r, known, kind):
    """Mean joint position error (m) of the full fill on fixed validation windows, SLERP's, and
    the fill's jerk (third difference of joint positions) as a multiple of the motion capture's."""
    model.eval()
    kn = model.per_joint(known.expand(val_q.shape[0], *known.shape[1:]))
    q, r = model.fill_quats(val_q, val_r, kn, kind)
    bq, br = model.base(val_q, val_r, kn)
    args = (model.parent_list, model.offsets, model.root_joint)
    g = fk(quat_to_matrix(val_q), val_r, *args)
    p = fk(quat_to_matrix(q), r, *args)
    err = lambda a, b: ((a - b).norm(p=2, dim=-1).mean(-1)[~kn.all(-1)]).mean().item()
    jerk = lambda x: torch.diff(x, n=3, dim=1).norm(p=2, dim=-1).mean().item()
    out = (err(p, g), err(fk(quat_to_matrix(bq), br, *args), g), jerk(p) / jerk(g))
    model.train()
    return out


def read_init(name):
    """What a fine-tune starts from: run NAME's checkpoint, or an exported model file (NAME ends
    in .pt), whose weights and version are all that is left of a run once runs/ is gone (the
    shipped models'). A file's network config is read from its weights (config_of); the --net
    options given override it."""
    if name.endswith(".pt"):
        if not Path(name).is_file():
            raise SystemExit(f"train: --init {name}: no such model file; give an exported .pt "
                             f"or a run under {RUNS}")
        scripted = models.load_torchscript(name)
        step = str(scripted.version).rpartition(".")[2]  # 0.1.0+sar-v12.800: run sar-v12, step 800
        return {"model": scripted.state_dict(), "step": int(step) if step.isdigit() else 0,
                "config": {"net": asdict(config_of(scripted))},
                "elapsed": None}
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


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    launch, argv = distributed.launch_options(argv)
    if launch.nproc is not None or launch.nnodes or launch.rdzv_endpoint:
        return distributed.torchrun(launch, argv)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--name", default=None, help="run folder under runs/ (default: the mode)")
    for f, v in asdict(TrainConfig()).items():  # given ones override a checkpoint's on resume
        p.add_argument(f"--{f.replace('_', '-')}", type=type(v), default=None, help=f"default {v}")
    for f, v in asdict(SARConfig()).items():
        p.add_argument(f"--net-{f.replace('_', '-')}", type=type(v), default=None,
                       help=f"default {v}")
    p.add_argument("--data", action="append", metavar="DIR_OR_ZIP[@W]", help=DATA_HELP)
    p.add_argument("--cache", default=None, help="folder of the array cache (default cache/)")
    p.add_argument("--device", default="cpu", help="cpu, or cuda: one GPU per process")
    p.add_argument("--init", metavar="RUN|MODEL.pt", default=None,
                   help="start a new run from RUN's weights and network config (but "
                        + " and ".join(f"--net-{f}" for f in FINE_TUNE_NET) + ", as given), or from an "
                        "exported model file's, such as sar_addon/sar_model.pt (a fine-tune: "
                        "fresh optimiser and schedule); ignored when resuming")
    p.add_argument("--init-blocks", metavar="I,J,...", default=None,
                   help="with --init: keep only these temporal blocks of its weights, in this "
                        "order (a shallower network)")
    distributed.add_launch_options(p)
    args = p.parse_args(argv)
    world = distributed.init(args.device)
    say = print if world.main else (lambda *a, **k: None)
    given = {f: getattr(args, f) for f in asdict(TrainConfig()) if getattr(args, f) is not None}
    net = {f: getattr(args, f"net_{f}") for f in asdict(SARConfig())
           if getattr(args, f"net_{f}") is not None}
    cfg = SARConfig(**net)
    run = RUNS / (args.name or given.get("mode", TrainConfig.mode))
    if world.main:
        run.mkdir(parents=True, exist_ok=True)

    sources, weights = parse_sources(args.data)
    motion = load_motion(sources, cache_dir=args.cache)
    split = split_names(motion.names)
    train = motion.subset(split["train"])
    train.weight = weights[train.library]
    first = set(np.array(motion.names)[motion.library == 0])  # validation on the first library:
    val = motion.subset([n for n in split["val"] if n in first])  # comparable with older runs
    if len(sources) > 1:
        say("training draws per library: " + ", ".join(
            f"{s} {w:.1%}" for s, w in zip(sources, library_shares(motion, weights, split["train"]))),
            flush=True)
    sk = motion.skeleton
    lengths = np.diff(train.starts)

    ckpt_path = run / "ckpt.pt"
    state = world.from_main(read_checkpoint(ckpt_path)
                            if world.main and ckpt_path.exists() else None)
    base = asdict(TrainConfig())
    if state is not None:
        # a checkpoint older than a field takes its default
        cfg, base = SARConfig(**state["config"]["net"]), {**base, **state["config"]["train"]}
        changed = {k: (base[k], v) for k, v in given.items() if base[k] != v}
        if changed:
            say("resuming with " + ", ".join(f"{k} {a} -> {b}" for k, (a, b) in changed.items()),
                flush=True)
    init = None
    if state is None and args.init:
        init = world.from_main(read_init(args.init) if world.main else None)
        if args.init_blocks:
            init = keep_blocks(init, [int(b) for b in args.init_blocks.split(",")])
        cfg = SARConfig(**{**init["config"]["net"],
                           **{f: v for f, v in net.items() if f in FINE_TUNE_NET}})
    tc = TrainConfig(**{**base, **given})
    part = world.part(tc.batch)
    torch.set_num_threads(tc.threads)
    torch.manual_seed(tc.seed)
    model = make_model(cfg, sk).to(world.device)
    origin = state["config"].get("init") if state is not None else None
    if init is not None:
        load_weights(model, init["model"])
        origin = {"run": args.init, "step": init["step"], "elapsed": init["elapsed"]}
        say(f"{run.name}: starting from {args.init} at step {init['step']}", flush=True)
    if tc.tune not in ("all", "per_joint"):
        raise SystemExit(f"train: --tune {tc.tune}: use all or per_joint")
    for name, p in model.named_parameters():
        p.requires_grad_(tc.tune == "all" or name in PER_JOINT_WEIGHTS)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=tc.lr,
                            weight_decay=0.01)
    step, elapsed = 0, 0.0
    rng = np.random.default_rng(tc.seed)
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optim"])
        step, elapsed = state["step"], state["elapsed"]
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        say(f"resumed {run.name} at step {step}", flush=True)
    n_params = sum(p.numel() for p in model.parameters())
    n_tuned = sum(p.numel() for p in model.parameters() if p.requires_grad)
    say(f"{run.name}: {n_params / 1e6:.2f}M parameters"
        + (f" ({n_tuned:,} tuned)" if n_tuned < n_params else "") + f", {tc.steps} steps" + (
        f", {world.size} processes of {tc.batch // world.size} windows on {world.device.type}"
        if world.size > 1 else ""), flush=True)

    vrng = np.random.default_rng(1234)
    vwin = np.stack([vrng.integers(0, len(val.names), 256), np.zeros(256, np.int64)], 1)
    vlen = np.diff(val.starts)[vwin[:, 0]]
    vwin = vwin[vlen >= 31]
    vwin[:, 1] = (vrng.random(len(vwin)) * (np.diff(val.starts)[vwin[:, 0]] - 30)).astype(np.int64)
    vq, vr = (torch.from_numpy(a.astype(np.float32)).to(world.device)
              for a in gather_windows(val, vwin, 31))
    vknown = torch.zeros(1, 31, dtype=torch.bool, device=world.device)
    vknown[0, [0, 30]] = True
    shares = dict(GRAPH_SHARES)  # unchanged without pairs: older runs resume with their draws
    if tc.pairs_share > 0:
        if tc.pairs_share > shares["pipeline"]:
            raise SystemExit(f"train: --pairs-share {tc.pairs_share}: at most the pipeline's "
                             f"{shares['pipeline']}")
        shares["pipeline"] -= tc.pairs_share
        shares["pairs"] = tc.pairs_share
    vkind = "parallel" if tc.mode != "sar" else "pairs" if tc.pairs_share > 0 else "pipeline"

    body_parts = joint_parts(sk)
    vpartial = None  # the same windows with a body part known apart from the keys, fixed draws
    if tc.partial_share > 0:
        vpartial = torch.from_numpy(sample_parts(np.random.default_rng(4321), vknown[0].cpu().numpy(),
                                                 len(vq), body_parts, 1.0)).to(world.device)
    trainer = world.wrap(Trainer(model, tc))
    log = open(run / "log.jsonl", "a") if world.main else None
    t_last = time.time()
    dev = world.device
    while step < tc.steps:
        for g in opt.param_groups:
            g["lr"] = lr_at(step, tc)
        known_np = None  # no draw without extreme_share: older runs resume with their draws
        if tc.extreme_share == 0 or rng.random() >= tc.extreme_share:
            known_np = sample_task(rng, tc, cfg.max_frames)
        n = len(known_np) if known_np is not None else int(rng.integers(3 * tc.min_gap,
                                                                         cfg.max_frames + 1))
        q, r = sample_batch(rng, train, lengths, n, tc.batch, sk, part,
                            (tc.slow_share, tc.slow_pace), (tc.hold_share, tc.hold_pace))
        b = len(q)
        if known_np is None:
            known = model.per_joint(torch.from_numpy(extreme_keys(
                rng, q.numpy(), r.numpy(), sk, tc.batch, part, tc.min_gap, tc.max_gap)).to(dev))
        elif tc.partial_share > 0:  # no draw otherwise: older runs resume with their draws
            known = torch.from_numpy(sample_parts(rng, known_np, tc.batch, body_parts,
                                                  tc.partial_share)[part]).to(dev)
        else:
            known = model.per_joint(torch.from_numpy(known_np).to(dev).expand(b, n))
        graph, source, smooth = None, None, False
        if tc.mode != "parallel":
            kind = str(rng.choice(list(shares), p=list(shares.values())))
            spacing = int(rng.integers(4, 13))
            graph = (*model.graphs(known, kind, spacing), G.lag(kind))  # per window: lone pins lead
            source = predicted_by(graph[0], graph[3])
            smooth = step >= tc.tf_fraction * tc.steps and step % tc.smooth_every == 0
        loss, parts = trainer(q.to(dev), r.to(dev), known, graph, source, smooth)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        step += 1
        now = time.time()
        elapsed += now - t_last
        t_last = now
        total, *values = world.mean([loss.item(), *(v.item() for v in parts.values())])
        rec = {"step": step - 1, "n": n, **dict(zip(parts, values))}
        rec.update(lr=lr_at(step - 1, tc), elapsed=round(elapsed, 1))
        if world.main and (step % tc.val_every == 0 or step == tc.steps):
            rec["val_mpjpe"], rec["val_slerp"], rec["val_jerk"] = validate(model, vq, vr, vknown,
                                                                           vkind)
            if vpartial is not None:
                rec["val_partial"] = validate(model, vq, vr, vpartial, vkind)[0]
            torch.save({"model": model.state_dict(), "optim": opt.state_dict(), "step": step,
                        "elapsed": elapsed, "rng": rng.bit_generator.state,
                        "torch_rng": torch.get_rng_state(),
                        "config": {"net": asdict(cfg), "train": asdict(tc), "init": origin}},
                       ckpt_path)
            print(f"step {step}/{tc.steps} loss {total:.4f} val MPJPE "
                  f"{rec['val_mpjpe']:.4f} m (SLERP {rec['val_slerp']:.4f}) jerk "
                  f"{rec['val_jerk']:.2f} x mocap " + (
                      f"partial keys {rec['val_partial']:.4f} m " if vpartial is not None else "") +
                  f"{elapsed / 60:.1f} min", flush=True)
        if world.main:
            log.write(json.dumps(rec) + "\n")
            log.flush()
    say(f"done: {step} steps in {elapsed / 60:.1f} min -> {ckpt_path}", flush=True)
    world.close()


if __name__ == "__main__":
    sys.exit(main())
