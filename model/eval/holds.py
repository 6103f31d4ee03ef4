"""Holds: an animator keys one pose twice to hold it. In each clip with a key every HOLD_EVERY
frames, the pose of the middle key is held for HOLD_EVERY frames (keyed again there, the clip
going on as captured after it), each method fills the clip as in the long-sequence setting, and
the hold's drift is the largest distance any joint moves from the held pose between its two keys,
in millimetres. Part of `build.py eval`; see docs/METRICS.md.
"""
import tempfile
from pathlib import Path

import numpy as np

from model.eval import long_sequences as L
from model.eval import metrics as M
from sar_addon.core.models import SlerpModel, TorchModel
from sar_addon.core.bvh import BVH, write_bvh
from sar_addon.core.skeleton import forward_kinematics

HOLD_EVERY = 30
DRIFT_LIMIT_MM = 2.0  # issue 25: no joint further than 2 mm from the held pose
ROWS = ("Blender default (auto-clamped Bezier)", "SLERP", "BERT-like (full attention)",
        "SAR (ours)", "SAR + foot lock")
_POS = ("Xposition", "Yposition", "Zposition")
_ROT = ("Zrotation", "Xrotation", "Yrotation")


def with_hold(quats, root, every=HOLD_EVERY):
    """(quats, root, keys, first): the clip with the pose of its middle key repeated `every`
    frames after it (a hold from key `first` to key first + every), keys every `every` frames
    over it; None when the clip has fewer than three keys (no gap on either side of a hold)."""
    keys = L.clip_keys(len(root), every)
    if keys is None or len(keys) < 3:
        return None
    first = int(keys[len(keys) // 2])
    order = np.concatenate([np.arange(first + 1), np.full(every, first),
                            np.arange(first + 1, len(root))])
    q, r = np.asarray(quats, dtype=np.float64)[order], np.asarray(root, dtype=np.float64)[order]
    return q, r, L.clip_keys(len(r), every), first


def canonical_file(path, quats, root, skeleton):
    """Write a motion on the canonical skeleton as a BVH file (centimetres, ZXY) for Blender."""
    chans = [(_POS + _ROT) if j == skeleton.root else _ROT for j in range(len(skeleton.names))]
    pos = np.broadcast_to(skeleton.offsets * 100.0, root.shape[:1] + skeleton.offsets.shape).copy()
    pos[:, skeleton.root] = root * 100.0
    write_bvh(path, BVH(list(skeleton.names), skeleton.parents, skeleton.offsets * 100.0, chans,
                        {}, 1.0 / M.FPS, quats, pos))


def drift_mm(pos, first, every=HOLD_EVERY):
    """The largest distance (mm) any joint of `pos` (N, J, 3) gets from its pose at frame `first`
    on the frames strictly between first and first + every."""
    return float(np.linalg.norm(pos[first + 1:first + every] - pos[first], axis=-1).max() * 1000)


def evaluate_holds(test, models, skeleton, log=print):
    """{"clips", "results": {method: {"drift_max_mm", "drift_mean_mm", "over_limit", "mpjpe"}}}:
    a hold in each clip of `test` with three keys or more; "mpjpe" is over the frames outside the
    hold, against the clip with its hold."""
    from model.eval.blender_baseline import blender_default_fill
    clips = [h for c in range(len(test.names))
             if (h := with_hold(*test.clip(c))) is not None]
    log(f"evaluate: holds: {len(clips)} clips", flush=True)
    if not clips:
        return {"clips": 0, "results": {}}
    wrapped = {k: TorchModel(m) for k, m in models.items()}
    wrapped["slerp"] = SlerpModel()
    quats, roots = [c[0] for c in clips], [c[1] for c in clips]
    keys = [c[2] for c in clips]
    fills = {}
    with tempfile.TemporaryDirectory() as tmp:
        blender = []
        for i, (q, r, k, _) in enumerate(clips):
            path = Path(tmp) / f"hold_{i}.bvh"
            canonical_file(path, q, r, skeleton)
            known = np.isin(np.arange(len(r)), k)
            bq, br = blender_default_fill(str(path), [(0, known)], skeleton.names[skeleton.root])
            blender.append((bq[0, :k[-1] + 1], br[0, :k[-1] + 1]))
    rows = {}
    for label in ROWS:
        how = L.METHODS[label]
        if how is None:
            filled = blender
        elif how[0] in wrapped:
            filled = L.method_fills(how, wrapped[how[0]], [q[:k[-1] + 1] for q, k in
                                                           zip(quats, keys)],
                                    [r[:k[-1] + 1] for r, k in zip(roots, keys)], keys, fills)
        else:
            continue
        drifts, errs, counts = [], [], []
        for (fq, fr), (q, r, k, first) in zip(filled, clips):
            n = k[-1] + 1
            pos = forward_kinematics(fq, fr, skeleton)[1]
            truth = forward_kinematics(q[:n], r[:n], skeleton)[1]
            drifts.append(drift_mm(pos, first))
            known = np.isin(np.arange(n), k)
            known[first:first + HOLD_EVERY] = True
            errs.append(M.mpjpe(pos[None], truth[None], known[None], skeleton.body))
            counts.append((~known).sum())
        drifts = np.array(drifts)
        rows[label] = {"drift_max_mm": float(drifts.max()), "drift_mean_mm": float(drifts.mean()),
                       "over_limit": float((drifts > DRIFT_LIMIT_MM).mean()),
                       "mpjpe": float(np.average(errs, weights=counts))}
    return {"clips": len(clips), "results": rows}
