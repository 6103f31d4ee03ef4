"""Fill an armature's action between its keys: the add-on's logic, callable without the operator.

`rig.Rig` carries poses between the armature's channels and the canonical skeleton; this module
chooses the keys, cuts the range into windows, runs the model and writes the keys back.
"""
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from . import mapping
from .motion import rotations as rot
from .rig import FillError, Rig, channelbag, new_curve  # noqa: F401 (FillError, channelbag: API)

MAX_RANGE = 100_000          # frames; beyond this a fill is surely a typo
GRAPHS = ("pipeline", "pipeline_nosmooth", "binary", "ar")
KEYFRAME_SETS = ("KEYED", "SELECTED", "MARKERS", "EVERY")

# ---- models --------------------------------------------------------------------------------

class TorchModel:
    """The TorchScript SAR model behind the numpy interface that `fill_action` uses."""

    def __init__(self, module, path=""):
        self.module, self.path = module, str(path)
        try:
            self.joint_names = tuple(module.joint_names)
            self.parents = tuple(int(p) for p in module.parent_list)
            self.offsets = np.asarray(module.offsets, dtype=np.float64)  # (J, 3) metres
            self.max_frames = int(module.max_frames)
            self.version = str(module.version)
            self.fps = float(module.fps)
        except (AttributeError, RuntimeError) as e:
            raise FillError(f"model file {self.path} lacks the SAR interface ({e}); "
                            f"export it with model/train.py") from None

    def fill(self, rotations, root, known, graph, spacing=8):
        import torch
        with torch.jit.optimized_execution(False):  # the profiling passes cost seconds per call
            out = self.module.fill(torch.from_numpy(rotations), torch.from_numpy(root),
                                   torch.from_numpy(known), graph, spacing)
        return out[0].numpy(), out[1].numpy()


class SlerpModel:
    """SLERP of local rotations and linear root between keys; needs no model file."""
    joint_names, parents, offsets, version = mapping.CANONICAL, mapping.CANONICAL_PARENTS, None, "slerp"
    fps = None  # SLERP has no frame rate of its own: it runs on the scene's frames

    def __init__(self, max_frames=10_000):
        self.max_frames = max_frames

    def fill(self, rotations, root, known, graph, spacing=8):
        quats = rot.aa_to_quat(rotations)  # (B, N, J, 4)
        out_q, out_r = quats.copy(), np.array(root, dtype=np.float64)
        for b in range(len(known)):
            keys = np.flatnonzero(known[b])
            for k0, k1 in zip(keys[:-1], keys[1:]):
                t = (np.arange(k0 + 1, k1) - k0) / (k1 - k0)  # (n,)
                out_q[b, k0 + 1:k1] = rot.quat_slerp(quats[b, k0], quats[b, k1], t[:, None])
                out_r[b, k0 + 1:k1] = root[b, k0] + (root[b, k1] - root[b, k0]) * t[:, None]
        aa = rot.quat_to_aa(out_q).astype(np.float32)
        k = known[..., None]
        return np.where(k[..., None], rotations, aa), np.where(k, root, out_r.astype(np.float32))


_MODELS = {}  # path -> (mtime, TorchModel)


def load_model(path):
    """The TorchScript model at `path`, cached until the file changes."""
    path = Path(path)
    try:
        import torch
    except ImportError:
        raise FillError("PyTorch is not installed in Blender's Python; install torch "
                        "(see the add-on's README) and restart Blender") from None
    if not path.is_file():
        raise FillError(f"model file {path} does not exist; set the model path in the SAR panel")
    mtime = path.stat().st_mtime
    if path in _MODELS and _MODELS[path][0] == mtime:
        return _MODELS[path][1]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            module = torch.jit.load(str(path), map_location="cpu")
    except Exception as e:  # torch raises RuntimeError, pickle and zip errors for corrupt files
        raise FillError(f"model file {path} is not a TorchScript model ({type(e).__name__}); "
                        f"re-download or re-export it") from None
    model = TorchModel(module, path)
    if model.joint_names != mapping.CANONICAL:
        raise FillError(f"model file {path} is for joints {model.joint_names[:3]}..., not the "
                        f"canonical skeleton; use a SAR Inbetween model")
    _MODELS[path] = (mtime, model)
    return model


# ---- keys, ranges and windows --------------------------------------------------------------

def _bone_curves(rig):
    """Every F-curve of a mapped bone (any channel), which decides the keyed frames."""
    prefixes = tuple(f'pose.bones["{bpy.utils.escape_identifier(b.name)}"].' for b in rig.bones)
    return [fc for fc in rig.cbag.fcurves if fc.data_path.startswith(prefixes)]


def key_frames(rig, *, keyframes="KEYED", frame_range=None, key_every=10, markers=()):
    """Sorted integer frames of the chosen key set inside `frame_range` (inclusive)."""
    if keyframes not in KEYFRAME_SETS:
        raise FillError(f"keyframes must be one of {', '.join(KEYFRAME_SETS)}, not {keyframes!r}")
    keyed, selected = [], []
    for fc in _bone_curves(rig):
        n = len(fc.keyframe_points)
        co = np.empty(2 * n, dtype=np.float32)
        sel = np.empty(n, dtype=bool)
        fc.keyframe_points.foreach_get("co", co)
        fc.keyframe_points.foreach_get("select_control_point", sel)
        keyed.append((fc, co[0::2]))
        selected.append(co[0::2][sel])
    allkeys = np.concatenate([k for _, k in keyed]) if keyed else np.zeros(0)
    if not len(allkeys):
        raise FillError(f"no keys on the mapped bones of {rig.obj.name!r}; key at least two poses")
    lo, hi = (math.floor(allkeys.min()), math.ceil(allkeys.max())) if frame_range is None \
        else (int(frame_range[0]), int(frame_range[1]))
    if hi < lo:
        raise FillError(f"frame range {lo}..{hi} is empty; the end must not come before the start")
    if hi - lo + 1 > MAX_RANGE:
        raise FillError(f"frame range {lo}..{hi} has {hi - lo + 1} frames, more than the "
                        f"{MAX_RANGE} allowed; narrow the range")
    for fc, frames in keyed:
        inside = frames[(frames >= lo) & (frames <= hi)]
        odd = inside[np.abs(inside - np.round(inside)) > 1e-4]
        if len(odd):
            raise FillError(f"{fc.data_path}[{fc.array_index}] has a key at frame {odd[0]:g}, "
                            f"between whole frames; snap keys to frames (Key > Snap) first")
    if keyframes == "KEYED":
        frames = allkeys
    elif keyframes == "SELECTED":
        frames = np.concatenate(selected)
    elif keyframes == "MARKERS":
        frames = np.asarray(list(markers), dtype=np.float64)
    else:
        if key_every < 1:
            raise FillError(f"key_every must be at least 1 frame, not {key_every}")
        frames = np.arange(lo, hi + 1, key_every)
    frames = np.unique(np.round(frames[(frames >= lo) & (frames <= hi)]).astype(int))
    if len(frames) < 2:
        what = {"KEYED": "keyed frame", "SELECTED": "selected key", "MARKERS": "marker",
                "EVERY": "key"}[keyframes]
        found = f"only one {what} (frame {frames[0]})" if len(frames) else f"no {what}"
        raise FillError(f"{found} inside frames {lo}..{hi}; fill needs at least two")
    if frames[-1] - frames[0] + 1 == len(frames):
        raise FillError(f"keys at frames {frames[0]}..{frames[-1]} are on consecutive frames; "
                        f"there is nothing between them to fill")
    return frames


def _resample(rot_aa, root, run, ratio):
    """The model's output on its own grid (M, J, 3), (M, 3) at the run's scene frames, as
    quaternions (n, J, 4) and roots (n, 3): SLERP and lerp between the nearest model frames."""
    u = np.arange(run[-1] - run[0] + 1) * ratio  # model time of each scene frame
    i0 = np.minimum(np.floor(u).astype(int), len(root) - 2)
    w = u - i0
    q = rot.aa_to_quat(rot_aa)
    quats = rot.quat_slerp(q[i0], q[i0 + 1], w[:, None])
    return quats, root[i0] + (root[i0 + 1] - root[i0]) * w[:, None]


def windows(keys):
    """One run per gap between consecutive keys. The shipped model is most accurate on one gap at
    a time (MPJPE 0.61 x SLERP's on 2-key windows against 0.84 x on 91-frame windows with 4 keys:
    `python -m model.window_study`); gaps longer than its window get coarse keyframes inside it."""
    return [keys[i:i + 2] for i in range(len(keys) - 1)]


def _write_curve(fc, frames, values, drop):
    """Set keys (frames (n,), values (n,)) in bulk; overwrite keys at those frames, remove keys at
    `drop` frames; every other key keeps its exact values."""
    kp = fc.keyframe_points
    co = np.empty(2 * len(kp), dtype=np.float32)
    kp.foreach_get("co", co)
    for i in sorted(np.flatnonzero(np.isin(np.round(co[0::2]), list(drop))), reverse=True):
        kp.remove(kp[int(i)], fast=True)
    n = len(kp)
    co = np.empty(2 * n, dtype=np.float32)
    sel = np.empty(n, dtype=bool)
    kp.foreach_get("co", co)
    kp.foreach_get("select_control_point", sel)
    co = co.reshape(n, 2)
    at = {int(round(f)): i for i, f in enumerate(co[:, 0])}
    new = [(f, v) for f, v in zip(frames, values) if int(f) not in at]
    for f, v in zip(frames, values):
        if int(f) in at:
            co[at[int(f)], 1] = v
    kp.add(len(new))
    co = np.concatenate([co, np.asarray(new, dtype=np.float32).reshape(-1, 2)])
    kp.foreach_set("co", co.ravel())
    kp.foreach_set("select_control_point", np.concatenate([sel, np.zeros(len(new), bool)]))
    fc.update()


@dataclass
class FillResult:
    keys: list       # the known frames
    written: int     # frames that received generated keys
    windows: int
    bones: int


def fill_action(obj, *, model, keyframes="KEYED", frame_range=None, key_every=10, step=1,
                graph="pipeline", spacing=8, markers=(), fps=None, bones_map=None, timings=None,
                progress=None):
    """Generate the frames between the chosen keys of obj's action and key them in place.

    Nothing changes unless everything checks out: inputs are validated, the model runs on every
    window, and only then are keys written. A `timings` dict receives the seconds spent reading
    keys into canonical poses ("read"), in the model ("model"), converting its output back to
    channels ("convert") and writing keys ("write"), for model/bench.py. `progress` is called
    with the share of windows done, from 0 to 1 (the operator drives the cursor's progress).
    `bones_map` ({joint: bone}) overrides the mapping saved on the armature or found by name.

    Other frame rates than the model's (`fps`, default the scene's) are resampled: each window
    runs on the model's time grid with every key on the nearest model frame (at most half a model
    frame, 1/60 s, off), and the scene's frames are read from the model's output by SLERP between
    its two nearest frames. The keys themselves are never rewritten.
    """
    if graph not in GRAPHS:
        raise FillError(f"graph must be one of {', '.join(GRAPHS)}, not {graph!r}")
    if step < 1:
        raise FillError(f"step must be at least 1 frame, not {step}")
    if spacing < 1:
        raise FillError(f"keyframe spacing must be at least 1 frame, not {spacing}")
    start = time.perf_counter()
    rig = Rig(obj, model, bones_map)
    keys = key_frames(rig, keyframes=keyframes, frame_range=frame_range, key_every=key_every,
                      markers=markers)
    if fps is None:
        fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    ratio = 1.0 if model.fps is None else model.fps / fps  # model frames per scene frame
    runs = windows(keys)
    known_vals = rig.sample(keys.astype(np.float64))
    quats, root = rig.to_canonical(known_vals, keys)
    row = {int(f): i for i, f in enumerate(keys)}
    aa = rot.quat_to_aa(quats).astype(np.float32)
    root = root.astype(np.float32)
    gen_frames, gen_vals = [], [[] for _ in rig.bones]
    spent = {"read": time.perf_counter() - start, "model": 0.0}
    start = time.perf_counter()
    groups = {}  # windows of one length and key layout on the model's grid run as one batch
    for i, run in enumerate(runs):
        at = np.round((run - run[0]) * ratio).astype(int)
        close = np.flatnonzero(np.diff(at) < 1)
        if len(close):
            a, b = run[close[0]], run[close[0] + 1]
            raise FillError(f"keys at frames {a} and {b} are closer than one model frame "
                            f"(1/{model.fps:g} s) at {fps:g} fps; remove one of them")
        groups.setdefault((at[-1] + 1, tuple(at)), []).append(i)
    outputs = {}
    if progress is not None:
        progress(0.0)
    for (n, rel), members in groups.items():
        rel = list(rel)
        known = np.zeros((len(members), n), dtype=bool)
        known[:, rel] = True
        r_in = np.zeros((len(members), n) + aa.shape[1:], dtype=np.float32)
        t_in = np.zeros((len(members), n, 3), dtype=np.float32)
        for j, i in enumerate(members):
            r_in[j, rel] = aa[[row[f] for f in runs[i]]]
            t_in[j, rel] = root[[row[f] for f in runs[i]]]
        first = runs[members[0]]
        t = time.perf_counter()
        try:
            r_out, t_out = model.fill(r_in, t_in, known, graph, spacing)
        except Exception as e:
            raise FillError(f"the model failed on frames {first[0]}..{first[-1]}: {e}") from None
        spent["model"] += time.perf_counter() - t
        r_out, t_out = np.asarray(r_out, dtype=np.float64), np.asarray(t_out, dtype=np.float64)
        if not (np.isfinite(r_out).all() and np.isfinite(t_out).all()):
            raise FillError(f"the model returned NaN on frames {first[0]}..{first[-1]}; "
                            f"check the model file")
        for j, i in enumerate(members):
            outputs[i] = _resample(r_out[j], t_out[j], runs[i], ratio)
        if progress is not None:
            progress(len(outputs) / len(runs))
    for i, run in enumerate(runs):
        q_out, t_out = outputs[i]
        inner = np.setdiff1d(np.arange(run[-1] - run[0] + 1), run - run[0])
        for k0, k1 in zip(run[:-1], run[1:]):  # continuity restarts at each key
            seg = inner[(inner > k0 - run[0]) & (inner < k1 - run[0])]
            if not len(seg):
                continue
            vals = rig.from_canonical(q_out[seg], t_out[seg], [v[row[k0]] for v in known_vals],
                                      seg + run[0])
            gen_frames.append(seg + run[0])
            for b, v in enumerate(vals):
                gen_vals[b].append(v)
    spent["convert"] = time.perf_counter() - start - spent["model"]
    start = time.perf_counter()
    frames = np.concatenate(gen_frames)
    keep = (frames - keys[0]) % step == 0
    drop = set(frames[~keep].tolist())
    for b, bone in enumerate(rig.bones):
        vals = np.concatenate(gen_vals[b])[keep]
        for c, (path, i, fc, _) in enumerate(bone.curves):
            if fc is None:
                fc = new_curve(rig.cbag, path, i, bone.name)
            have = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
            fc.keyframe_points.foreach_get("co", have)
            missing = np.setdiff1d(keys, np.round(have[0::2]).astype(int))  # keyframes without a key here
            _write_curve(fc, np.concatenate([frames[keep], missing]),
                         np.concatenate([vals[:, c], known_vals[b][[row[f] for f in missing], c]]), drop)
    spent["write"] = time.perf_counter() - start
    if timings is not None:
        timings.update(spent)
    return FillResult(keys=keys.tolist(), written=int(keep.sum()), windows=len(runs), bones=len(rig.bones))
