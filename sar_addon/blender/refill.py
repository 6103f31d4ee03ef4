"""Refill only what changed: a fill leaves on its action (a custom property, so it survives saving
and undo takes it back with the keys) a hash of what each gap's fill read (gap_hashes) and a
checksum of the keys it wrote (frame_sums); the next fill of that action fills again only the
gaps whose hash differs or whose generated keys were changed or removed since (dirty), and
leaves every other gap's keys alone. A changed generated frame is a pose the animator set (Blender
keeps a key's GENERATED type when a key is inserted over it, so only its checksum tells): it
becomes a key.
"""
import hashlib
import json
import os
import time

import bpy
import numpy as np

from . import fcurves, fill, seeds
from ..core import variation
from ..core.frames import among, consecutive_runs
from .controls import open_rig
from .fcurves import KEY_TYPES

MEMORY = "sar_fill"  # the action's custom property
REACH = 1  # keys on either side of a gap beyond its own that its fill reads (see above)


def options_hash(model, **options):
    """The model (file and its time) and the options a fill ran with, as one string."""
    path = getattr(model, "path", "")
    mtime = os.stat(path).st_mtime if path and os.path.isfile(path) else None
    text = json.dumps([model.version, str(path), mtime, options], sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()


def gap_hashes(seen, seen_vals, options, gap_seeds=None):
    """Per gap of the chain of `seen` frames (gap i: seen[i]..seen[i + 1]), the hash of what its
    fill reads: `options`, its seed (`gap_seeds`, where not 0) and the frames and values (per
    bone (F, C)) of seen[i - REACH] to seen[i + 1 + REACH]."""
    vals = np.ascontiguousarray(np.concatenate(seen_vals, axis=1), dtype=np.float64)
    seen = np.asarray(seen, dtype=np.int64)
    out = []
    for i in range(len(seen) - 1):
        lo, hi = max(0, i - REACH), min(len(seen), i + 2 + REACH)
        h = hashlib.sha1(options.encode())
        if gap_seeds is not None and gap_seeds[i]:
            h.update(f"seed {gap_seeds[i]}".encode())
        h.update(seen[lo:hi].tobytes())
        h.update(vals[lo:hi].tobytes())
        out.append(h.hexdigest())
    return out


def frame_sums(curves, frames):
    """Per frame of `frames`, a checksum of the keys there over `curves` (each curve's keys as
    (times, values) arrays), (F, 2): a sum of their values weighted by curve, and their count."""
    frames = np.asarray(frames)
    out = np.zeros((len(frames), 2))
    for c, (times, values) in enumerate(curves):
        if not len(times):
            continue
        i = np.clip(np.searchsorted(times, frames - 1e-3), 0, len(times) - 1)
        hit = np.abs(times[i] - frames) < 1e-3
        out[:, 0] += np.where(hit, values[i], 0.0) * (1.0 + 0.618034 * c)
        out[:, 1] += hit
    return out


def recall(action):
    """{(first key, last key): (hash, frames, checksums)} of the gaps the last fills wrote."""
    stored = action.get(MEMORY) if action is not None else None
    out = {}
    for name, gap in (stored or {}).items():
        a, b = (int(x) for x in name.split(":"))
        out[a, b] = (str(gap["hash"]), np.asarray(gap["frames"], int),
                     np.asarray(gap["sums"], dtype=np.float64).reshape(-1, 2))
    return out


def remember(action, gaps):
    """Store `gaps` {(first key, last key): (hash, frames, checksums)}, dropping the stored gaps
    that overlap one of them."""
    stored = action.get(MEMORY)
    keep = {k: v for k, v in recall(action).items()
            if not any(k[0] < b and a < k[1] for a, b in gaps)} if stored else {}
    keep.update(gaps)
    action[MEMORY] = {f"{a}:{b}": {"hash": h, "frames": [int(f) for f in frames],
                                   "sums": [float(s) for s in np.ravel(sums)]}
                      for (a, b), (h, frames, sums) in sorted(keep.items())}


DRAFTED = "drafted"  # the hash of gaps written by a fill that no refill trusts (a draft)


def mark(rig, gaps):
    """Remember `gaps` [(first key, last key)] of rig's action as DRAFTED, with the checksums of
    their keys as they are now: the next refill fills them again, and does not take the keys a
    draft wrote there for poses the animator set (edited_frames)."""
    spans = [np.arange(a + 1, b) for a, b in gaps]
    sums = np.split(frame_sums(_curves(rig, written=True), np.concatenate(spans)),
                    np.cumsum([len(f) for f in spans])[:-1])
    remember(rig.obj.animation_data.action,
             {(int(a), int(b)): (DRAFTED, f, s) for (a, b), f, s in zip(gaps, spans, sums)})


def current_sums(memory, curves):
    """{gap: frame_sums now} for every remembered gap, in one pass over the curves."""
    if not memory:
        return {}
    frames = np.concatenate([m[1] for m in memory.values()])
    now = frame_sums(curves, frames)
    cuts = np.cumsum([len(m[1]) for m in memory.values()])[:-1]
    return dict(zip(memory, np.split(now, cuts)))


def edited_frames(memory, now):
    """Generated frames whose keys the animator changed since they were written (a checksum that
    differs where as many keys are there as were written): new key poses. `now`: current_sums."""
    out = [m[1][(now[g][:, 1] == m[2][:, 1]) & (now[g][:, 0] != m[2][:, 0])]
           for g, m in memory.items()]
    return np.concatenate(out) if out else np.zeros(0, int)


def dirty(memory, keys, hashes, now):
    """Indices of the gaps between `keys` (gap i: keys[i]..keys[i + 1], hashes[i]) to fill: those
    not remembered, remembered with another hash, or whose generated keys changed (`now`:
    current_sums)."""
    out = []
    for i, (a, b) in enumerate(zip(keys[:-1], keys[1:])):
        gap = memory.get((int(a), int(b)))
        if gap is None or gap[0] != hashes[i] or not np.array_equal(now[int(a), int(b)], gap[2]):
            out.append(i)
    return out


def _curves(rig, written=False):
    """Every mapped F-curve's keys as (times, values), in one fixed order (fcurves.read_keys: inside
    fcurves.reading, the reads that the fill itself then uses). `written`: the curves as a fill
    has just written them, their frames and values read alone (a checksum needs no key types)."""
    out = []
    for fc in sorted(fcurves.bone_curves(rig), key=lambda fc: (fc.data_path, fc.array_index)):
        times, values = (fcurves.key_co(fc.keyframe_points).T if written
                         else fcurves.read_keys(rig, fc)[:2])
        out.append((times.astype(np.float64), values.astype(np.float64)))
    return out


def _promote(rig, frames):
    """Type the generated keys at `frames` as the animator's (KEYFRAME): poses they set."""
    fcurves.stale(rig)  # `reading` read them as generated
    for fc in fcurves.bone_curves(rig):
        times = fcurves.key_times(fc, generated=True)
        mine = fcurves.is_generated(fc) & among(np.round(times), frames)
        if mine.any():
            types = np.empty(len(times), dtype=np.int32)
            fc.keyframe_points.foreach_get("type", types)
            types[mine] = KEY_TYPES.index("KEYFRAME")
            fc.keyframe_points.foreach_set("type", types)


def refill_action(obj, **options):
    """refill_steps run to the end on this thread: the FillResult."""
    return fill.run_steps(refill_steps(obj, **options))


def seed_runs(runs, gap_seeds):
    """`runs` [(first, last) gap] cut where the gaps' seeds change: a fill takes one seed."""
    out = []
    for g0, g1 in runs:
        for g in range(g0, g1 + 1):
            if g == g0 or gap_seeds[g] != gap_seeds[g - 1]:
                out.append([g, g])
            else:
                out[-1][1] = g
    return out


def refill_steps(obj, *, model, fps=None, timings=None, seed=None, **options):
    """fill.fill_steps of every gap between obj's keys (its keyed frames but the generated
    ones), recomputing only the gaps whose inputs changed since the fills remembered on the
    action (see above): each run of such gaps is filled as a range, which sees the keys beside
    it, and the others keep their keys bit for bit. With Key Reduction, a Step other than 1 or
    no memory every gap is filled (and remembered, where the keys are one a frame). Yields as
    fill_steps does; returns the FillResult, `windows` counting the gaps filled; `timings` gets
    the seconds per phase. `seed` fills every gap with that variation; None, each gap with the
    seed stored for it (seeds; a gap changed since takes its old gap's, a new one 0)."""
    if fps is None:
        fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    spent = {"check": 0.0}
    start = time.perf_counter()
    rig = open_rig(obj, model, options.get("bones_map"), options.get("bake", False))
    action = obj.animation_data.action
    incremental = options.get("tolerance") is None and options.get("step", 1) == 1
    memory = recall(action) if incremental else {}
    with fcurves.reading(rig):  # its reads serve the fills below until the first one writes
        now = current_sums(memory, _curves(rig))  # promoting a key changes its type alone
        edited = edited_frames(memory, now)
        if len(edited):
            _promote(rig, edited)
        keys = fill.key_frames(rig, keyframes="KEYED")
        values = rig.sample(keys.astype(np.float64))
        ohash = options_hash(model, fps=fps,
                             **{k: v for k, v in options.items() if k != "progress"})
        kept = seeds.stored(action)
        gap_seeds = [variation.seed_at(kept, int(a), int(b)) if seed is None else seed
                     for a, b in zip(keys[:-1], keys[1:])]
        hashes = gap_hashes(keys, values, ohash, gap_seeds)
        todo = dirty(memory, keys, hashes, now) if memory else list(range(len(keys) - 1))
        # a fill runs from whole-pose key to whole-pose key (fill.knowledge): the gaps between
        # them that hold a changed gap between keyed frames are filled again
        poses = fill.knowledge(rig, keys, options.get("only")).keys
        within = np.searchsorted(poses, keys[:-1], side="right") - 1  # each keyed gap's pose gap
        spent["check"] = time.perf_counter() - start
        result = fill.FillResult(keys=poses.tolist(), written=0, windows=len(todo),
                                 bones=len(rig.bones))
        pose_seeds = [gap_seeds[int(np.searchsorted(keys, p))] for p in poses[:-1]]
        runs = seed_runs(consecutive_runs(sorted({int(within[g]) for g in todo})), pose_seeds)
        whole = runs == [[0, len(poses) - 2]]
        for g0, g1 in runs:
            done = {}
            res = yield from fill.fill_steps(
                obj, model=model, fps=fps, timings=done, keyframes="KEYED",
                frame_range=None if whole else (poses[g0], poses[g1 + 1]), rig=rig,
                seed=pose_seeds[g0], **options)
            result.written += res.written
            result.generated_keys += res.generated_keys
            for k, v in done.items():
                spent[k] = spent.get(k, 0.0) + v
    if incremental and todo:
        start = time.perf_counter()
        spans = [np.arange(keys[i] + 1, keys[i + 1]) for i in todo]
        sums = np.split(frame_sums(_curves(rig, written=True), np.concatenate(spans)),
                        np.cumsum([len(f) for f in spans])[:-1])
        remember(action, {(int(keys[i]), int(keys[i + 1])): (hashes[i], f, s)
                          for i, f, s in zip(todo, spans, sums)})
        spent["check"] += time.perf_counter() - start
    if timings is not None:
        timings.update(spent)
    return result
