"""The animator's case: whole test clips with a key every K frames, filled as the add-on fills
them (sar_addon.core.pipeline) beside the windowings that lost to it (ablation_windows), and
scored on accuracy, smoothness and the feet. Part of `build.py eval`; docs/METRICS.md.
"""
import contextlib

import numpy as np

from model.eval import metrics as M
from model.eval.ablation_windows import fill_ablation
from sar_addon.core import pipeline, sequence
from sar_addon.core.models import DEFAULT_GRAPH, SlerpModel, TorchModel
from sar_addon.core.rotations import aa_to_quat, quat_to_aa
from sar_addon.core.skeleton import forward_kinematics

KEY_EVERY = (15, 30, 60)
CHAINED_CONTEXT = 10  # the chained row: the key and the 9 generated frames before it
FIGURE_KEY_EVERY = 30
FIGURE_JOINTS = ("Hips", "Hand_L", "Toes_R")
SPAN_ROW = 3  # gaps per window in the row that gives each window the gaps on either side
# Row label -> (model kind, graph, context frames, gaps per window, key windows, second pass's
# frames around a gap[, "foot lock"]); None for Blender's own interpolation. The add-on's own
# windows (ADDON) are filled and finished by its pipeline, Foot Lock where the row says so; the
# others are windowings that lost to it (ablation_windows), scored as the model leaves them.
ADDON = (1, 1, False, sequence.AROUND)
METHODS = {
    "Blender default (auto-clamped Bezier)": None,
    "SLERP": ("slerp", "pipeline", *ADDON),
    "BERT-like (full attention)": ("bert", "parallel", *ADDON),
    "SAR (ours)": ("sar", DEFAULT_GRAPH, *ADDON),
    "SAR + foot lock": ("sar", DEFAULT_GRAPH, *ADDON, "foot lock"),
    "SAR: a frame a step (the pipeline)": ("sar", "pipeline", *ADDON),
    "SAR: each gap alone, no second pass": ("sar", DEFAULT_GRAPH, 1, 1, False, 0),
    "SAR: key windows, no second pass": ("sar", DEFAULT_GRAPH, 1, 1, True, 0),
    "SAR: the previous frames as context": ("sar", DEFAULT_GRAPH, CHAINED_CONTEXT, 1, False, 0),
    f"SAR: {SPAN_ROW} gaps per window": ("sar", DEFAULT_GRAPH, 1, SPAN_ROW, False, 0),
}


def clip_keys(length, every):
    """Keys at 0, K, 2K, ... inside a clip of `length` frames; the frames after the last are not
    filled, as in the add-on's "every Nth frame". None when fewer than two keys fit."""
    keys = np.arange(0, length, every)
    return keys if len(keys) >= 2 else None


def addon_fill(model, quats, roots, keys, graph, fps=M.FPS):
    """Each clip's keys (frames 0..keys[-1] of quats, roots, at `fps`) as the add-on's pipeline
    reads them, and the model's fill of them before it is finished: (clips, [(quats, root)])."""
    clips = [pipeline.Clip(k, q[k], r[k]) for q, r, k in zip(quats, roots, keys)]
    return clips, pipeline.generate(model, clips, fps=fps, graph=graph)


def finished(model, clips, fills, foot_lock=False, fps=M.FPS):
    """`addon_fill`'s fills finished as the add-on finishes them."""
    return [pipeline.finish(model, c, q, r, fps=fps, foot_lock=foot_lock)
            for c, (q, r) in zip(clips, fills)]


def ablation_fill(model, quats, roots, keys, graph, context=1, span=1, overlap=False):
    """Each clip's frames 0..keys[-1] filled from its keys by a windowing that lost to the
    add-on's (ablation_windows), unfinished."""
    chains = [(quat_to_aa(q[k]).astype(np.float32), r[k].astype(np.float32), k)
              for q, r, k in zip(quats, roots, keys)]
    out = fill_ablation(model, chains, graph=graph, context=context, span=span, overlap=overlap)
    return [(aa_to_quat(a), t) for a, t in out]


def method_fills(how, model, quats, roots, keys, cache, fps=M.FPS):
    """A row's fills [(quats, root)] (`how`: a METHODS entry), the model run once per windowing
    in `cache`; the add-on's windows at the clips' `fps`, the others at the model's."""
    if how[2:6] != ADDON:
        if how[:6] not in cache:
            cache[how[:6]] = ablation_fill(model, quats, roots, keys, *how[1:5])
        return cache[how[:6]]
    if how[:2] not in cache:
        cache[how[:2]] = addon_fill(model, quats, roots, keys, how[1], fps)
    return finished(model, *cache[how[:2]], how[6:] == ("foot lock",), fps)


def padded(seqs, n):
    """(B, n, ...) with NaN after each sequence's end, for metrics over unequal clips."""
    out = np.full((len(seqs), n) + seqs[0].shape[1:], np.nan)
    for i, s in enumerate(seqs):
        out[i, :len(s)] = s
    return out


def padded_known(lengths, keys, n):
    """(B, n) True on each sequence's keys and on the padding after its `lengths` frames."""
    known = np.ones((len(lengths), n), dtype=bool)
    for i, (m, k) in enumerate(zip(lengths, keys)):
        known[i, :m] = False
        known[i, k] = True
    return known


def score(pred_pos, gt_pos, known, skeleton, feet, threshold, every, walks=None, fps=M.FPS):
    """One method's row: pred_pos/gt_pos (B, N, J, 3) NaN-padded at `fps`, known (B, N) True on
    keys and padding; the feet against the floor each clip's keys stand on
    (metrics.capture_floor), the steps (recall and precision) of the clips marked in `walks` (B,)
    bool, their window as long in seconds at any rate. NPSS, over gaps of one length, needs keys
    `every` frames (None: keys placed otherwise, no NPSS)."""
    body = skeleton.body
    b, n = known.shape
    gaps = [(i, s) for i in range(b) for s in range(0, n - every, every)
            if known[i, s] and known[i, s + every] and np.isfinite(gt_pos[i, s + every]).all()] \
        if every else []
    cut = lambda x: np.stack([x[i, s + 1:s + every] for i, s in gaps]).reshape(len(gaps), every - 1, -1)
    fs = M.foot_skating(pred_pos, gt_pos, known, feet, fps)
    toes = [j for j in feet if "toe" in skeleton.names[j].lower()] or list(feet)
    floor = M.capture_floor(gt_pos, known, toes)
    low, low_gt = (M.below_floor(p, known, toes, floor) for p in (pred_pos, gt_pos))
    floating, floating_gt = (M.floating_toes(p, gt_pos, known, toes, floor) for p in (pred_pos, gt_pos))
    steps = precision = M.Steps(None, 0, 0)
    if walks is not None and np.any(walks):
        w = np.asarray(walks, dtype=bool)
        step = (pred_pos[w], gt_pos[w], known[w], toes, floor[w], M.LIFT_HEIGHT,
                round(M.STEP_WINDOW * fps / M.FPS))
        steps, precision = M.step_share(*step), M.step_precision(*step)
    return {
        "mpjpe": M.mpjpe(pred_pos, gt_pos, known, body),
        "npss": M.npss(cut(pred_pos[:, :, body]), cut(gt_pos[:, :, body])) if gaps else None,
        "jerk_ratio": M.jerk_ratio(pred_pos, gt_pos, known),
        "pop_rate": M.pop_rate(pred_pos, gt_pos, known, threshold),
        "key_hitch": M.key_hitch(pred_pos, gt_pos, known),
        "foot_skating": fs.pred, "foot_skating_gt": fs.gt,
        "skating_own": M.foot_skating_own(pred_pos, known, toes, fps),
        "skating_own_gt": M.foot_skating_own(gt_pos, known, toes, fps),
        "skating_floor": M.floor_skating(pred_pos, known, toes, floor, fps),
        "skating_floor_gt": M.floor_skating(gt_pos, known, toes, floor, fps),
        "below_depth": low.depth, "below_share": low.share,
        "below_depth_gt": low_gt.depth, "below_share_gt": low_gt.share,
        "floating_share": floating.share, "floating_height": floating.height,
        "floating_height_gt": floating_gt.height, "floating_contacts": floating.count,
        "steps": steps.share, "steps_count": steps.count,
        "steps_precision": precision.share, "steps_lifts": precision.count,
    }


def regular(test):
    """The keys of clip c of `test` a key every K frames (clip_keys): evaluate_long's default."""
    lengths = np.diff(test.starts)
    return lambda c, every: clip_keys(lengths[c], every)


def blender_fills(test, sources, root_joint, key_every=KEY_EVERY, placement=None):
    """Blender's default fill of every clip for every K, importing each clip once:
    {K: {clip: (quats, root)}} over frames 0..last key; keys where `placement(c, K)` puts
    them (by default `regular`)."""
    from model.eval.blender_baseline import blender_default_fill, extracted
    lengths = np.diff(test.starts)
    placement = placement or regular(test)
    out = {every: {} for every in key_every}
    for c, name in enumerate(test.names):
        keys = {e: placement(c, e) for e in key_every}
        keys = {e: k for e, k in keys.items() if k is not None}
        if not keys:
            continue
        masks = []
        for k in keys.values():
            masks.append(np.zeros(lengths[c], dtype=bool))
            masks[-1][k] = True
        path, member = sources[name]
        with extracted(path, member) if member else contextlib.nullcontext(str(path)) as f:
            q, r = blender_default_fill(f, [(0, m) for m in masks], root_joint)
        for i, (e, k) in enumerate(keys.items()):
            out[e][c] = (q[i, :k[-1] + 1], r[i, :k[-1] + 1])
    return out


def is_walk(name):
    """The clips whose steps are counted (docs/METRICS.md, "Steps"): Bandai's walks by name."""
    return "walk" in name.lower()


def evaluate_long(test, sources, models, skeleton, feet, root_joint, log=print,
                  key_every=KEY_EVERY, methods=METHODS, blender=None, walks=is_walk,
                  by_clip=False, placement=None, fps=M.FPS):
    """{K: {"clips", "frames", "results": {method: row}}} and the figure's curves.

    `models` maps "sar"/"bert" to TorchScript modules (missing ones skip their rows); `sources`
    maps clip names to BVH files for Blender's baseline (model.evaluate.clip_sources), unless
    `blender` gives its fills ({K: {clip: (quats, root)}}); `walks(name)` picks the clips whose
    steps are counted. `by_clip` adds each method's MPJPE on each clip ("mpjpe_by_clip").
    `placement(c, K)` gives clip c's keys for K (by default `regular`: a key every K frames).
    `fps` is the clips' rate, at which the add-on's pipeline fills and the feet are scored."""
    lengths = np.diff(test.starts)
    uneven = placement is not None
    placement = placement or regular(test)
    blender = blender or blender_fills(test, sources, root_joint, key_every, placement)
    wrapped = {k: TorchModel(m) for k, m in models.items()}
    wrapped["slerp"] = SlerpModel()
    report, figure = {}, None
    for every in key_every:
        clips = [c for c in range(len(lengths)) if placement(c, every) is not None]
        if not clips:  # no clip is long enough for two keys
            continue
        keys = [placement(c, every) for c in clips]
        quats = [test.quats[test.starts[c]:test.starts[c] + k[-1] + 1] for c, k in zip(clips, keys)]
        roots = [test.root[test.starts[c]:test.starts[c] + k[-1] + 1] for c, k in zip(clips, keys)]
        n = max(len(q) for q in quats)
        known = padded_known([len(q) for q in quats], keys, n)
        gt_pos = padded([forward_kinematics(q, r, skeleton)[1] for q, r in zip(quats, roots)], n)
        threshold = M.pop_threshold(gt_pos, known)
        rows, curves, fills = {}, {}, {}  # fills: one model run per (kind, graph, windows)
        log(f"evaluate: long sequences, key every {every}: {len(clips)} clips, "
            f"{sum(len(q) for q in quats)} frames", flush=True)
        walking = np.array([walks(test.names[c]) for c in clips])
        for label, how in methods.items():
            if how is None:
                filled = [blender[every][c] for c in clips]
            elif how[0] in wrapped:
                filled = method_fills(how, wrapped[how[0]], quats, roots, keys, fills, fps)
            else:
                continue
            pos = padded([forward_kinematics(q, r, skeleton)[1] for q, r in filled], n)
            rows[label] = score(pos, gt_pos, known, skeleton, feet, threshold,
                                None if uneven else every, walking, fps)
            curves[label] = pos
        report[every] = {"clips": len(clips), "frames": int(sum(len(q) for q in quats)),
                         "results": rows}
        if by_clip:
            report[every]["mpjpe_by_clip"] = {
                m: {test.names[c]: M.mpjpe(p[i:i + 1], gt_pos[i:i + 1], known[i:i + 1],
                                           skeleton.body) for i, c in enumerate(clips)}
                for m, p in curves.items()}
        if every == FIGURE_KEY_EVERY:
            pick = int(np.argmax([len(q) for q in quats]))
            figure = {"clip": test.names[clips[pick]], "keys": keys[pick],
                      "frames": len(quats[pick]), "truth": gt_pos[pick, :len(quats[pick])],
                      "methods": {m: p[pick, :len(quats[pick])] for m, p in curves.items()}}
    return report, figure
