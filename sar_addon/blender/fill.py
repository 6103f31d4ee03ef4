"""Fill an armature's action between its keys: the add-on's logic, callable without the operator.

`rig.Rig` carries poses between the armature's channels and the canonical skeleton; this module
chooses the keys, has `sequence` fill the gaps between them, converts the poses back to the
rig's channels and writes the keys, each phase a function.
"""
import math
import time
from dataclasses import dataclass

import bpy
import numpy as np

from ..core import pipeline, sequence, variation
from ..core.errors import FillError
from ..core.frames import among
from ..core.quality import DRAFT_GRAPH
from ..core.models import DEFAULT_GRAPH, FILL_GRAPHS
from . import keyreduce, seeds
from .controls import open_rig
from .fcurves import (bone_curves, new_curve, read_keys, reading, selected_keys, stale,
                      write_curve)
from .strength import blend as blend_strength

MAX_RANGE = 100_000          # frames; beyond this a fill is surely a typo
KEYFRAME_SETS = ("KEYED", "SELECTED", "MARKERS", "EVERY")

# ---- keys, ranges and windows --------------------------------------------------------------

def keyed_times(rig, fc):
    """The frames of fc's keys but those a fill wrote (read_keys)."""
    times, _, generated = read_keys(rig, fc)
    return times[~generated]


def context_frames(keyed, keys, ratio, around=sequence.AROUND):
    """The keyed frames outside the chosen `keys` that the model sees but the fill leaves alone,
    so that a fill of a range or of one gap carries on the motion on either side rather than
    meeting it with a break in speed: on each side, the keyed frames up to `around` model frames
    beyond the outer key (thinned to one per model frame; `ratio` is model frames per scene
    frame), or else the nearest key beyond when it is no further away than the longest chosen
    gap (a fill of the whole action then gives that gap exactly what it gives here)."""
    keyed, keys = np.unique(np.round(keyed)).astype(int), np.asarray(keys)
    longest = np.diff(keys).max()
    out = []
    sides = ((keys[0], keyed[keyed < keys[0]][::-1]), (keys[-1], keyed[keyed > keys[-1]]))
    for edge, beyond in sides:  # nearest first
        beyond = beyond[np.abs(beyond - edge) * ratio >= 1]  # not on the outer key's model frame
        picked, last = [], edge
        for f in beyond[np.abs(beyond - edge) * ratio <= around]:
            if abs(last - f) * ratio >= 1:
                picked.append(f)
                last = f
        if not picked and len(beyond) and abs(beyond[0] - edge) <= longest:
            picked = [beyond[0]]
        out += picked
    return np.array(sorted(out), dtype=int)


def key_frames(rig, *, keyframes="KEYED", frame_range=None, key_every=10, markers=()):
    """Sorted integer frames of the chosen key set inside `frame_range` (inclusive)."""
    if keyframes not in KEYFRAME_SETS:
        raise FillError(f"keyframes must be one of {', '.join(KEYFRAME_SETS)}, not {keyframes!r}")
    keyed, selected = [], []
    for fc in bone_curves(rig):
        times, _, generated = read_keys(rig, fc)
        keyed.append((fc, times[~generated]))
        if keyframes == "SELECTED":
            selected.append(times[selected_keys(fc)])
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


def bone_keys(rig, lo, hi):
    """Per mapped bone (rig.bones' order), the sorted whole frames in lo..hi with a key on any of
    its channels."""
    out = []
    for b in rig.bones:
        t = [keyed_times(rig, fc) for _, _, fc, _ in b.curves if fc is not None]
        t = np.concatenate(t) if t else np.zeros(0)
        out.append(np.unique(np.round(t[(t >= lo) & (t <= hi)])).astype(int))
    return out


@dataclass
class Knowledge:
    """What a fill knows besides its whole-pose keys: the partly known frames between them and,
    per frame, which joints (the root's position last); per bone, the frames it is not to write
    (its own keys there), or None for a bone it leaves alone."""
    keys: np.ndarray     # (K,) whole-pose keys: the windows' ends
    frames: np.ndarray   # (P,) partly known frames
    known: np.ndarray    # (P, J + 1)
    own: list
    unmapped: tuple = ()  # joints no bone carries: given (as their parents turn) on every frame


def knowledge(rig, keys, only=None, staggered=True):
    """Per-bone keys (`staggered`: staggered keys, a limb keyed alone as a pin) and, with `only`
    (bone names: Fill Selected Bones), every other mapped bone known on every frame. A frame is
    a whole key where every bone that has keys in the range (of `only`'s, with `only`) has one,
    and the range's first and last keys always are; the other keyed frames are partly known.
    Without `staggered` (keys chosen by selection, markers or every N) every key is whole."""
    J = len(rig.model.joint_names)
    none = [np.zeros(0, int)] * len(rig.bones)
    per = bone_keys(rig, keys[0], keys[-1]) if staggered else none  # not read unless needed
    filled = [only is None or b.name in only for b in rig.bones]
    keyed = [k for k, f in zip(per, filled) if f and len(k)]
    common = np.asarray(keys)
    for ks in keyed:
        common = common[among(common, ks)]
    whole = np.union1d(common, [keys[0], keys[-1]])
    if only is None:
        frames = np.setdiff1d(keys, whole)
    else:
        frames = np.setdiff1d(np.arange(whole[0] + 1, whole[-1]), whole)
    known = np.zeros((len(frames), J + 1), dtype=bool)
    mapped = set()
    for b, ks, f in zip(rig.bones, per, filled):
        cols = [b.joint] + ([J] if b.is_root else [])
        mapped.add(b.joint)
        known[:, cols] |= (among(frames, ks) if f else np.ones(len(frames), bool))[:, None]
    unmapped = [j for j in range(J) if j not in mapped]  # turn with their parents: as given
    known[:, unmapped] = True
    own = [np.intersect1d(ks, frames) if f else None for ks, f in zip(per, filled)]
    return Knowledge(whole, frames, known, own, tuple(unmapped))


@dataclass
class FillResult:
    keys: list       # the known frames
    written: int     # frames that received generated keys
    windows: int
    bones: int
    generated_keys: int = 0  # keys written over all channels (Key Reduction writes few)
    partial: int = 0         # frames where only some bones are known


def fill_action(obj, **options):
    """Generate the frames between the chosen keys of obj's action and key them in place, here
    and now: fill_steps' steps run in turn on this thread. Returns the FillResult."""
    return run_steps(fill_steps(obj, **options))


class Work:
    """The part of a fill that may run off Blender's main thread (numpy and torch, no bpy):
    `run()` returns what the fill's steps are sent back."""

    def __init__(self, run):
        self.run = run


WRITING = "writing"  # what fill_steps yields just before its first change to the action


def run_steps(steps):
    """Run a fill's steps (fill_steps, refill.refill_steps) to the end on this thread: each Work
    at once. Returns the steps' result."""
    reply = None
    try:
        while True:
            item = steps.send(reply)
            reply = item.run() if isinstance(item, Work) else None
    except StopIteration as done:
        return done.value
    finally:
        steps.close()


def fill_steps(obj, *, model, keyframes="KEYED", frame_range=None, key_every=10, step=1,
               graph=DEFAULT_GRAPH, spacing=8, markers=(), fps=None, bones_map=None, timings=None,
               progress=None, tolerance=None, strength=None, foot_lock=False,
               bake=False, only=None, rig=None, seed=0):
    """fill_action as a generator of steps, so that Blender can run between them: it yields None
    after each short slice of work on Blender's data, WRITING before its first change to it, and
    one Work, the model's fill, whose result it is sent back (run_steps runs it at once, a
    background job on a worker thread). Returns the FillResult.

    Nothing changes unless everything checks out: the keys are read and the whole fill made
    (core.pipeline) before any key is written. `timings` receives the seconds spent reading
    ("read"), filling ("model"), converting to channels ("convert") and writing ("write"), for
    model/tools/bench. `progress` gets the share of windows done (on the Work's thread).
    `bones_map` ({joint: bone}) overrides the saved mapping; `tolerance` (degrees, millimetres)
    turns on Key Reduction; `strength` ({part: 0..1}) blends parts toward Blender's
    interpolation; `only` (bone names): Fill Selected Bones; `rig`: obj's rig as open_rig opened
    it with these options (refill); `seed`: the variation (core.variation; 0 the one fill),
    remembered per gap on the action (seeds). Another frame rate than the model's (`fps`,
    default the scene's) is resampled; the keys themselves are never rewritten.
    """
    if graph not in FILL_GRAPHS + (DRAFT_GRAPH,):
        raise FillError(f"graph must be one of {', '.join(FILL_GRAPHS)}, not {graph!r}")
    if step < 1:
        raise FillError(f"step must be at least 1 frame, not {step}")
    if spacing < 1:
        raise FillError(f"keyframe spacing must be at least 1 frame, not {spacing}")
    variation.check_seed(seed)
    start = time.perf_counter()
    rig = rig or open_rig(obj, model, bones_map, bake)
    if fps is None:
        fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    with reading(rig):
        keys = key_frames(rig, keyframes=keyframes, frame_range=frame_range, key_every=key_every,
                          markers=markers)
        if only is not None:
            unknown = sorted(set(only) - {b.name for b in rig.bones})
            if unknown:
                raise FillError(f"bone(s) {', '.join(unknown[:4])} are not mapped bones of "
                                f"{obj.name!r}; select mapped bones (the SAR panel's Bone Mapping)")
        kn = knowledge(rig, keys, only, staggered=keyframes == "KEYED")
        clip, seen_vals = read_clip(rig, kn, pipeline.ratio(model, fps), only)
        keys = kn.keys
        spent = {"read": time.perf_counter() - start, "convert": 0.0, "write": 0.0}
        start = time.perf_counter()
        [(quats, root)] = yield Work(lambda: pipeline.fill(
            model, [clip], fps=fps, graph=graph, spacing=spacing, foot_lock=foot_lock,
            progress=progress, seed=seed))
        known_vals = [v[among(clip.frames, keys)] for v in seen_vals]
        spent["model"] = time.perf_counter() - start
        frames, values = yield from convert_steps(rig, keys, known_vals, quats, root, spent)
        if strength:
            start = time.perf_counter()
            values = blend_strength(rig, keys, known_vals, frames, values, strength)
            spent["convert"] += time.perf_counter() - start
        yield WRITING
        written, generated = yield from write_steps(rig, keys, known_vals, frames, values,
                                                    step=step, tolerance=tolerance, own=kn.own,
                                                    spent=spent)
        seeds.store(obj.animation_data.action, keys, seed)
        if timings is not None:
            timings.update(spent)
        return FillResult(keys=keys.tolist(), written=written, windows=len(keys) - 1,
                          bones=len(rig.bones), generated_keys=generated, partial=len(kn.frames))


def read_clip(rig, kn, ratio, only=None):
    """The pipeline's Clip of the keys `kn` (knowledge) and the context keys beside them
    (context_frames; `ratio`: model frames per scene frame), and the channel values read at the
    clip's frames, per mapped bone. The partly known frames are read as Blender shows them."""
    keyed = [keyed_times(rig, fc) for fc in bone_curves(rig)]
    seen = np.union1d(kn.keys, context_frames(np.concatenate(keyed), kn.keys, ratio))
    seen_vals = rig.sample(seen.astype(np.float64))
    quats, root = rig.to_canonical(seen_vals, seen)
    partial = None
    if len(kn.frames):
        pq, pr = rig.pose(kn.frames.astype(np.float64))
        partial = pipeline.Partial(kn.frames, pq, pr, kn.known)
    clip = pipeline.Clip(seen, quats, root, partial, span=(kn.keys[0], kn.keys[-1]),
                         pins=None if only is None else (), fixed=kn.unmapped)
    return clip, seen_vals


CONVERT_GAPS = 16  # gaps converted to channels in one step of fill_steps (~12 ms of 30 frames)


def convert_steps(rig, keys, known_vals, quats, root, spent):
    """to_channels over CONVERT_GAPS gaps at a time, yielding between them; returns (frames,
    values) as to_channels of all the gaps gives them. `spent["convert"]` gets the seconds."""
    frames, values = [], []
    for g in range(0, len(keys) - 1, CONVERT_GAPS):
        start = time.perf_counter()
        ks = keys[g:g + CONVERT_GAPS + 1]
        at = slice(ks[0] - keys[0], ks[-1] - keys[0] + 1)
        f, v = to_channels(rig, ks, [k[g:g + CONVERT_GAPS + 1] for k in known_vals],
                           quats[at], root[at])
        frames.append(f)
        values.append(v)
        spent["convert"] += time.perf_counter() - start
        yield
    return np.concatenate(frames), [np.concatenate(b) for b in zip(*values)]


def to_channels(rig, keys, known_vals, quats, root):
    """The generated frames strictly between keys and, per mapped bone, their channel values
    (F, C), each gap continuous with the key before it (Euler and quaternion signs): all gaps
    in one call, side by side."""
    frames = np.concatenate([np.arange(k0 + 1, k1) for k0, k1 in zip(keys[:-1], keys[1:])])
    gap = np.searchsorted(keys, frames) - 1  # the key before each frame
    values = rig.from_canonical(quats[frames - keys[0]], root[frames - keys[0]], known_vals,
                                frames, segment=gap)
    return frames, values


def write_keys(rig, keys, known_vals, frames, values, **options):
    """write_steps run to the end: (frames keyed, generated keys written over all channels)."""
    return run_steps(write_steps(rig, keys, known_vals, frames, values, **options))


def write_steps(rig, keys, known_vals, frames, values, *, step=1, tolerance=None, own=None,
                spent=None):
    """Key every `step`th generated frame (counted from the first key) in bulk; keys of mapped
    bones at the dropped generated frames are removed, and a channel without a key on one of
    `keys` gets one there. With `tolerance` (degrees, millimetres), Key Reduction: each channel
    gets as few Bezier keys as keep it within the angle, and every joint within the distance, of
    the dense fill (keyreduce.Reduction). `own` (per bone, the
    frames of its own keys among `frames`, or None: a bone not filled) leaves those alone.
    Yields after each bone (`spent["write"]` gets the seconds); returns (frames keyed, generated
    keys written over all channels)."""
    every = (frames - keys[0]) % step == 0 if tolerance is None else np.zeros(len(frames), bool)
    written = 0
    read = stale(rig)  # each curve's keys as read, true until write_curve writes it
    # metres per armature unit: the rig's legs against the model's, else the scene's Unit Scale
    metres = rig.scale if rig.model.offsets is not None else bpy.context.scene.unit_settings.scale_length
    reduction = tolerance and keyreduce.Reduction(rig, frames, values, tolerance, metres)
    for b, bone in enumerate(rig.bones):
        mine = np.ones(len(frames), bool) if own is None else ~among(frames, own[b]) \
            if own[b] is not None else np.zeros(len(frames), bool)
        if not mine.any():
            continue
        if b:
            yield
        start = time.perf_counter()
        keep = every & mine
        drop = set(frames[mine & ~keep].tolist())
        vals = values[b][keep]
        for c, (path, i, fc, _) in enumerate(bone.curves):
            if fc is None:
                fc = new_curve(rig.cbag, path, i, bone.name)
            write_curve(fc, frames[keep], vals[:, c], drop, frames[keep],
                        fill_in=(keys, known_vals[b][:, c]), known=read.get(fc.as_pointer()))
            if tolerance is None:
                written += int(keep.sum())
                continue
            reduction.reduce(b, c, fc, mine)
        if spent is not None:
            spent["write"] += time.perf_counter() - start
    if reduction:
        start = time.perf_counter()
        for _ in reduction.bound_joints():
            yield
        written = reduction.written()
        if spent is not None:
            spent["write"] += time.perf_counter() - start
    return (int(every.sum()) if tolerance is None else len(frames)), written
