"""Interactive speed of the add-on's fill in bpy, end to end, for this code and for the previous
release's (PREVIOUS, checked out into a temporary git worktree), measured in the same run, each
group of figures in a process of its own so that its peak memory is its own (the small figures
over rounds in which the codes take turns, each figure from its fastest round):

    python model/tools/bench_fill.py --root DIR --model PATH --json OUT [--quick] [--only big]

Figures, on the demo rig with a key every 31 frames and the panel's defaults (Foot Lock on),
in final quality and, where the code has core.quality, in draft: a lone 30-frame gap (fill_action:
total and its read / model / convert / write stages, median of REPS fills); a refill after one
key of a 3,000-frame action is changed (refill_action, median over EDITS keys; a code without
refill fills the whole action again); the draft's update during a drag (the key moved again and
the gaps beside it drafted, draft.fill_beside, with the model stage of the same two gaps); 3,000
and 30,000 frames filled at once, the final fill through the background path where the code has
one (background.FillJob ticked as the operator's timer ticks it, with the main thread's longest
stall and the progress it saw), with the process's peak memory above bpy's own. `bench.run_all`
runs it and bench_report renders the table; `demo_rig` is both benches' rig.
"""
import argparse
import hashlib
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PREVIOUS = "7dc75dc"  # the previous release: v21 on the pairs graph, before the draft tier
ROOT = Path(__file__).resolve().parents[2]
# rounds: the small figures' processes, the two codes taking turns, each figure from the round
# where it was fastest: this VM's speed drifts by up to 2 x within minutes, which one process
# after the other would read as a difference between the codes
SIZES = {"full": dict(reps=10, edits=3, refill=3000, big=(3000, 30000), rounds=2),
         "quick": dict(reps=1, edits=1, refill=124, big=(60, 120), rounds=1)}
GAP = 30
STAGES = ("read", "model", "convert", "write", "check")
# what a process reports that no round changes: bpy's memory, the background tick, and which
# model file the code's figures were measured with
ONCE = ("rss_bpy_mib", "tick", "model_version", "model_sha256")


def tiers(root, model, model_path, load_model):
    """{quality: (model, fill options)} the root's code fills in: "final" and, where it has
    core.quality, "draft" (quality.choose's model file and graph), and its background and draft
    modules (or None where it has none)."""
    out = {"final": (model, {})}
    try:
        from sar_addon.core import quality
        from sar_addon.blender import background, draft
    except ImportError:  # a release before the draft tier and the background fill
        return out, None, None
    path, graph = quality.choose("draft", model_path, None)
    out["draft"] = (model if Path(path) == Path(model_path) else load_model(path), {"graph": graph})
    return out, background, draft


def _modules(root):
    """bpy, the root's fill module, its refill module (or None) and its load_model."""
    sys.path.insert(0, str(root))
    import bpy
    try:
        from sar_addon.blender import fill
    except ImportError:  # the layout before the add-on's core/blender/ui folders
        from sar_addon import fill
    try:
        from sar_addon.blender import refill
    except ImportError:
        refill = None
    try:
        from sar_addon.core.models import load_model
    except ImportError:  # before core.models: the fill module had it
        load_model = fill.load_model
    return bpy, fill, refill, load_model


def _peak_mib():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _rss_mib():
    import os
    return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def demo_rig(n_keys, every):
    """The demo's canonical-skeleton armature in a fresh scene, keyed at 1, 1 + every, ... with
    the demo's key poses in turn, walking forward."""
    import contextlib
    import io
    import addon_utils
    import bpy
    from model.tools.canonical import canonical_bvh
    from model.tools.demo import key_poses
    from sar_addon.blender.fcurves import channelbag
    from sar_addon.core.bvh import write_bvh
    q, r = key_poses()
    idx = np.arange(n_keys) % len(q)
    root = r[idx] + np.outer(np.arange(n_keys) // len(q), [0.0, 0.0, r[-1, 2] - r[0, 2] + 0.3])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("io_anim_bvh", default_set=True)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "keys.bvh"
        write_bvh(path, canonical_bvh(q[idx], root * 100.0))
        with contextlib.redirect_stdout(io.StringIO()):
            bpy.ops.import_anim.bvh(filepath=str(path), rotate_mode="NATIVE", global_scale=0.01,
                                    frame_start=1, use_fps_scale=False, update_scene_fps=True)
    obj = bpy.context.object
    for fc in channelbag(obj).fcurves:
        co = np.empty(2 * len(fc.keyframe_points), np.float32)
        fc.keyframe_points.foreach_get("co", co)
        co[0::2] = 1 + every * np.arange(len(co) // 2)
        fc.keyframe_points.foreach_set("co", co)
        fc.update()
    return obj


def _timed_fill(fill, obj, model, **kwargs):
    """A fill from cold: the windows the model filled before are forgotten (TorchModel.fill
    keeps them, and every demo rig has the same keys)."""
    getattr(model, "windows", {}).clear()
    spent = {}
    t = time.perf_counter()
    fill.fill_action(obj, model=model, timings=spent, foot_lock=True, **kwargs)
    spent["total"] = time.perf_counter() - t
    return spent


def _median(runs):
    return {k: statistics.median(r[k] for r in runs) for k in runs[0]}


def _edit_key(obj, frame):
    """Turn the left upper arm's rotation channels at `frame`, as a drag in the Graph Editor."""
    from sar_addon.blender.fcurves import channelbag
    for fc in channelbag(obj).fcurves:
        if "UpperArm_L" in fc.data_path and "rotation" in fc.data_path:
            for k in fc.keyframe_points:
                if round(k.co[0]) == frame:
                    k.co[1] += 0.2
            fc.update()


def refills(fill, refill, model, sz, **options):
    """A refill after one key edit, median over sz["edits"] edits of a sz["refill"]-frame action
    (a code without refill fills the whole action again), and the action it leaves."""
    n_keys = sz["refill"] // GAP + 1
    obj = demo_rig(n_keys, GAP + 1)
    if refill is None:
        out = _median([_timed_fill(fill, demo_rig(n_keys, GAP + 1), model, **options)
                       for _ in range(sz["edits"])])
        out["gaps"] = n_keys - 1
        return out, None
    refill.refill_action(obj, model=model, foot_lock=True, **options)
    runs = []
    for e in range(sz["edits"]):
        _edit_key(obj, 1 + (GAP + 1) * (n_keys // 2 + 2 * e))
        spent = {}
        t = time.perf_counter()
        res = refill.refill_action(obj, model=model, timings=spent, foot_lock=True, **options)
        spent["total"] = time.perf_counter() - t
        spent["gaps"] = res.windows
        runs.append(spent)
    return _median(runs), obj


def drags(fill, draft, obj, model, sz, **options):
    """The draft's update during a drag of the key in the middle of `obj`'s action: the key moved
    again and the gaps beside it drafted in place (draft.fill_beside), end to end, median over
    sz["edits"] updates; its model stage (model calls, Foot Lock, holds) is that of the same two
    gaps filled by fill_action, which reads and fills them as the draft does."""
    frame = 1 + (GAP + 1) * ((sz["refill"] // GAP + 1) // 2)
    runs = []
    for _ in range(sz["edits"]):
        _edit_key(obj, frame)
        getattr(model, "windows", {}).clear()
        t = time.perf_counter()
        draft.fill_beside(obj, frame, model=model, foot_lock=True, **options)
        runs.append({"total": time.perf_counter() - t})
    stages = _timed_fill(fill, obj, model, frame_range=(frame - GAP - 1, frame + GAP + 1), **options)
    return {**_median(runs), "model": stages["model"], "gaps": 2}


def background_fill(fill, background, obj, model, **options):
    """A fill through the background path: background.FillJob, ticked every background.TICK
    seconds as the operator's timer ticks it, its model on the job's worker thread. Its stage
    timings and total; `stall`, the main thread's longest stall: the longest time between two
    ticks' starts beyond the timer's interval (a tick's own work, and any wait for the GIL that
    the worker holds), or the last tick's where longer; `longest_tick`; `progress`, the progress
    shares the main thread saw."""
    getattr(model, "windows", {}).clear()
    spent, shares, stall, last = {}, set(), 0.0, None
    t = time.perf_counter()
    job = background.FillJob(obj, lambda progress: fill.fill_steps(
        obj, model=model, timings=spent, foot_lock=True, progress=progress, **options))
    while True:
        start = time.perf_counter()
        if last is not None:
            stall = max(stall, start - last - background.TICK)
        last = start
        done = job.tick()
        shares.add(round(job.share, 6))
        if done:
            break
        time.sleep(background.TICK)
    spent["total"] = time.perf_counter() - t
    if job.state != "done":
        raise RuntimeError(f"the background fill ended {job.state}: {job.message}")
    spent.update(stall=max(stall, job.longest), longest_tick=job.longest, progress=len(shares))
    return spent


def small_figures(fill, refill, draft, kinds, sz):
    """The lone gap and the refill in each quality of `kinds` (tiers), and the draft's drag."""
    out = {}
    for quality, (model, options) in kinds.items():
        name = "" if quality == "final" else f"_{quality}"
        _timed_fill(fill, demo_rig(2, GAP + 1), model, **options)  # warm-up: first calls
        out[f"lone{name}"] = _median([_timed_fill(fill, demo_rig(2, GAP + 1), model, **options)
                                      for _ in range(sz["reps"])])
        out[f"refill{name}"], obj = refills(fill, refill, model, sz, **options)
        if quality == "final" and draft is not None:
            out["drag_draft"] = drags(fill, draft, obj, model, sz, **kinds["draft"][1])
    return out


def big_figures(fill, background, kinds, sizes):
    """Each of `sizes` frames filled at once in each quality: the final fill through the
    background path where the code has one, with the peak memory after the final fills."""
    out = {}
    for frames in sizes:
        obj = demo_rig(frames // GAP + 1, GAP + 1)
        model = kinds["final"][0]
        if background is None:  # a fill on the main thread stalls it from start to end
            out[f"fill_{frames}"] = _timed_fill(fill, obj, model)
            out[f"fill_{frames}"]["stall"] = out[f"fill_{frames}"]["total"]
        else:
            out[f"fill_{frames}"] = background_fill(fill, background, obj, model)
    out["peak_final_mib"] = _peak_mib()
    for frames in sizes if "draft" in kinds else ():
        model, options = kinds["draft"]
        out[f"fill_draft_{frames}"] = _timed_fill(fill, demo_rig(frames // GAP + 1, GAP + 1),
                                                  model, **options)
    return out


def measure(root, model_path, size, only=None):
    """The figures of this process's code (`root`)."""
    _, fill, refill, load_model = _modules(root)
    rss_bpy = _rss_mib()
    model = load_model(model_path)
    kinds, background, draft = tiers(root, model, model_path, load_model)
    sz = SIZES[size]
    out = {"rss_bpy_mib": rss_bpy, "model_version": str(model.version),
           "model_sha256": hashlib.sha256(Path(model_path).read_bytes()).hexdigest()[:16]}
    if only != "big":
        out.update(small_figures(fill, refill, draft, kinds, sz))
    if background is not None:
        out["tick"] = background.TICK
    sizes = {None: sz["big"], "small": sz["big"][:-1], "big": sz["big"][-1:]}[only]
    out.update(big_figures(fill, background, kinds, sizes))
    out["peak_above_bpy_mib"] = out.pop("peak_final_mib") - rss_bpy
    return out


def _run(root, model_path, size, only):
    """measure() in a process of its own."""
    with tempfile.NamedTemporaryFile(suffix=".json") as f:
        subprocess.run([sys.executable, __file__, "--root", str(root), "--model", str(model_path),
                        "--json", f.name, "--size", size, "--only", only], check=True,
                       cwd=str(root), stdout=subprocess.DEVNULL)
        return json.loads(Path(f.name).read_text())


def figures(model_path, size):
    """{"current": ..., "previous": ... (full size only)}: each code's figures, the small ones and
    3,000 frames in one process a round (the fastest round's, the highest peak), 30,000 frames
    in another (its peak memory alone)."""
    out = {"previous_commit": PREVIOUS, "refill_frames": SIZES[size]["refill"] // GAP * GAP,
           "rounds": SIZES[size]["rounds"]}
    codes = [("current", ROOT, model_path)]
    tmp = None
    if size == "full":
        tmp = tempfile.mkdtemp(prefix="sar_prev_")
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", tmp, PREVIOUS],
                       check=True, capture_output=True)
        codes.append(("previous", Path(tmp), Path(tmp) / "sar_addon" / "sar_model.pt"))
    try:
        rounds = [[_run(root, path, size, "small") for _, root, path in codes]
                  for _ in range(SIZES[size]["rounds"])]
        for i, (name, root, path) in enumerate(codes):
            runs = [r[i] for r in rounds]
            small = {k: min((r[k] for r in runs), key=lambda f: f["total"])
                     for k in runs[0] if k not in ("peak_above_bpy_mib", *ONCE)}
            big = _run(root, path, size, "big")
            small.update({k: runs[0][k] for k in ONCE if k in runs[0]})
            small["peak_3000_mib"] = max(r["peak_above_bpy_mib"] for r in runs)
            small.update({k: v for k, v in big.items() if k.startswith("fill_")})
            small["peak_big_mib"] = big["peak_above_bpy_mib"]
            out[name] = small
    finally:
        if tmp:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", tmp],
                           capture_output=True)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", type=Path, default=ROOT)
    p.add_argument("--model", type=Path, required=True)
    p.add_argument("--json", type=Path, required=True)
    p.add_argument("--size", choices=sorted(SIZES), default="full")
    p.add_argument("--only", choices=("small", "big", "all"), default="all")
    a = p.parse_args(argv)
    fig = measure(a.root.resolve(), a.model, a.size, None if a.only == "all" else a.only)
    a.json.write_text(json.dumps(fig, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
