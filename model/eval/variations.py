"""Variations (issue 41): the fills of 8 seeds of the same keys, a key every 30 frames (gaps of 29),
on the Bandai test split and the CMU dance test split, each seed filled and finished by the
add-on's pipeline (sar_addon.core.pipeline) with its variation drawn as core.variation draws it.

Per method (a core.variation Source): each seed's MPJPE against the capture and against seed
0's fill, its jerk ratio and foot skating; the variety, the mean joint distance between every
two seeds on the generated frames; and the best of the 8 seeds gap by gap against seed 0,
which says whether the variations cover the capture's own motion. `build.py eval --section
variations`.
"""
import itertools
from pathlib import Path

import numpy as np

from model.eval import long_sequences as L
from model.eval import metrics as M
from model.eval.other_libraries import LIBRARIES, library_clips
from model.net.build import hip_pair
from sar_addon.core import pipeline, variation
from sar_addon.core.models import DEFAULT_GRAPH, TorchModel
from sar_addon.core.skeleton import forward_kinematics

SEEDS = 8
EVERY = 30
DANCE = "CMU dance, test split"  # other_libraries.LIBRARIES' entry scored here
# label -> Source; the rows a model can fill (a latent source needs a model with a latent)
METHODS = {
    "order: spacing": variation.Source("order", mirrored=False),
    "order: spacing, mirror-averaged": variation.Source("order", mirrored=True),
    "order: spacing and graph": variation.Source("order", mirrored=False,
                                                 graphs=("pairs", "pipeline")),
    "latent": variation.Source("latent", mirrored=False),
    "latent, mirror-averaged": variation.Source("latent", mirrored=True),
}


def shipped(model):
    """The METHODS label of the Source the add-on draws from for `model`."""
    chosen = variation.source_of(model)
    return next(label for label, s in METHODS.items() if s == chosen)


def gap_errors(pos, gt, keys, body):
    """Per gap of every clip, the mean body-joint distance over its generated frames."""
    out = []
    for i, k in enumerate(keys):
        for a, b in zip(k[:-1], k[1:]):
            out.append(np.linalg.norm(pos[i, a + 1:b, body] - gt[i, a + 1:b, body], axis=-1).mean())
    return np.array(out)


def figure_gap(fills, gt, keys, skeleton, clips, names, shown=4):
    """The picture's gap: of every gap, the one whose variety between the first `shown` seeds is
    the median (not the most varied: the picture shows what a gap typically gets), as
    {"clip", "keys", "positions": {row: (frames, J, 3)}} from the gap's first key to its last,
    in the first key's facing."""
    gaps = [(i, a, b) for i, k in enumerate(keys) for a, b in zip(k[:-1], k[1:])]  # gap_errors' order
    spread = np.mean([gap_errors(x, y, keys, skeleton.body)
                      for x, y in itertools.combinations(fills[:shown], 2)], axis=0)
    i, a, b = gaps[int(np.argsort(spread)[len(spread) // 2])]
    rows = np.stack([gt[i, a:b + 1]] + [f[i, a:b + 1] for f in fills[:shown]])
    rows = M.canonical_positions(rows, 0, skeleton.root, hip_pair(skeleton))
    labels = ["capture"] + [f"seed {s}" for s in range(shown)]
    return {"clip": names[clips[i]], "keys": [int(a), int(b)],
            "positions": {r: np.round(v, 4).tolist() for r, v in zip(labels, rows)}}


def score_seeds(fills, gt, known, keys, skeleton, feet):
    """One method's row from its fills per seed [(B, n, J, 3) positions], seed 0 first."""
    body = skeleton.body
    threshold = M.pop_threshold(gt, known)
    rows = [L.score(p, gt, known, skeleton, feet, threshold, EVERY) for p in fills]
    errors = np.stack([gap_errors(p, gt, keys, body) for p in fills])  # (seeds, gaps)
    pairs = [M.mpjpe(a, b, known, body) for a, b in itertools.combinations(fills, 2)]
    return {
        "mpjpe": [r["mpjpe"] for r in rows],
        "vs_seed0": [M.mpjpe(p, fills[0], known, body) for p in fills],
        "jerk_ratio": [r["jerk_ratio"] for r in rows],
        "skating_floor": [r["skating_floor"] for r in rows],
        "skating_floor_gt": rows[0]["skating_floor_gt"],
        "variety": float(np.mean(pairs)),
        "best_of": float(errors.min(0).mean()), "seed0_gaps": float(errors[0].mean()),
    }


def evaluate_set(test, model, feet, seeds=SEEDS, methods=None, log=print):
    """{"clips", "frames", "gaps", "seeds", "shipped", "results": {method: row}} of one MotionSet."""
    sk = test.skeleton
    lengths = np.diff(test.starts)
    clips = [c for c in range(len(lengths)) if L.clip_keys(lengths[c], EVERY) is not None]
    keys = [L.clip_keys(lengths[c], EVERY) for c in clips]
    quats = [test.quats[test.starts[c]:test.starts[c] + k[-1] + 1] for c, k in zip(clips, keys)]
    roots = [test.root[test.starts[c]:test.starts[c] + k[-1] + 1] for c, k in zip(clips, keys)]
    n = max(len(q) for q in quats)
    known = L.padded_known([len(q) for q in quats], keys, n)
    gt = L.padded([forward_kinematics(q, r, sk)[1] for q, r in zip(quats, roots)], n)
    chosen = {m: s for m, s in (methods or METHODS).items()
              if s.kind == "order" or getattr(model, "latent", 0)}

    def fill(seed, source):
        done = pipeline.fill(model, [pipeline.Clip(k, q[k], r[k]) for q, r, k in zip(quats, roots, keys)],
                             fps=M.FPS, graph=DEFAULT_GRAPH, seed=seed, source=source)
        return L.padded([forward_kinematics(q, r, sk)[1] for q, r in done], n)

    one = fill(0, None)
    results, picture = {}, None
    for label, source in chosen.items():
        log(f"evaluate: variations, {label}: {len(clips)} clips, {seeds} seeds", flush=True)
        fills = [one] + [fill(s, source) for s in range(1, seeds)]
        results[label] = score_seeds(fills, gt, known, keys, sk, feet)
        if label == shipped(model):
            picture = figure_gap(fills, gt, keys, sk, clips, test.names)
    return {"clips": len(clips), "frames": int(sum(len(q) for q in quats)),
            "gaps": int(sum(len(k) - 1 for k in keys)), "seeds": seeds,
            "shipped": shipped(model), "results": results, "figure": picture}


def evaluate_variations(test, canonical_source, model, feet, limit=None, log=print):
    """{label: evaluate_set's report} for `test` (the Bandai split scored) and CMU dance's test
    split; `model` a TorchScript SAR module."""
    wrapped = TorchModel(model)
    out = {"Bandai, test split": evaluate_set(test, wrapped, feet, log=log)}
    source, split, _ = LIBRARIES[DANCE]
    if Path(source).exists():
        out[DANCE] = evaluate_set(library_clips(canonical_source, source, split, limit), wrapped,
                                  feet, log=log)
    else:
        out[DANCE] = {"skipped": f"{source} is absent"}
    return out
