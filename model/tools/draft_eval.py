"""Which draft source is the more accurate at the same cost (issue 40): the BERT-like network
and SAR's own network, each in one pass (the "parallel" graph), beside SAR's final fill, SLERP
and Blender's Bezier, on the first clips of the Bandai test split, a key every 30 frames, as
`build.py eval`'s long section scores them; and each source's model stage for the two gaps
beside a dragged key.

    python -m model.tools.draft_eval [--limit 4] [--sar PATH] [--bert PATH]
"""
import argparse
import json
import time

import numpy as np

from model.eval.evaluate import FOOT_NAMES, clip_sources
from model.eval.long_sequences import ADDON, evaluate_long
from model.train.data import DEFAULT_DATA, load_motion, split_names
from sar_addon.core import pipeline
from sar_addon.core.models import DEFAULT_GRAPH, DEFAULT_MODEL, TorchModel, load_torchscript
from sar_addon.core.quality import DRAFT_GRAPH

BERT = DEFAULT_MODEL.parents[1] / "model" / "checkpoints" / "bert.pt"
METHODS = {
    "Blender default (auto-clamped Bezier)": None,
    "SLERP": ("slerp", "pipeline", *ADDON),
    "draft: BERT-like, one pass": ("bert", DRAFT_GRAPH, *ADDON),
    "draft: SAR, one pass": ("sar", DRAFT_GRAPH, *ADDON),
    "final: SAR": ("sar", DEFAULT_GRAPH, *ADDON),
}


def drag_cost(model, motion, graph, runs=20):
    """Median seconds of the model stage for the two 30-frame gaps beside a key (pipeline.fill
    of a clip keyed at 0, 30, 60), the model's window memory cleared each time, as a drag's
    every update changes the key."""
    q, r = motion.quats[:61], motion.root[:61]
    keys = np.array([0, 30, 60])
    clip = pipeline.Clip(keys, q[keys], r[keys])
    times = []
    for _ in range(runs):
        model.windows.clear()
        t0 = time.perf_counter()
        pipeline.fill(model, [clip], fps=30.0, graph=graph)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--limit", type=int, default=4)
    p.add_argument("--sar", default=str(DEFAULT_MODEL))
    p.add_argument("--bert", default=str(BERT))
    args = p.parse_args(argv)
    import torch
    torch.set_num_threads(2)
    motion = load_motion(DEFAULT_DATA)
    test = motion.subset(split_names(motion.names)["test"][:args.limit])
    sk = test.skeleton
    models = {"sar": load_torchscript(args.sar), "bert": load_torchscript(args.bert)}
    feet = [j for j, n in enumerate(sk.names) if any(f in n.lower() for f in FOOT_NAMES)]
    report, _ = evaluate_long(test, clip_sources(DEFAULT_DATA), models, sk, feet,
                              sk.names[sk.root], key_every=(30,), methods=METHODS)
    rows = report[30]["results"]
    cost = {k: drag_cost(TorchModel(models[k]), test, DRAFT_GRAPH) for k in models}
    cost["final"] = drag_cost(TorchModel(models["sar"]), test, DEFAULT_GRAPH)
    out = {"clips": report[30]["clips"], "frames": report[30]["frames"],
           "mpjpe": {k: v["mpjpe"] for k, v in rows.items()},
           "jerk_ratio": {k: v["jerk_ratio"] for k, v in rows.items()},
           "drag_model_ms": {k: 1000 * v for k, v in cost.items()}}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
