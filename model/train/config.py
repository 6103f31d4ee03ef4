"""A run's recipe: what it trains on, the network, the schedule, the losses and the tasks.

A recipe is a TOML file under model/train/configs/ ([train], [net], `data`, optionally `init`);
command-line options override single fields. A checkpoint carries the recipe it was started
with, so a resumed run needs only its name (trainer.main).
"""
import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

from model.net.network import SARConfig

CONFIGS = Path(__file__).resolve().parent / "configs"


def _graph_shares():
    return {"pipeline": 0.7, "binary": 0.15, "ar": 0.15}


@dataclass
class TrainConfig:
    mode: str = "sar"            # "sar", or "parallel": the BERT-like baseline (full attention)
    steps: int = 3000            # optimiser steps in all; the cosine schedule spans them
    batch: int = 64              # windows per step, over all processes
    batch_frames: int = 0        # if set, fewer windows where they are long: at most this many
                                 # frames a step (at least 8 windows), so that a step's cost
                                 # follows its frames, not its longest window
    lr: float = 1e-3
    warmup: int = 200
    tf_fraction: float = 0.4     # share of the steps with teacher forcing only (step one)
    smooth_every: int = 2        # in step two, a generation + smoothing loss every k steps
    smooth_batch: int = 0        # windows of the batch that generation + smoothing take (0: all);
                                 # generation is most of a step's time
    precision: str = "fp32"      # "bf16": the passes with gradients under CPU/GPU autocast,
                                 # weights, losses and the generation in fp32
    compile: bool = False        # torch.compile (inductor) the transformer blocks' forward
    # the losses (Trainer.loss)
    pos_weight: float = 4.0      # the FK position loss (metres) beside the 6D loss
    vel_weight: float = 1.0      # the joints' per-frame velocity error, times pos_weight
    acc_weight: float = 4.0      # and their acceleration error: what one-frame pops are made of
    hitch_weight: float = 32.0   # and that error again on the keys: the key hitch
    dist_weight: float = 0.4     # the mean joint distance (m), MPJPE itself: squared errors
                                 # alone chase the mean of ambiguous poses, MPJPE the median
    # the tasks (tasks.py): which frames are known
    min_gap: int = 8
    max_gap: int = 60
    max_context: int = 10
    context_tasks: float = 0.3   # 2-10 context frames before the gap (the LaFAN1 setting)
    after_context: float = 0.0   # of those, the share with 2-10 known frames after it too: the
                                 # add-on's second pass, which sees the neighbouring fills
    key_tasks: float = 0.25      # 2-4 gaps of similar length: an animator's key every N frames
    long_share: float = 0.0      # batches with one gap longer than max_gap, up to long_gap
    long_gap: int = 120
    extreme_share: float = 0.0   # batches keyed at each window's own extremes, as animators
                                 # pose: uneven gaps
    partial_share: float = 0.0   # windows with a body part known apart from the keys:
                                 # staggered keys, pins, parts kept as they are
    # the windows (tasks.sample_batch)
    slow_share: float = 0.0      # windows played slower, at a pace drawn from [slow_pace, 1]:
    slow_pace: float = 0.25      # mocap is mostly brisk, keyed gaps often not
    hold_share: float = 0.0      # windows played at a pace in [0, hold_pace]: 0 is a held pose
    hold_pace: float = 0.05      # (two identical keys), near 0 a "moving hold"
    graph_shares: dict = field(default_factory=_graph_shares)  # graph kinds drawn per batch
    # variations (SARConfig.latent): the share of windows given the posterior's z, the others
    # z = 0, which keeps the one fill a plain regression; and the KL term's weight (per nat)
    latent_share: float = 0.5
    kl_weight: float = 0.001
    tune: str = "all"            # "all", or "per_joint": only the per-joint terms learn
    seed: int = 0
    threads: int = 2
    val_every: int = 250
    val_windows: int = 256       # fixed validation windows per library: two keys, a 29-frame gap


def read_recipe(path) -> dict:
    """{"train": {...}, "net": {...}, "data": [PATH[@W], ...], "init": RUN|MODEL.pt or None}
    from a recipe file (a name alone is looked up in CONFIGS), checked against the configs'
    fields so that a misspelt key is an error, not a default."""
    path = Path(path)
    if not path.is_file() and (CONFIGS / f"{path}.toml").is_file():
        path = CONFIGS / f"{path}.toml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in CONFIGS.glob("*.toml")))
        raise SystemExit(f"train: --config {path}: no such recipe; give a TOML file or one of {known}")
    try:
        recipe = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise SystemExit(f"train: --config {path}: {e}")
    extra = set(recipe) - {"train", "net", "data", "init"}
    for section, cls in (("train", TrainConfig), ("net", SARConfig)):
        extra |= {f"{section}.{k}" for k in set(recipe.get(section, {})) - {f.name for f in fields(cls)}}
    if extra:
        raise SystemExit(f"train: --config {path}: unknown keys {', '.join(sorted(extra))}")
    return {"train": recipe.get("train", {}), "net": recipe.get("net", {}),
            "data": list(recipe.get("data", [])), "init": recipe.get("init")}


def check(tc: TrainConfig) -> None:
    """One line for a recipe that cannot train, before anything is built."""
    if tc.mode not in ("sar", "parallel"):
        raise SystemExit(f"train: mode {tc.mode}: use sar or parallel")
    if tc.tune not in ("all", "per_joint"):
        raise SystemExit(f"train: tune {tc.tune}: use all or per_joint")
    if tc.precision not in ("fp32", "bf16"):
        raise SystemExit(f"train: precision {tc.precision}: use fp32 or bf16")
    shares = tc.graph_shares
    if any(v < 0 for v in shares.values()) or abs(sum(shares.values()) - 1) > 1e-6:
        raise SystemExit(f"train: graph_shares {shares}: shares must be at least 0 and add up to 1")


def parse_budget(text) -> float:
    """Seconds in '150m', '2.5h', '90s' or '600' (seconds)."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([smh]?)\s*", str(text))
    if not m or float(m.group(1)) <= 0:
        raise SystemExit(f"train: --budget {text}: give a time such as 150m, 2.5h or 900s")
    return float(m.group(1)) * {"": 1, "s": 1, "m": 60, "h": 3600}[m.group(2)]
