"""Speed and memory of the fill, every figure from one run, written to docs/bench.json.

    python -m model.tools.bench [--model PATH] [--json docs/bench.json] [--out docs/BENCH.md]
                                [--threads N] [--quick]

model/tools/bench_report.py then renders the page (--out) from the JSON.

Figures: model latency of one 30-frame gap, batched throughput, one and two threads per call
size (the add-on's choice), the split between the fill's
stages with the network steps per gap, the add-on's fill in bpy (read / model / convert / write),
the interactive figures beside the previous release's (bench_fill: a lone gap, a refill after
one key edit, 3,000 and 30,000 frames with peak memory), Key Reduction's joints against the
dense fill's (bench_keys), bulk F-curve writes against a keyframe_insert loop, memory, model
file size and load time, and
the forward pass's FLOPs against the CPU's peak. `--quick` runs tiny sizes, for tests only.
"""
import argparse
import hashlib
import json
import os
import platform
import resource
import statistics
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from model.tools import bench_fill, bench_keys, bench_report
from sar_addon.core.models import DEFAULT_GRAPH, DEFAULT_MODEL, KINDS, load_model, load_torchscript

ROOT = Path(__file__).resolve().parents[2]
GAP = 30                     # frames to fill between two keys: N = 32
SIZES = {  # full run / --quick
    "full": dict(reps=100, warm=10, batches=(64, 256), batch_reps=5, stage_reps=20,
                 thread_batches=(1, 4, 16), thread_reps=10,
                 fill_frames=(30, 300, 3000), write_frames=1000, loads=5),
    "quick": dict(reps=4, warm=2, batches=(4, 8), batch_reps=1, stage_reps=1,
                  thread_batches=(1, 2), thread_reps=1,
                  fill_frames=(30, 60), write_frames=8, loads=1),
}


def rss_mib():
    """Current resident memory of this process."""
    return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def peak_rss_mib():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


# ---- machine and FLOPs -----------------------------------------------------------------------

def machine():
    """CPU model, cores, clock and vector flags from /proc/cpuinfo; library versions; threads."""
    import bpy
    import torch
    info = {}
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        key, _, val = line.partition(":")
        info.setdefault(key.strip(), val.strip())
    flags = set(info.get("flags", "").split())
    return {"cpu": info.get("model name", platform.processor()), "cores": os.cpu_count(),
            "ghz": float(info.get("cpu MHz", "0")) / 1000.0,
            "avx512": "avx512f" in flags, "avx2": "avx2" in flags, "fma": "fma" in flags,
            "torch": torch.__version__, "bpy": bpy.app.version_string, "python": platform.python_version(),
            "threads": torch.get_num_threads(), "interop_threads": torch.get_num_interop_threads(),
            "load": os.getloadavg()}


def row_flops(cfg):
    """What a row adds to its encoded pose besides the sinusoids: the target's embedding 2w^2
    and what it sees of the target's known joints, 2(7J + 4)w (SARNet.row_terms)."""
    return 2 * cfg.width ** 2 + 2 * (7 * cfg.n_joints + 4) * cfg.width


def encoder_flops(cfg, attention=True):
    """Multiply-adds x 2 of one pose through the spatial encoder (J joints and a root token,
    T = J + 1, width d): joint/root inputs 2(6J + 3)d, blocks at (t, s) = (T, T) (`block` in
    flops_per_token), flatten 2Tdw."""
    j, d, t = cfg.n_joints, cfg.joint_dim, cfg.n_joints + 1
    scores = 4 * t * t * d if attention else 0
    return (2 * (6 * j + 3) * d + cfg.spatial_layers * (24 * t * d ** 2 + scores)
            + 2 * t * d * cfg.width)


def flops_per_token(cfg, n, attention=True):
    """Multiply-adds x 2 of one token through the network attending over n frames.

    Transformer block of width w over t tokens attending to s columns: qkv 6tw^2, projection
    2tw^2, MLP 16tw^2, scores and weighted values 4tsw. Spatial encoder: encoder_flops.
    Temporal: the row's terms (row_flops), blocks at (1, n) (a cached step attends to all n
    columns, masked). Decoder: 2w^2 + 2w(6J + 3). LayerNorm, GELU, softmax are left out;
    `attention=False` also leaves out the 4tsw terms (what FlopCounterMode sees on CPU)."""
    j, w = cfg.n_joints, cfg.width

    def block(tokens, cols, width):
        return 24 * tokens * width ** 2 + (4 * tokens * cols * width if attention else 0)

    return (encoder_flops(cfg, attention) + row_flops(cfg) + cfg.layers * block(1, n, w)
            + 2 * w * w + 2 * w * (6 * j + 3))


def gap_flops(cfg, n, fed, passes, attention=True, windows=2):
    """FLOPs of one gap's fill: `windows` windows (the window and its mirror image, which the
    fill averages) with `fed` rows through the one-token steps (every row but the last step's:
    n - 1 a frame a step, n - 2 two frames a step) plus `passes` all-frame passes each. A
    generation encodes each of the n frames once, and its passes read those encodings; it
    computes the row terms of all n rows at once, n - fed more than it feeds."""
    enc, token = encoder_flops(cfg, attention), flops_per_token(cfg, n, attention)
    encoded = n if fed else passes * n
    extra = (n - fed) * row_flops(cfg) if fed else 0
    return windows * ((fed + passes * n) * (token - enc) + encoded * enc + extra)


# ---- the model -----------------------------------------------------------------------------

def untrained_file(path, cfg=None):
    """A scripted untrained model of `cfg` (default: the shipped size) saved at `path`."""
    import torch
    from model.tools.canonical import skeleton
    from model.net.export import script
    from model.net.network import SARConfig
    from model.net.build import make_model
    torch.manual_seed(0)
    script(make_model(cfg or SARConfig(), skeleton()).eval()).save(str(path))
    return Path(path)


def load(path, loads):
    """(scripted, eager twin with the same weights, figures): file size, torch.jit.load time
    (first and median), and the add-on's load_model time."""
    from model.net.inbetween import config_of, load_weights
    from model.tools.canonical import skeleton
    from model.net.build import make_model
    from sar_addon.core import models
    times = []
    for _ in range(max(loads, 1)):
        t = time.perf_counter()
        scripted = load_torchscript(path)
        times.append(time.perf_counter() - t)
    models.forget(path)
    t = time.perf_counter()
    models.load_model(path)
    addon_s = time.perf_counter() - t
    cfg = config_of(scripted)
    eager = make_model(cfg, skeleton()).eval()
    load_weights(eager, scripted.state_dict())
    params = sum(p.numel() for p in eager.parameters())
    return scripted, eager, cfg, {"size_mib": Path(path).stat().st_size / 2**20,
                                  "sha256": hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16],
                                  "version": str(scripted.version), "load_first_s": times[0],
                                  "load_median_s": statistics.median(times), "addon_load_s": addon_s,
                                  "params": params}


def gap_inputs(batch, gap=GAP):
    """Axis-angle (B, N, J, 3), root (B, N, 3), known (B, N): the demo's stand and step poses
    as the two keys of a `gap`-frame gap."""
    import torch
    from model.tools.demo import key_poses
    from sar_addon.core import rotations as rot
    q, r = key_poses()
    n = gap + 2
    aa = np.zeros((batch, n, q.shape[1], 3), np.float32)
    root = np.zeros((batch, n, 3), np.float32)
    aa[:, 0], aa[:, -1] = rot.quat_to_aa(q[0]), rot.quat_to_aa(q[1])
    root[:, 0], root[:, -1] = r[0], r[1]
    known = torch.zeros(batch, n, dtype=torch.bool)
    known[:, [0, -1]] = True
    return torch.from_numpy(aa), torch.from_numpy(root), known


def timed(fn, reps, warm):
    """Seconds per call of fn() over `reps` calls after `warm` untimed ones."""
    for _ in range(warm):
        fn()
    out = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def latency(scripted, reps, warm, optimized):
    """Median and p95 (ms) of scripted.fill on one gap at batch 1, the add-on's graph."""
    import torch
    aa, root, known = gap_inputs(1)
    with torch.jit.optimized_execution(optimized):
        s = timed(lambda: scripted.fill(aa, root, known, DEFAULT_GRAPH), reps, warm)
    return {"median_ms": 1e3 * statistics.median(s), "p95_ms": 1e3 * float(np.percentile(s, 95)),
            "reps": reps}


def throughput(scripted, batch, reps):
    """Gaps per second at `batch` gaps per call, and the largest difference of a row of the
    batch from the same gap filled alone (batching must not change results)."""
    import torch
    aa, root, known = gap_inputs(batch)
    with torch.jit.optimized_execution(False):
        one = scripted.fill(aa[:1], root[:1], known[:1], DEFAULT_GRAPH)
        s = timed(lambda: scripted.fill(aa, root, known, DEFAULT_GRAPH), reps, 1)
        out = scripted.fill(aa, root, known, DEFAULT_GRAPH)
    diff = max((out[0] - one[0]).abs().max().item(), (out[1] - one[1]).abs().max().item())
    return {"gaps_per_s": batch / statistics.median(s), "ms_per_call": 1e3 * statistics.median(s),
            "batch_vs_alone": diff}


def thread_times(scripted, batch, reps):
    """Median ms of one mirror-averaged model call of `batch` gaps on 1 and on 2 torch threads,
    and of the add-on's way, the gaps shared out over 2 workers of one thread each
    (models.TorchModel.fill): {"1": ms, "2": ms, "workers": ms}, keyed as the JSON keeps them."""
    import torch
    from sar_addon.core.models import TorchModel
    aa, root, known = gap_inputs(batch)
    arrays = [x.numpy() for x in (aa, root, known)]
    was, out = torch.get_num_threads(), {}
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            with torch.jit.optimized_execution(False):
                out[str(n)] = 1e3 * statistics.median(
                    timed(lambda: scripted.fill(aa, root, known, DEFAULT_GRAPH), reps, 1))
        model = TorchModel(scripted)  # torch's 2 threads: 2 workers; each call from cold
        out["workers"] = 1e3 * statistics.median(
            timed(lambda: (model.windows.clear(), model.fill(*arrays, DEFAULT_GRAPH)), reps, 1))
    finally:
        torch.set_num_threads(was)
    return out


def dag_depth(known, kind):
    """Longest chain of generated frames in the graph: the fewest sequential steps a scheduler
    could use if frames that do not depend on each other ran together."""
    from model.net import graph as G
    order, deps, _ = G.build_graph(known, kind)
    depth = [0] * len(known)
    for t in order:
        if not known[t]:
            depth[t] = 1 + max([depth[j] for j in deps[t]] + [0])
    return max(depth)


def stages(eager, reps):
    """Per graph kind: ms in each stage of the eager module (prepare = canonical frame + SLERP
    base, graphs, generate = stages one and two, smooth, output = back to axis-angle in the
    caller's frame) and the network calls per gap (one-token steps, all-frame passes)."""
    import torch
    from model.net import graph as G
    from model.net.rotations import aa_to_quat, matrix_to_quat, quat_to_aa, sixd_to_matrix
    aa, root, known = gap_inputs(1)
    quats = aa_to_quat(aa)
    net, calls = eager.net, {"step": 0, "pass": 0}
    step = net.step

    def counting_step(*a):
        calls["step"] += 1
        return step(*a)

    hook = net.register_forward_hook(lambda *_: calls.__setitem__("pass", calls["pass"] + 1))
    net.step = counting_step
    out = {}
    try:
        with torch.no_grad():
            for kind in KINDS:
                ms = {k: [] for k in ("prepare", "graphs", "generate", "smooth", "output")}
                for rep in range(reps + 1):  # the first is a warm-up
                    calls.update({"step": 0, "pass": 0})
                    t = [time.perf_counter()]
                    rot6d, r, base6d, base_r, qy, shift = eager.prepare(quats, root, known)
                    t.append(time.perf_counter())
                    poses = None
                    if kind != "parallel":
                        order, mask, target = eager.graphs(known, kind, 8)
                        t.append(time.perf_counter())
                        rot6d, r, poses = eager.generate(rot6d, r, base6d, base_r, known, order,
                                                         mask, target, G.lag(kind))
                    else:
                        t.append(time.perf_counter())
                    t.append(time.perf_counter())
                    if G.smooths(kind) or kind == "parallel":
                        rot6d, r = eager.smooth(rot6d, r, base6d, base_r, known, poses)
                    t.append(time.perf_counter())
                    q, r = eager.uncanonical(matrix_to_quat(sixd_to_matrix(rot6d)), r, qy, shift)
                    quat_to_aa(q)
                    t.append(time.perf_counter())
                    if rep:
                        for k, a, b in zip(ms, t[:-1], t[1:]):
                            ms[k].append(1e3 * (b - a))
                row = {k: statistics.median(v) for k, v in ms.items()}
                row.update(steps=calls["step"], passes=calls["pass"],
                           depth=dag_depth(known[0].tolist(), kind) if kind != "parallel" else 0)
                out[kind] = row
    finally:
        hook.remove()
        del net.step
    return out


def counted_flops(eager):
    """FLOPs of one fill (the add-on's graph) as torch's FlopCounterMode counts them (matmuls,
    attention)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode
    aa, root, known = gap_inputs(1)
    with torch.no_grad(), FlopCounterMode(display=False) as fc:
        eager.fill(aa, root, known, DEFAULT_GRAPH)
    return fc.get_total_flops()


# ---- Blender -------------------------------------------------------------------------------

def fill_times(model, frames, every=GAP + 1):
    """fill_action on the demo rig with `frames` frames to fill, a key every `every` frames (gaps
    of every - 1 frames) and the panel's defaults (Foot Lock on): total and the read / model /
    convert / write split, seconds; then the same fill with Key Reduction at its default
    tolerance: its total and the keys it writes against a key on every frame."""
    from sar_addon.blender import fill, keyreduce
    out = {}
    for tolerance in (None, (keyreduce.DEGREES, keyreduce.MILLIMETRES)):
        obj = bench_fill.demo_rig(frames // (every - 1) + 1, every)
        getattr(model, "windows", {}).clear()  # from cold: the demo rigs share their keys
        spent = {}
        t = time.perf_counter()
        res = fill.fill_action(obj, model=model, timings=spent, foot_lock=True, tolerance=tolerance)
        spent["total"] = time.perf_counter() - t
        if tolerance is None:
            out.update(spent, written=res.written, windows=res.windows, keys=len(res.keys),
                       dense_keys=res.generated_keys)
        else:
            out.update(reduced_total=spent["total"], reduced_keys=res.generated_keys,
                       tolerance=list(tolerance))
    return out


def empty_copy(obj, name):
    """A copy of `obj` (own armature data) with a new, empty action: a fresh target for keys."""
    import bpy
    new = obj.copy()
    new.data = obj.data.copy()
    new.name = name
    bpy.context.scene.collection.objects.link(new)
    action = bpy.data.actions.new(name)
    new.animation_data.action = action
    new.animation_data.action_slot = action.slots.new(id_type="OBJECT", name=name)
    return new


def curve_values(obj, n_frames, seed=0):
    """Per mapped bone: (rotation property, has location, values (F, C)) of a smooth motion."""
    from sar_addon.blender.rig import Rig
    from sar_addon.core.models import SlerpModel
    rig = Rig(obj, SlerpModel())
    t = np.arange(n_frames)[:, None] / 30.0
    rng = np.random.default_rng(seed)
    out = []
    for b in rig.bones:
        c = len(b.curves)
        amp, freq, phase = rng.uniform(0.1, 1.0, (3, c))
        vals = amp * np.sin(2 * np.pi * freq * t + 6 * phase)
        if b.mode == "QUATERNION":
            vals[:, :4] = vals[:, :4] / np.linalg.norm(vals[:, :4], axis=1, keepdims=True)
        out.append((b.name, b.curves[0][0].rsplit(".", 1)[1], b.is_root, [(p, i) for p, i, _, _ in b.curves],
                    vals))
    return out


def write_bulk(obj, frames, bones):
    """The add-on's write: new F-curves, keyframe_points.add + foreach_set("co") + update()."""
    from bpy_extras.anim_utils import action_ensure_channelbag_for_slot
    from sar_addon.blender import fcurves
    cbag = action_ensure_channelbag_for_slot(obj.animation_data.action, obj.animation_data.action_slot)
    for name, _, _, curves, vals in bones:
        for c, (path, i) in enumerate(curves):
            fcurves.write_curve(fcurves.new_curve(cbag, path, i, name), frames, vals[:, c], set())


def write_naive(obj, frames, bones):
    """The same keys the naive way: set each pose bone's channels, keyframe_insert, per frame."""
    for f, frame in enumerate(frames):
        for name, prop, is_root, curves, vals in bones:
            pb = obj.pose.bones[name]
            n_rot = len(curves) - 3 if is_root else len(curves)
            setattr(pb, prop, vals[f, :n_rot])
            pb.keyframe_insert(prop, frame=float(frame), group=name)
            if is_root:
                pb.location = vals[f, n_rot:]
                pb.keyframe_insert("location", frame=float(frame), group=name)


def curve_state(obj):
    """{(data_path, index): (group, co, left handles, right handles, interpolations)}."""
    from sar_addon.blender.fcurves import channelbag
    out = {}
    for fc in channelbag(obj).fcurves:
        kp, n = fc.keyframe_points, len(fc.keyframe_points)
        arrs = []
        for prop in ("co", "handle_left", "handle_right"):
            a = np.empty(2 * n, np.float32)
            kp.foreach_get(prop, a)
            arrs.append(a.reshape(n, 2))
        out[fc.data_path, fc.array_index] = (fc.group.name if fc.group else None, *arrs,
                                             tuple(k.interpolation for k in kp))
    return out


def same_curves(a, b):
    """True when two curve_state dicts hold the same curves, keys, values and handles exactly."""
    return a.keys() == b.keys() and all(
        a[k][0] == b[k][0] and a[k][4] == b[k][4] and all(np.array_equal(x, y) for x, y in zip(a[k][1:4], b[k][1:4]))
        for k in a)


def write_speed(n_frames):
    """Keys per second of write_bulk and write_naive into equal empty actions of the demo rig,
    and whether they produce identical F-curves."""
    obj = bench_fill.demo_rig(2, GAP + 1)
    bones = curve_values(obj, n_frames)
    frames = np.arange(1, n_frames + 1, dtype=np.float64)
    keys = n_frames * sum(len(b[3]) for b in bones)
    bulk, naive = empty_copy(obj, "bulk"), empty_copy(obj, "naive")
    t = time.perf_counter()
    write_bulk(bulk, frames, bones)
    bulk_s = time.perf_counter() - t
    t = time.perf_counter()
    write_naive(naive, frames, bones)
    naive_s = time.perf_counter() - t
    return {"keys": keys, "curves": sum(len(b[3]) for b in bones), "bulk_keys_per_s": keys / bulk_s,
            "naive_keys_per_s": keys / naive_s, "ratio": naive_s / bulk_s,
            "identical": same_curves(curve_state(bulk), curve_state(naive))}


# ---- all figures ----------------------------------------------------------------------------

def run_all(model_path, size, rss_bpy, model_source, name=None, addon_threads=None):
    """Every figure, measured in one run; `name` is the model as the user gave it and
    `addon_threads` torch's own thread count (the add-on's), also timed when it differs."""
    import torch
    from model.net import graph as G
    sz = SIZES[size]
    fig = {"size": size, "model": str(name or model_path), "model_source": model_source,
           "rss_bpy_mib": rss_bpy, "gap": GAP}
    scripted, eager, cfg, fig["file"] = load(model_path, sz["loads"])
    fig["config"] = asdict(cfg)
    aa, root, known = gap_inputs(1)
    with torch.jit.optimized_execution(False):
        a = scripted.fill(aa, root, known, DEFAULT_GRAPH)
    b = eager.fill(aa, root, known, DEFAULT_GRAPH)
    fig["eager_vs_scripted"] = max((a[0] - b[0]).abs().max().item(), (a[1] - b[1]).abs().max().item())
    fig["latency"] = {"add-on executor": latency(scripted, sz["reps"], sz["warm"], False),
                      "default executor": latency(scripted, sz["reps"], sz["warm"], True)}
    threads = torch.get_num_threads()
    for other in sorted({1, addon_threads or threads} - {threads}):
        torch.set_num_threads(other)
        fig["latency"][f"add-on executor, {other} thread{'s' if other > 1 else ''}"] = latency(
            scripted, sz["reps"], sz["warm"], False)
    torch.set_num_threads(threads)
    fig["throughput"] = {bs: throughput(scripted, bs, sz["batch_reps"]) for bs in sz["batches"]}
    fig["threads"] = {bs: thread_times(scripted, bs, sz["thread_reps"])
                      for bs in sz["thread_batches"]}
    fig["stages"] = stages(eager, sz["stage_reps"])
    p, fed = fig["stages"][DEFAULT_GRAPH], GAP + 2 - G.lag(DEFAULT_GRAPH)
    fig["graph"] = DEFAULT_GRAPH
    fig["flops"] = {"per_token": flops_per_token(cfg, GAP + 2),
                    "per_gap": gap_flops(cfg, GAP + 2, fed, p["passes"]),
                    "no_attention": gap_flops(cfg, GAP + 2, fed, p["passes"], False),
                    "counted": counted_flops(eager), "fed": fed}
    model = load_model(model_path)
    fill_times(model, GAP)  # warm-up: the first fill pays for bpy's and TorchScript's first calls
    fig["fill"] = {f: fill_times(model, f) for f in sz["fill_frames"]}
    fig["key_reduction"] = bench_keys.key_reduction(model, frames=sz["fill_frames"][1])
    fig["write"] = write_speed(sz["write_frames"])
    fig["interactive"] = bench_fill.figures(model_path, size)
    fig["machine"] = machine()
    fig["memory"] = {"peak_mib": peak_rss_mib(), "now_mib": rss_mib()}
    fig["memory"]["above_bpy_mib"] = fig["memory"]["peak_mib"] - rss_bpy
    return fig


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m model.tools.bench", description=__doc__.split("\n")[0])
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL,
                   help="TorchScript model (default sar_addon/sar_model.pt; absent: an untrained one of "
                        "the same size)")
    p.add_argument("--json", type=Path, default=ROOT / "docs" / "bench.json", help="the figures")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "BENCH.md", help="the page")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default torch's)")
    p.add_argument("--quick", action="store_true", help="tiny sizes, for tests; not a benchmark")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    import bpy  # noqa: F401  (first, so that its own memory is the baseline)
    rss_bpy = rss_mib()
    import torch
    addon_threads = torch.get_num_threads()
    if args.threads:
        torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as d:
        path, source = args.model, "file"
        if not path.is_file():
            path, source = untrained_file(Path(d) / "untrained.pt"), "untrained"
        fig = run_all(path, "quick" if args.quick else "full", rss_bpy, source, args.model, addon_threads)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(fig, indent=1) + "\n")
    print(f"model.tools.bench: wrote {args.json}")
    return bench_report.main(["--json", str(args.json), "--out", str(args.out)])


if __name__ == "__main__":
    sys.exit(main())
