"""Score every method on held-out windows: docs/results.json and docs/RESULTS.md.

`python3 build.py eval` writes the whole report: the paper's Table 1 layout (two keyframes, gaps
15/29/45), the LaFAN1 setting (10 context frames, transitions 5/15/30/45), long sequences, other
libraries and rigs, holds, and keys on some bones only. `--gap G ...` and/or `--context C` score
only those settings, in the Table 1 layout; `--section NAME` only the sections named (with
`--limit N`, on N clips of each).
Metrics are docs/METRICS.md's, on generated frames only.
"""
import argparse
import contextlib
import hashlib
import json
import math
import os
import shlex
import sys
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.eval import metrics as M
from model.eval.extremes import evaluate_extremes
from model.eval.holds import evaluate_holds
from model.eval.long_sequences import evaluate_long
from model.eval.frame_rates import evaluate_rates
from model.eval.other_libraries import HDM05, LIBRARIES, evaluate_other, library_clips
from model.eval.partial_keys import evaluate_partial
from model.eval.sparse_keys import evaluate_sparse
from model.eval.variations import evaluate_variations
from model.eval.report import (LAFAN_ROWS, render, write_figures, write_long_figure,
                               write_variations_figure)
from model.eval.baselines import BASELINES
from model.train.data import DEFAULT_DATA, ROOT, SPLITS, gather_windows, load_motion, split_names, window_starts
from model.net.build import hip_pair
from sar_addon.core.rotations import aa_to_quat, quat_to_aa
from sar_addon.core.skeleton import forward_kinematics
from sar_addon.core.models import DEFAULT_GRAPH, DEFAULT_MODEL, load_torchscript

TABLE1_GAPS = (15, 29, 45)
FIGURE_GAP = 29  # the setting the pictures show
STRIP_METHODS = ("SAR (ours)", "SLERP", "Blender default (auto-clamped Bezier)")
LAFAN_CONTEXT = 10
LAFAN_TRANSITIONS = (5, 15, 30, 45)
DEFAULT_BERT = ROOT / "model" / "checkpoints" / "bert.pt"
CHUNK = 256            # windows per model call
STATS_WINDOWS = 4096   # training windows behind L2P's (mean, std)
STATS_SEED = 0
FOOT_NAMES = ("foot", "toe")
# --section: what a run scores
SECTIONS = ("tables", "long", "extremes", "other", "holds", "partial", "sparse", "hdm05", "fps60",
            "variations")

# Row label -> (source, argument[, mirror-averaged]): a BASELINES key, Blender's importer, or a
# TorchScript graph (the model's fill averages with its mirror image unless the third is False).
METHODS = {
    "Zero velocity": ("baseline", "zero_velocity"),
    "Linear (axis-angle)": ("baseline", "linear"),
    "SLERP": ("baseline", "slerp"),
    "Blender default (auto-clamped Bezier)": ("blender", None),
    "BERT-like (full attention)": ("bert", "parallel"),
    "SAR (ours)": ("sar", DEFAULT_GRAPH),
    "SAR: original AR": ("sar", "ar"),
    "SAR: binary search": ("sar", "binary"),
    "SAR: w/o smoothing": ("sar", "pipeline_nosmooth"),
    "SAR: a frame a step (the pipeline)": ("sar", "pipeline"),
    "SAR: one pass, not mirror-averaged": ("sar", DEFAULT_GRAPH, False),
}


@dataclass(frozen=True)
class Setting:
    context: int   # known frames at the start
    gap: int       # generated frames; one more known frame closes the window
    table: str     # "table1" or "lafan": which report layout and rows

    @property
    def n(self):
        return self.context + self.gap + 1

    @property
    def known(self):
        k = np.zeros(self.n, dtype=bool)
        k[:self.context] = k[-1] = True
        return k

    @property
    def key(self):
        return f"context{self.context}_gap{self.gap}"


def clip_sources(source):
    """Clip name -> (file, zip member or None), with model.data.iter_bvh's names, unread."""
    source = Path(source)
    zips = [source] if source.suffix == ".zip" else sorted(source.rglob("*.zip"))
    base = source.parent if source.suffix == ".zip" else source
    out = {}
    for z in zips:
        prefix = z.parent.relative_to(base).as_posix()
        with zipfile.ZipFile(z) as zf:
            for member in zf.namelist():
                if member.lower().endswith(".bvh"):
                    out[f"{prefix}/{member}".lstrip("./")] = (z, member)
    if source.is_dir():
        for f in source.rglob("*.bvh"):
            out[f.relative_to(source).as_posix()] = (f, None)
    return out


def blender_fill(motion, sources, jobs, root_joint):
    """Blender's default fill for jobs {setting: windows (W, 2)}, importing each clip once.

    Each clip takes one blender_default_fill call with a common window length, the longest setting
    that has windows there: a shorter window becomes that long one moved back to fit the clip, with
    the same keys. Bezier curves depend on the keys only, so the frames between them are unchanged.
    """
    from model.eval.blender_baseline import blender_default_fill, extracted
    out = {s: (np.empty(w.shape[:1] + (s.n, len(motion.skeleton.names), 4)), np.empty(w.shape[:1] + (s.n, 3)))
           for s, w in jobs.items()}
    for c, name in enumerate(motion.names):
        rows = {s: np.flatnonzero(w[:, 0] == c) for s, w in jobs.items()}
        rows = {s: r for s, r in rows.items() if len(r)}
        if not rows:
            continue
        n_clip = motion.starts[c + 1] - motion.starts[c]
        n_pad = max(s.n for s in rows)
        calls, slices = [], []
        for s, r in rows.items():
            for w in r:
                start = int(jobs[s][w, 1])
                moved = min(start, n_clip - n_pad)
                known = np.zeros(n_pad, dtype=bool)
                known[start - moved:start - moved + s.n] = s.known
                calls.append((moved, known))
                slices.append((s, w, start - moved))
        path, member = sources[name]
        with extracted(path, member) if member else contextlib.nullcontext(str(path)) as bvh:
            q, r = blender_default_fill(bvh, calls, root_joint)
        for i, (s, w, off) in enumerate(slices):
            out[s][0][w] = q[i, off:off + s.n]
            out[s][1][w] = r[i, off:off + s.n]
    return out


def load_model(path):
    """A method's TorchScript file, loaded as the add-on loads it."""
    return load_torchscript(path)


def model_fill(model, quats, root, known, graph, mirrored=True):
    """The TorchScript `fill` over chunks of windows; quats in and out."""
    import torch
    aa = quat_to_aa(quats).astype(np.float32)
    root = np.ascontiguousarray(root, dtype=np.float32)
    out_aa, out_r = [], []
    size = -(-len(aa) // -(-len(aa) // CHUNK))  # equal chunks: no near-empty tail call
    with torch.no_grad():
        for i in range(0, len(aa), size):
            a, r = model.fill(torch.from_numpy(aa[i:i + size]), torch.from_numpy(root[i:i + size]),
                              torch.from_numpy(np.ascontiguousarray(known[i:i + size])), graph,
                              mirrored=mirrored)
            out_aa.append(a.numpy())
            out_r.append(r.numpy())
    return aa_to_quat(np.concatenate(out_aa).astype(np.float64)), np.concatenate(out_r)


@dataclass
class Truth:
    quats: np.ndarray   # (W, N, J, 4) local
    gq: np.ndarray      # (W, N, J, 4) global
    pos: np.ndarray     # (W, N, J, 3)
    canon: np.ndarray   # (W, N, J, 3) pos in the window's canonical frame
    known: np.ndarray   # (W, N)


def merged(path, new):
    """`new` with every section it did not score taken from the report at `path`, made with the
    same model files, and each section's command in "commands": a run of some sections brings a
    page made by other runs up to date, and the page says which command made which section."""
    if not path.exists():
        return new
    old = json.loads(path.read_text())
    files = {k: info["sha256"] for k, info in new["models"].items()}
    if {k: info["sha256"] for k, info in old["models"].items()} != files:
        raise SystemExit(f"evaluate: {path} was made with other model files; leave out --merge "
                         f"or write to another --out")
    scored = [s for s in SECTIONS if old.get("settings" if s == "tables" else s)]
    out = dict(old, commands=dict(old.get("commands") or {s: old["command"] for s in scored}),
               timings=dict(old["timings"]), figures=dict(old.get("figures") or {}))
    for section in new["sections"]:
        out["commands"][section] = new["command"]
        out["timings"][f"{section}_s"] = new["timings"][f"{section}_s"]
        if section == "tables":
            out["settings"] = new["settings"]
            out["timings"].update({k: new["timings"][k] for k in ("position_stats_s", "scoring_s",
                                                                   "methods")})
        else:
            out[section] = new[section]
    out["figures"].update(new.get("figures") or {})
    out["sections"] = [s for s in SECTIONS if s in out["commands"]]
    return out


def _nan_to_none(x):
    return None if isinstance(x, float) and math.isnan(x) else x


def score(pred_q, pred_r, truth, skeleton, feet, stats, setting, pop_threshold):
    """Every metric of one method on one setting's windows (also those its table omits)."""
    gq, pos = forward_kinematics(pred_q, pred_r, skeleton)
    known = truth.known
    body = skeleton.body
    pa, ga = M.align_quats(gq, truth.gq)
    b = len(known)
    fs = M.foot_skating(pos, truth.pos, known, feet)
    hips = hip_pair(skeleton)
    canon = M.canonical_positions(pos, setting.context - 1, skeleton.root, hips)
    return {k: _nan_to_none(v) for k, v in {
        "mpjae": M.mpjae(pred_q, truth.quats, known, body),
        "mpjpe": M.mpjpe(pos, truth.pos, known, body),
        "neighbour_l2": M.neighbour_l2(pos, truth.pos, known),
        "npss": M.npss(M.generated_frames(pa, known).reshape(b, setting.gap, -1),
                       M.generated_frames(ga, known).reshape(b, setting.gap, -1)),
        "foot_skating": fs.pred, "foot_skating_gt": fs.gt, "foot_contacts": fs.count,
        "jerk_ratio": M.jerk_ratio(pos, truth.pos, known),
        "pop_rate": M.pop_rate(pos, truth.pos, known, pop_threshold),
        "key_hitch": M.key_hitch(pos, truth.pos, known),
        "l2q": M.l2q(gq, truth.gq, known),
        "l2p": M.l2p(canon, truth.canon, known, *stats[setting.context]),
        "mpjpe_by_frame": [float(x) for x in np.linalg.norm(pos - truth.pos, axis=-1)[
            :, ~known[0]][:, :, body].mean(axis=(0, 2))],
    }.items()}


def position_stats(motion, train_clips, settings, rng_seed=STATS_SEED):
    """L2P's (mean, std) per context length: STATS_WINDOWS training windows of the longest setting
    with that context, in the canonical frame at the last context frame (as the test windows)."""
    sk = motion.skeleton
    out = {}
    for context in sorted({s.context for s in settings}):
        n = context + max(s.gap for s in settings if s.context == context) + 1
        win = window_starts(motion, n, 5)
        win = win[np.isin(win[:, 0], train_clips)]
        if not len(win):
            raise ValueError(f"no training clip has {n} frames for L2P's statistics; use shorter gaps")
        pick = np.random.default_rng(rng_seed).choice(len(win), min(STATS_WINDOWS, len(win)), replace=False)
        q, r = gather_windows(motion, win[np.sort(pick)], n)
        _, pos = forward_kinematics(q, r, sk)
        out[context] = M.position_stats(M.canonical_positions(pos, context - 1, sk.root, hip_pair(sk)))
    return out


def _show(path):
    """A path as the report names it: relative to the repository when it is inside its parent."""
    p = Path(path).resolve()
    return os.path.relpath(p, ROOT) if p.is_relative_to(ROOT.parent) else str(p)


def _model_info(path):
    p = Path(path)
    if not p.is_file():
        return None
    return {"path": _show(p), "bytes": p.stat().st_size,
            "sha256": hashlib.sha256(p.read_bytes()).hexdigest()[:16]}


def splits_all(motion, split, splits):
    """The names of the clips of `split` ("all" or a split's name), unlimited."""
    return motion.names if split == "all" else splits[split]


def score_sections(sections, data, split, whole, test, models, feet, limit):
    """{section: (result, seconds)} of the sections named besides the tables, and the long
    section's figure (None where it did not run). `test` is the split's clips as --limit cuts
    them, `whole` all of them (keys far apart take the first long ones)."""
    sk = test.skeleton
    sources, root, label = clip_sources(data), sk.names[sk.root], f"{_show(data)}, {split} split"

    def long():
        report, figure = evaluate_long(test, sources, models, sk, feet, root)
        return {str(k): v for k, v in report.items()}, figure

    def holds():
        out = {label: evaluate_holds(test, models, sk)}
        for name, (source, part, _) in LIBRARIES.items():
            if Path(source).exists():
                out[name] = evaluate_holds(library_clips(data, source, part, limit), models, sk)
        return out

    runs = {
        "extremes": lambda: evaluate_extremes(test, sources, models, feet, root),
        "other": lambda: evaluate_other(data, clip_sources, models, feet, limit),
        "holds": holds,
        "partial": lambda: dict(evaluate_partial(test, sources, models, sk), limit=limit),
        "sparse": lambda: evaluate_sparse(whole, label, sources, data, clip_sources, models, feet,
                                          limit),
        "hdm05": lambda: evaluate_other(data, clip_sources, models, feet, limit, libraries=HDM05),
        "fps60": lambda: evaluate_rates(test, label, sources, data, clip_sources, models, feet,
                                        limit),
        "variations": lambda: evaluate_variations(test, data, models["sar"], feet, limit)
        if "sar" in models else None,
    }
    out, figure = {}, None
    for section in (s for s in SECTIONS[1:] if s in sections):
        t0 = time.perf_counter()
        if section == "long":
            result, figure = long()
        else:
            result = runs[section]()
        out[section] = (result, time.perf_counter() - t0)
    return out, figure


def evaluate(args, argv):
    t_start = time.perf_counter()
    import torch
    torch.set_num_threads(2)
    data = Path(args.data) if args.data else DEFAULT_DATA
    split = args.split or ("test" if data.resolve() == DEFAULT_DATA.resolve() else "all")
    motion = load_motion(data)
    sk = motion.skeleton
    splits = split_names(motion.names)
    names = splits_all(motion, split, splits)
    names = names[:args.limit] if args.limit else names
    if not names:
        raise SystemExit(f"evaluate: the {split!r} split of {data} has no clips; pass --split all")
    test = motion.subset(names)
    train = set(splits["train"])
    train_clips = [i for i, n in enumerate(motion.names) if n in train] or list(range(len(motion.names)))

    given = args.gap is not None or args.context is not None
    sections = set(args.section or (["long"] if args.long else ["tables"] if given else SECTIONS))
    if "tables" not in sections:
        settings = []
    elif not given:
        settings = [Setting(1, g, "table1") for g in TABLE1_GAPS] + \
                   [Setting(LAFAN_CONTEXT, t, "lafan") for t in LAFAN_TRANSITIONS]
    else:
        settings = [Setting(args.context or 1, g, "table1") for g in (args.gap or TABLE1_GAPS)]

    models, skipped = {}, []
    for kind, path in (("sar", args.sar), ("bert", args.bert)):
        info = _model_info(path)
        if info is None:
            skipped.append(f"{kind}: no model file at {_show(path)}; its rows are omitted")
            continue
        m = load_model(path)
        info["version"] = str(m.version)
        models[kind] = (m, info)

    feet = [j for j, n in enumerate(sk.names) if any(f in n.lower() for f in FOOT_NAMES)]
    t0 = time.perf_counter()
    stats = position_stats(motion, train_clips, settings)
    stats_s = time.perf_counter() - t0

    jobs = {}
    for s in settings:
        win = window_starts(test, s.n, args.stride)
        if not len(win):
            raise SystemExit(f"evaluate: no clip of the split has {s.n} frames for gap {s.gap}")
        jobs[s] = win

    rows = {s: [m for m, (src, *_) in METHODS.items()
                if (s.table == "table1" or m in LAFAN_ROWS) and (src not in ("sar", "bert") or src in models)]
            for s in settings}
    timing = {m: {"seconds": 0.0, "windows": 0} for m in METHODS}
    blender_jobs = {s: w for s, w in jobs.items() if "Blender default (auto-clamped Bezier)" in rows[s]}
    t0 = time.perf_counter()
    blender = blender_fill(test, clip_sources(data), blender_jobs, sk.names[sk.root]) if blender_jobs else {}
    timing["Blender default (auto-clamped Bezier)"] = {"seconds": time.perf_counter() - t0,
                                                       "windows": int(sum(len(w) for w in blender_jobs.values()))}
    results, score_s = {}, 0.0
    figure_setting = next((s for s in settings if s.table == "table1" and s.gap == FIGURE_GAP),
                          next((s for s in settings if s.table == "table1"), None))
    for s in settings:
        q, r = gather_windows(test, jobs[s], s.n)
        known = np.ascontiguousarray(np.broadcast_to(s.known, q.shape[:2]))
        gq, pos = forward_kinematics(q, r, sk)
        truth = Truth(q, gq, pos, M.canonical_positions(pos, s.context - 1, sk.root, hip_pair(sk)), known)
        pop = M.pop_threshold(pos, known)
        results[s] = {}
        if s == figure_setting:  # the window that travels furthest: its motion shows best
            travel = np.linalg.norm((r[:, -1] - r[:, 0])[:, [0, 2]], axis=-1)
            strip_window = int(np.argmax(travel))
            strip = {"Ground truth": truth.canon[strip_window]}
        print(f"evaluate: {s.key}: {len(q)} windows of {s.n} frames", flush=True)
        for m in rows[s]:
            src, arg, *mirrored = METHODS[m]
            t0 = time.perf_counter()
            if src == "baseline":
                pq, pr = BASELINES[arg](q, r, known)
            elif src == "blender":
                pq, pr = blender[s]
            else:
                pq, pr = model_fill(models[src][0], q, r, known, arg, *mirrored)
            if src != "blender":
                timing[m]["seconds"] += time.perf_counter() - t0
                timing[m]["windows"] += len(q)
            t0 = time.perf_counter()
            results[s][m] = score(pq, pr, truth, sk, feet, stats, s, pop)
            score_s += time.perf_counter() - t0
            if s == figure_setting and m in STRIP_METHODS:
                w = slice(strip_window, strip_window + 1)
                strip[m] = M.canonical_positions(forward_kinematics(pq[w], pr[w], sk)[1], 0, sk.root,
                                               hip_pair(sk))[0]
    plain = {k: m for k, (m, _) in models.items()}
    scored, long_figure = score_sections(sections, data, split, motion.subset(splits_all(
        motion, split, splits)), test, plain, feet, args.limit)
    for t in timing.values():
        t["ms_per_window"] = 1000 * t["seconds"] / t["windows"] if t["windows"] else None
    timing = {m: t for m, t in timing.items() if t["windows"]}

    report = {
        "command": "python3 build.py eval" + "".join(" " + shlex.quote(a) for a in argv),
        "data": _show(data), "split": split, "clips": len(test.names),
        "frames": int(len(test.quats)), "stride": args.stride, "limit": args.limit,
        "models": {k: info for k, (_, info) in models.items()}, "skipped": skipped,
        "position_stats": {"windows": STATS_WINDOWS, "seed": STATS_SEED,
                           "split": "train" if splits["train"] else "all"},
        "settings": [{"key": s.key, "table": s.table, "context": s.context, "gap": s.gap, "frames": s.n,
                      "windows": len(jobs[s]), "results": results[s]} for s in settings],
        "sections": [x for x in SECTIONS if x in sections],
        **{x: scored.get(x, (None, 0.0))[0] for x in SECTIONS[1:]},
        "timings": {"total_s": time.perf_counter() - t_start, "position_stats_s": stats_s,
                    "scoring_s": score_s, "methods": timing,
                    **{f"{x}_s": scored.get(x, (None, 0.0))[1] for x in SECTIONS[1:]}},
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seconds = report["timings"]["total_s"]
    if args.merge:
        report = merged(out / "results.json", report)
    if figure_setting is not None:
        report["figures"] = write_figures(out, results[figure_setting], figure_setting, strip,
                                          names[int(jobs[figure_setting][strip_window][0])],
                                          int(jobs[figure_setting][strip_window][1]))
    if long_figure is not None:
        report.setdefault("figures", {})["long"] = write_long_figure(out, long_figure)
    if report.get("variations"):
        picture = write_variations_figure(out, report["variations"])
        if picture:
            report.setdefault("figures", {})["variations"] = picture
    (out / "results.json").write_text(json.dumps(report, indent=1) + "\n")
    (out / "RESULTS.md").write_text(render(report))
    print(f"evaluate: {len(test.names)} clips in {seconds:.1f} s -> "
          f"{out / 'results.json'}, {out / 'RESULTS.md'}")
    return report


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    p = argparse.ArgumentParser(description="Evaluate every method; write results.json and RESULTS.md.")
    p.add_argument("--data", help=f"folder or zip of BVH clips (default {os.path.relpath(DEFAULT_DATA, ROOT)})")
    p.add_argument("--gap", type=int, nargs="+", help="generated frames per window (default: full report)")
    p.add_argument("--context", type=int, help="known frames at the start of each window (default 1)")
    p.add_argument("--split", choices=[*SPLITS, "all"],
                   help="clips to score (default: test for the default data, all otherwise)")
    p.add_argument("--limit", type=int,
                   help="only the first N clips of the split (and of each other library)")
    p.add_argument("--long", action="store_true",
                   help="only the long-sequence setting (whole clips, a key every 15/30/60 frames)")
    p.add_argument("--section", action="append", choices=SECTIONS,
                   help="score only this section (repeatable): tables (Table 1 and LaFAN1), long, "
                        "extremes (keys at the motion's extremes), other (other libraries and rigs), holds, partial (keys on some bones "
                        "only), sparse (a key every 120 and 240 frames), hdm05 (the HDM05 test "
                        "split), fps60 (60 fps scenes beside 30), variations (8 seeds of the "
                        "same keys); default all")
    p.add_argument("--stride", type=int, default=20, help="frames between window starts")
    p.add_argument("--sar", default=str(DEFAULT_MODEL), help="SAR TorchScript file")
    p.add_argument("--bert", default=str(DEFAULT_BERT), help="BERT-like TorchScript file")
    p.add_argument("--out", default=str(ROOT / "docs"), help="folder for results.json and RESULTS.md")
    p.add_argument("--merge", action="store_true",
                   help="keep the sections of --out's results.json that this run does not score "
                        "(same model files); the page names each section's command")
    args = p.parse_args(argv)
    for name in ("gap", "limit", "stride", "context"):
        v = getattr(args, name)
        if v is not None and min(np.atleast_1d(v)) < 1:
            p.error(f"--{name} must be at least 1, got {v}")
    return evaluate(args, argv)


if __name__ == "__main__":
    main()
