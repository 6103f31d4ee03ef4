"""Interactive speed of the add-on's fill in bpy, end to end, for this code and for the previous
release's (PREVIOUS, checked out into a temporary git worktree), measured in the same run, each
group of figures in a process of its own so that its peak memory is its own (the small figures
over rounds in which the codes take turns, each figure from its fastest round):

    python model/tools/bench_fill.py --root DIR --model PATH --json OUT [--quick] [--only big]

Figures, on the demo rig with a key every 31 frames and the panel's defaults (Foot Lock on):
a lone 30-frame gap (fill_action: total and its read / model / convert / write stages, median of
REPS fills); a refill after one key of a 3,000-frame action is changed (refill_action, median
over EDITS keys; the previous release has no refill, so its figure is a fill of the whole action
again); 3,000 and 30,000 frames filled at once, with the process's peak memory above bpy's own.
`bench.run_all` runs it and bench_report renders the table; `demo_rig` is both benches' rig.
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

PREVIOUS = "0b7e66e"  # the previous release: v15 on the pipeline, a frame a step
ROOT = Path(__file__).resolve().parents[2]
# rounds: the small figures' processes, the two codes taking turns, each figure from the round
# where it was fastest: this VM's speed drifts by up to 2 x within minutes, which one process
# after the other would read as a difference between the codes
SIZES = {"full": dict(reps=10, edits=3, refill=3000, big=(3000, 30000), rounds=2),
         "quick": dict(reps=1, edits=1, refill=124, big=(60, 120), rounds=1)}
GAP = 30
STAGES = ("read", "model", "convert", "write", "check")
MODEL_ID = ("model_version", "model_sha256")  # which file each code's figures were measured with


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


def measure(root, model_path, size, only=None):
    """The figures of this process's code (`root`)."""
    _, fill, refill, load_model = _modules(root)
    rss_bpy = _rss_mib()
    model = load_model(model_path)
    sz = SIZES[size]
    out = {"rss_bpy_mib": rss_bpy, "model_version": str(model.version),
           "model_sha256": hashlib.sha256(Path(model_path).read_bytes()).hexdigest()[:16]}
    if only != "big":
        _timed_fill(fill, demo_rig(2, GAP + 1), model)  # warm-up: first calls of bpy, torch
        out["lone"] = _median([_timed_fill(fill, demo_rig(2, GAP + 1), model)
                               for _ in range(sz["reps"])])
        n_keys = sz["refill"] // GAP + 1
        obj = demo_rig(n_keys, GAP + 1)
        if refill is None:  # no refill: the whole action again
            out["refill"] = _median([_timed_fill(fill, demo_rig(n_keys, GAP + 1), model)
                                     for _ in range(sz["edits"])])
            out["refill"]["gaps"] = n_keys - 1
        else:
            refill.refill_action(obj, model=model, foot_lock=True)
            runs = []
            for e in range(sz["edits"]):
                _edit_key(obj, 1 + (GAP + 1) * (n_keys // 2 + 2 * e))
                spent = {}
                t = time.perf_counter()
                res = refill.refill_action(obj, model=model, timings=spent, foot_lock=True)
                spent["total"] = time.perf_counter() - t
                spent["gaps"] = res.windows
                runs.append(spent)
            out["refill"] = _median(runs)
    for frames in {None: sz["big"], "small": sz["big"][:-1], "big": sz["big"][-1:]}[only]:
        out[f"fill_{frames}"] = _timed_fill(fill, demo_rig(frames // GAP + 1, GAP + 1), model)
    out["peak_above_bpy_mib"] = _peak_mib() - rss_bpy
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
                     for k in runs[0] if k not in ("rss_bpy_mib", "peak_above_bpy_mib", *MODEL_ID)}
            big = _run(root, path, size, "big")
            big_frames = max(SIZES[size]["big"])
            small["rss_bpy_mib"] = runs[0]["rss_bpy_mib"]
            small.update({k: runs[0][k] for k in MODEL_ID})
            small["peak_3000_mib"] = max(r["peak_above_bpy_mib"] for r in runs)
            small[f"fill_{big_frames}"] = big[f"fill_{big_frames}"]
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
