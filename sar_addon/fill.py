"""Fill an armature's action between its keys: the add-on's logic, callable without the operator.

Bone space and canonical space. A pose bone's channels give its basis rotation B (bone space);
its rotation relative to its parent, in armature axes, is L B L^-1 (L: the bone's rest matrix).
In the canonical skeleton's axes (Y up) that is R = rest B rest^-1 with rest = G^T L, G being
the BVH importer's default axis conversion. When the armature's rest pose is the canonical
skeleton's rest pose (as after importing a canonical BVH file), R is exactly the canonical local
rotation, and the hip location is root = s (G^T (head - parent head) + rest loc); this is the
inverse of Blender's BVH importer (model/blender_baseline.py). Rigs in another rest pose would
need a per-bone retargeting offset and are refused with a message for now. SLERP needs no rest
match: conjugating by rest commutes with it, so `SlerpModel` accepts any rig that maps.
"""
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np
from bpy_extras import anim_utils
from bpy_extras.io_utils import axis_conversion

from . import mapping
from .motion import rotations as rot

MAX_RANGE = 100_000          # frames; beyond this a fill is surely a typo
REST_TOLERANCE = 0.05        # share of a bone's length its rest position may be off
GRAPHS = ("pipeline", "pipeline_nosmooth", "binary", "ar")
KEYFRAME_SETS = ("KEYED", "SELECTED", "MARKERS", "EVERY")
_G = np.array(axis_conversion(from_forward="-Z", from_up="Y"), dtype=np.float64)  # canonical -> Blender


class FillError(ValueError):
    """Bad input for a fill; the message says what is wrong and how to fix it."""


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


# ---- the action ----------------------------------------------------------------------------

def channelbag(obj):
    """The F-curve container of obj's action: a 5.0 channelbag, or a 4.5 legacy action."""
    adt = obj.animation_data
    action = adt.action if adt else None
    if action is None:
        raise FillError(f"armature {obj.name!r} has no action; key at least two poses first")
    if action.library is not None:
        raise FillError(f"action {action.name!r} is linked from {action.library.filepath}; "
                        f"make it local (Object > Relations > Make Local) before filling")
    if getattr(action, "is_action_legacy", False):
        return action
    cbag = anim_utils.action_get_channelbag_for_slot(action, adt.action_slot)  # in 4.5 too
    if cbag is None:
        raise FillError(f"action {action.name!r} has no channels for {obj.name!r}'s slot; "
                        f"key at least two poses first")
    return cbag


def _new_curve(cbag, path, index, group):
    try:
        return cbag.fcurves.new(path, index=index, group_name=group)
    except TypeError:  # Blender 4.5 channelbags and legacy actions: no group_name
        fc = cbag.fcurves.new(path, index=index)
        grp = cbag.groups.get(group) or cbag.groups.new(group)
        fc.group = grp
        return fc


def _rotation_channels(mode):
    if mode == "QUATERNION":
        return "rotation_quaternion", 4
    if mode == "AXIS_ANGLE":
        return "rotation_axis_angle", 4
    return "rotation_euler", 3


@dataclass
class _Bone:
    joint: int            # canonical joint index
    name: str
    mode: str
    rest_q: np.ndarray    # (4,) quaternion of rest = G^T L
    curves: list          # (data_path, index, fcurve or None, default value)
    is_root: bool


class Rig:
    """An armature's mapped bones and the exact map between their channels and canonical poses."""

    def __init__(self, obj, model):
        if obj is None or obj.type != "ARMATURE":
            raise FillError("the active object is not an armature; select the armature to fill")
        self.obj, self.model = obj, model
        bones = obj.data.bones
        self.map = mapping.map_bones([b.name for b in bones])
        try:
            mapping.check_core(self.map)
        except ValueError as e:
            raise FillError(str(e)) from None
        self.cbag = channelbag(obj)
        names, parents = model.joint_names, model.parents
        root_joint = names.index("Hips")
        self.bones, self.parent_bone = [], {}
        for j, joint in enumerate(names):
            if joint not in self.map:
                continue
            anc = parents[j]
            while anc >= 0 and names[anc] not in self.map:
                anc = parents[anc]
            want = self.map[names[anc]] if anc >= 0 else None
            bone = bones[self.map[joint]]
            have = bone.parent.name if bone.parent else None
            if anc >= 0 and have != want or anc < 0 and have in self.map.values():
                raise FillError(f"bone {bone.name!r} (joint {joint}) has parent {have!r} but the "
                                f"canonical skeleton needs {want!r}; such rigs are not supported yet")
            self.parent_bone[j] = bones[want] if want else None
            pb = obj.pose.bones[bone.name]
            path, n = _rotation_channels(pb.rotation_mode)
            chans = [(path, i) for i in range(n)] + ([("location", i) for i in range(3)]
                                                     if j == root_joint else [])
            curves = []
            for p, i in chans:
                full = f'pose.bones["{bpy.utils.escape_identifier(bone.name)}"].{p}'
                curves.append((full, i, self.cbag.fcurves.find(full, index=i), getattr(pb, p)[i]))
            rest = _G.T @ np.array(bone.matrix_local.to_3x3(), dtype=np.float64)
            self.bones.append(_Bone(j, bone.name, pb.rotation_mode, rot.matrix_to_quat(rest), curves,
                                    j == root_joint))
        self.root_joint = root_joint
        self.scale = self._check_rest()

    def _check_rest(self):
        """Metres per armature unit, after checking that the rest pose is the canonical one."""
        if self.model.offsets is None:
            return 1.0
        names, parents, off = self.model.joint_names, self.model.parents, self.model.offsets
        pairs = []  # (bone name, canonical offset from the mapped ancestor, rig offset)
        for b in self.bones:
            parent = self.parent_bone[b.joint]
            if b.is_root or parent is None:
                continue
            canon, k = np.zeros(3), b.joint
            while True:  # rest offsets add up along unmapped canonical joints
                canon += off[k]
                k = parents[k]
                if names[k] in self.map:
                    break
            head = self.obj.data.bones[b.name].head_local - parent.head_local
            pairs.append((b.name, canon, _G.T @ np.array(head)))
        canon_len = sum(np.linalg.norm(c) for _, c, _ in pairs)
        rig_len = sum(np.linalg.norm(r) for _, _, r in pairs)
        scale = canon_len / max(rig_len, 1e-12)
        for name, canon, rig in pairs:
            miss = np.linalg.norm(rig * scale - canon)
            if miss > REST_TOLERANCE * max(np.linalg.norm(canon), 0.01):
                raise FillError(f"the rest pose of {self.obj.name!r} differs from the canonical "
                                f"skeleton's (bone {name!r} is {100 * miss:.1f} cm off); only rigs in "
                                f"the canonical rest pose (e.g. imported from a Bandai-Namco BVH) "
                                f"are supported so far")
        return scale

    # ---- channels <-> canonical -------------------------------------------------------

    def sample(self, frames):
        """Channel values (F, C) per bone at `frames`, as the F-curves evaluate there."""
        out = []
        for b in self.bones:
            vals = np.empty((len(frames), len(b.curves)))
            for c, (path, i, fc, default) in enumerate(b.curves):
                vals[:, c] = [fc.evaluate(f) for f in frames] if fc else default
            bad = ~np.isfinite(vals).all(axis=1)
            if bad.any():
                raise FillError(f"bone {b.name!r} has a NaN or infinite value at frame "
                                f"{int(frames[np.argmax(bad)])}; fix that key first")
            out.append(vals)
        return out

    def to_canonical(self, values):
        """Per-bone channel values -> (quats (F, J, 4), root (F, 3) metres)."""
        F = len(values[0])
        quats = rot.quat_identity((F, len(self.model.joint_names)))
        root = np.zeros((F, 3))
        for b, vals in zip(self.bones, values):
            basis = _channels_to_quat(vals, b.mode)  # (F, 4)
            quats[:, b.joint] = rot.quat_mul(rot.quat_mul(b.rest_q, basis), rot.quat_conj(b.rest_q))
            if b.is_root:
                root = self.scale * (self._root_offset(b) + rot.quat_rotate(b.rest_q, vals[:, -3:]))
        return quats, root

    def _root_offset(self, b):
        parent = self.parent_bone[b.joint]
        head = np.array(self.obj.data.bones[b.name].head_local)
        return _G.T @ (head - (np.array(parent.head_local) if parent else 0.0))

    def from_canonical(self, quats, root, previous):
        """Canonical (F, J, 4), (F, 3) -> per-bone channel values (F, C), continuous with
        `previous` (per-bone (C,) values of the key before the first frame)."""
        out, euler = [], []
        for i, (b, prev) in enumerate(zip(self.bones, previous)):
            basis = rot.quat_mul(rot.quat_mul(rot.quat_conj(b.rest_q), quats[:, b.joint]), b.rest_q)
            vals = _quat_to_channels(basis, b.mode, prev)
            if b.mode not in ("QUATERNION", "AXIS_ANGLE"):
                euler.append(i)
            if b.is_root:
                loc = rot.quat_rotate(rot.quat_conj(b.rest_q), root / self.scale - self._root_offset(b))
                vals = np.concatenate([vals, loc], axis=1)
            out.append(vals)
        if euler:  # continuity of every Euler bone at once, frame after frame, in each bone's
            # own axis order (the flipped solution changes the middle angle)
            idx = [["XYZ".index(a) for a in self.bones[i].mode[::-1]] for i in euler]
            angles = np.stack([out[i][:, x] for i, x in zip(euler, idx)], axis=1)  # (F, E, 3)
            refs = np.stack([previous[i][x] for i, x in zip(euler, idx)])
            angles = rot.euler_continuity_sequence(angles, refs)
            for k, (i, x) in enumerate(zip(euler, idx)):
                out[i][:, x] = angles[:, k]
        return out


def _channels_to_quat(vals, mode):
    if mode == "QUATERNION":
        return rot.normalize(vals[:, :4])
    if mode == "AXIS_ANGLE":
        return rot.aa_to_quat(rot.normalize(vals[:, 1:4]) * vals[:, :1])
    order = mode[::-1]  # Blender 'XYZ' applies X first: R = Rz Ry Rx, our "ZYX"
    return rot.matrix_to_quat(rot.euler_to_matrix(vals[:, ["XYZ".index(a) for a in order]], order))


def _quat_to_channels(q, mode, prev):
    """(F, 4) -> (F, C) in `mode`; quaternion and axis-angle continuous with `prev` and frame
    to frame (Euler angles are made continuous by the caller)."""
    if mode in ("QUATERNION", "AXIS_ANGLE"):
        ref = _channels_to_quat(prev[None, :4], mode)[0] if mode == "AXIS_ANGLE" else prev[:4]
        q = rot.quat_continuity(np.concatenate([ref[None], q]), axis=0)[1:]
        if mode == "QUATERNION":
            return q
        s = np.linalg.norm(q[:, 1:], axis=1, keepdims=True)
        angle = 2.0 * np.arctan2(s, q[:, :1])
        axis = np.where(s > 1e-9, q[:, 1:] / np.maximum(s, 1e-12), rot.normalize(prev[None, 1:4]))
        return np.concatenate([angle, axis], axis=1)
    order = mode[::-1]
    idx = ["XYZ".index(a) for a in order]
    e = rot.matrix_to_euler(rot.quat_to_matrix(q), order)  # (F, 3) in `order`'s order
    out = np.empty_like(e)
    out[:, idx] = e
    return out  # Euler continuity is applied by Rig.from_canonical, for all bones at once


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
                graph="pipeline", spacing=8, markers=(), fps=None, timings=None, progress=None):
    """Generate the frames between the chosen keys of obj's action and key them in place.

    Nothing changes unless everything checks out: inputs are validated, the model runs on every
    window, and only then are keys written. A `timings` dict receives the seconds spent reading
    keys into canonical poses ("read"), in the model ("model"), converting its output back to
    channels ("convert") and writing keys ("write"), for model/bench.py. `progress` is called
    with the share of windows done, from 0 to 1 (the operator drives the cursor's progress).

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
    rig = Rig(obj, model)
    keys = key_frames(rig, keyframes=keyframes, frame_range=frame_range, key_every=key_every,
                      markers=markers)
    if fps is None:
        fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    ratio = 1.0 if model.fps is None else model.fps / fps  # model frames per scene frame
    runs = windows(keys)
    known_vals = rig.sample(keys.astype(np.float64))
    quats, root = rig.to_canonical(known_vals)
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
            vals = rig.from_canonical(q_out[seg], t_out[seg],
                                      [v[row[k0]] for v in known_vals])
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
                fc = _new_curve(rig.cbag, path, i, bone.name)
            have = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
            fc.keyframe_points.foreach_get("co", have)
            missing = np.setdiff1d(keys, np.round(have[0::2]).astype(int))  # keyframes without a key here
            _write_curve(fc, np.concatenate([frames[keep], missing]),
                         np.concatenate([vals[:, c], known_vals[b][[row[f] for f in missing], c]]), drop)
    spent["write"] = time.perf_counter() - start
    if timings is not None:
        timings.update(spent)
    return FillResult(keys=keys.tolist(), written=int(keep.sum()), windows=len(runs), bones=len(rig.bones))
