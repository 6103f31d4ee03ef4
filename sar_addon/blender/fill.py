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

from ..core import rotations as rot, sequence
from ..core.footlock import lock_feet
from ..core.holds import limit_holds
from ..core.joint_keys import meet_joint_keys
from ..core.mapping import PARTS
from ..core.pins import LIMBS, meet_pins
from ..core.skeleton import Skeleton, forward_kinematics
from ..core.sequence import DEFAULT_GRAPH, GRAPHS, FillError, SlerpModel, TorchModel, load_model  # noqa: F401 (API)
from . import keyreduce
from .fcurves import (GENERATED, KEY_FIELDS, channelbag,  # noqa: F401 (channelbag: API)
                      is_generated, key_co, new_curve, read_keys, reading, stale)
from .controls import open_rig
from .rig import Rig  # noqa: F401 (API)
from .strength import blend as blend_strength

MAX_RANGE = 100_000          # frames; beyond this a fill is surely a typo
KEYFRAME_SETS = ("KEYED", "SELECTED", "MARKERS", "EVERY")
SORT_WORK = 100_000          # old keys x new keys above which a write sorts them (_in_time_order)

# ---- keys, ranges and windows --------------------------------------------------------------

def _bone_curves(rig):
    """Every F-curve of a mapped bone (any channel), which decides the keyed frames."""
    prefixes = tuple(f'pose.bones["{bpy.utils.escape_identifier(b.name)}"].' for b in rig.bones)
    return [fc for fc in rig.cbag.fcurves if fc.data_path.startswith(prefixes)]


def _key_times(fc, generated=False):
    """The frames of fc's keys; those a fill wrote (type GENERATED) only with `generated`."""
    times = key_co(fc.keyframe_points)[:, 0]
    return times if generated else times[~is_generated(fc)]


def _selected(fc):
    """(n,) True on the keys of fc whose key point is selected."""
    sel = np.empty(len(fc.keyframe_points), dtype=bool)
    fc.keyframe_points.foreach_get("select_control_point", sel)
    return sel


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
    for fc in _bone_curves(rig):
        times, _, generated = read_keys(rig, fc)
        keyed.append((fc, times[~generated]))
        if keyframes == "SELECTED":
            selected.append(times[_selected(fc)])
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
        common = common[_among(common, ks)]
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
        known[:, cols] |= (_among(frames, ks) if f else np.ones(len(frames), bool))[:, None]
    unmapped = [j for j in range(J) if j not in mapped]  # turn with their parents: as given
    known[:, unmapped] = True
    own = [np.intersect1d(ks, frames) if f else None for ks, f in zip(per, filled)]
    return Knowledge(whole, frames, known, own, tuple(unmapped))


def _write_curve(fc, frames, values, drop, generated=(), fill_in=None):
    """Set keys (frames (n,), values (n,)) in bulk; overwrite keys at those frames, remove keys at
    `drop` frames; every other key keeps its exact values. `fill_in` (frames, values): keys set
    only where fc has none. The keys at `generated` frames are typed GENERATED, so that the next
    fill can tell them from the animator's. Each of the curve's fields is read once (after a
    removal, twice): on a long curve each read costs tens of microseconds."""
    kp = fc.keyframe_points
    co = key_co(kp)
    gone = np.flatnonzero(_among(np.round(co[:, 0]), list(drop))) if drop else ()
    for i in gone[::-1]:
        kp.remove(kp[int(i)], fast=True)
    if len(gone):
        co = key_co(kp)
    n = len(kp)
    frames, values = np.asarray(frames).astype(np.int64), np.asarray(values, dtype=np.float32)
    have = np.round(co[:, 0]).astype(np.int64)
    if fill_in is not None:
        lack = ~_among(fill_in[0], have)
        frames = np.concatenate([frames, np.asarray(fill_in[0], np.int64)[lack]])
        values = np.concatenate([values, np.asarray(fill_in[1], np.float32)[lack]])
    order = np.argsort(have, kind="stable")  # the last key of a frame, should there be two
    at = np.searchsorted(have[order], frames, side="right") - 1
    hit = (at >= 0) & (have[order][np.maximum(at, 0)] == frames) if n else np.zeros(len(frames), bool)
    if hit.all() and 8 * len(frames) < n:  # a few keys of a long curve (a refill): one by one
        _set_keys(fc, order[at], values, _among(frames, generated))
        return
    sel = _selected(fc)
    co[order[at[hit]], 1] = values[hit]
    new = np.stack([frames[~hit], values[~hit]], -1).astype(np.float32)
    kp.add(len(new))
    co = np.concatenate([co, new])
    kp.foreach_set("co", co.ravel())
    kp.foreach_set("select_control_point", np.concatenate([sel, np.zeros(len(new), bool)]))
    if len(generated):
        types = np.empty(len(kp), dtype=np.int32)
        kp.foreach_get("type", types)
        types[_among(np.round(co[:, 0]), generated)] = GENERATED
        kp.foreach_set("type", types)
    if n * len(new) > SORT_WORK:
        _in_time_order(kp, co[:, 0])
    fc.update()


def _among(a, b):
    """np.isin(a, b) for frame numbers, by a binary search: np.isin sorts both arrays, which on
    a curve's few dozen keys costs three times as much, and it runs several times per curve."""
    b = np.sort(np.asarray(b, dtype=np.float64).ravel())
    a = np.asarray(a)
    if not len(b):
        return np.zeros(a.shape, dtype=bool)
    return b[np.minimum(np.searchsorted(b, a), len(b) - 1)] == a


def _in_time_order(kp, times):
    """Put the keys (their frames `times`) in time order, every stored field with its key: keys
    added at the end are out of order, and F-Curve.update() sorts them by swaps, about one per
    old key and new key (0.1 s on a 30,000-key curve against 0.03 s here)."""
    order = np.argsort(times, kind="stable")
    if (order == np.arange(len(order))).all():
        return
    for name, width, dtype in KEY_FIELDS:
        values = np.empty(len(kp) * width, dtype=dtype)
        kp.foreach_get(name, values)
        kp.foreach_set(name, values.reshape(len(kp), width)[order].ravel())


def _set_keys(fc, index, values, generated):
    """Set the values of fc's keys at `index` (and type GENERATED where `generated`) one by one:
    for a few keys of a long curve, cheaper than reading and writing all of it."""
    kp = fc.keyframe_points
    for i, v, g in zip(index.tolist(), values.tolist(), generated.tolist()):
        k = kp[i]
        k.co[1] = v
        if g and k.type != 'GENERATED':
            k.type = 'GENERATED'
    fc.update()


@dataclass
class FillResult:
    keys: list       # the known frames
    written: int     # frames that received generated keys
    windows: int
    bones: int
    generated_keys: int = 0  # keys written over all channels (Key Reduction writes few)
    partial: int = 0         # frames where only some bones are known


def fill_action(obj, *, model, keyframes="KEYED", frame_range=None, key_every=10, step=1,
                graph=DEFAULT_GRAPH, spacing=8, markers=(), fps=None, bones_map=None, timings=None,
                progress=None, tolerance=None, strength=None, foot_lock=False,
                bake=False, only=None, rig=None):
    """Generate the frames between the chosen keys of obj's action and key them in place.

    Nothing changes unless everything checks out: inputs are validated, the model runs on every
    window, and only then are keys written. A `timings` dict receives the seconds spent reading
    keys into canonical poses ("read"), in the model ("model"), converting its output back to
    channels ("convert") and writing keys ("write"), for model/tools/bench.py. `progress` is called
    with the share of windows done, from 0 to 1 (the operator drives the cursor's progress).
    `bones_map` ({joint: bone}) overrides the mapping saved on the armature or found by name.
    `tolerance` (degrees, millimetres) turns on Key Reduction (sparse Bezier keys; `step` unused).
    `strength` ({part: 0..1}, strength.PARTS) blends parts toward Blender's interpolation.
    `foot_lock` pins planted feet in the generated frames (footlock; needs the model's skeleton).
    A rig with a control table (Rigify's) is read from its deform bones and keyed on its controls
    (controls.ControlRig); `bake` keys the mapped deform bones even where constraints move them.
    Keys on some bones only are known per joint (`knowledge`): staggered keys, a limb keyed alone
    between whole keys (a pin, `pins.meet_pins`), and with `only` (bone names) Fill Selected
    Bones, every other bone as it is on every frame. `rig`: obj's rig as open_rig opened it
    with these options, whose key reads a caller has made already (refill).

    Other frame rates than the model's (`fps`, default the scene's) are resampled: the sequence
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
    if foot_lock and model.offsets is None:
        raise FillError("Foot Lock needs the SAR model's skeleton; turn it off to fill by SLERP")
    start = time.perf_counter()
    rig = rig or open_rig(obj, model, bones_map, bake)
    with reading(rig):
        keys = key_frames(rig, keyframes=keyframes, frame_range=frame_range, key_every=key_every,
                          markers=markers)
        if only is not None:
            unknown = sorted(set(only) - {b.name for b in rig.bones})
            if unknown:
                raise FillError(f"bone(s) {', '.join(unknown[:4])} are not mapped bones of "
                                f"{obj.name!r}; select mapped bones (the SAR panel's Bone Mapping)")
        kn = knowledge(rig, keys, only, staggered=keyframes == "KEYED")
        keys = kn.keys
        if fps is None:
            fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
        keyed = [keyed_times(rig, fc) for fc in _bone_curves(rig)]
        seen = np.union1d(keys, context_frames(np.concatenate(keyed), keys, _ratio(model, fps)))
        seen_vals = rig.sample(seen.astype(np.float64))
        quats, root = rig.to_canonical(seen_vals, seen)
        partial = None
        if len(kn.frames):
            pq, pr = rig.pose(kn.frames.astype(np.float64))  # as Blender shows them now
            partial = (kn.frames, pq, pr, kn.known)
        spent = {"read": time.perf_counter() - start}
        start = time.perf_counter()
        quats, root = generate(model, seen, quats, root, fps=fps, graph=graph, spacing=spacing,
                               progress=progress, partial=partial, span=(keys[0], keys[-1]))
        frame = np.arange(seen[0], seen[-1] + 1)
        known = np.isin(frame, seen)
        if partial is not None and model.offsets is not None:  # SLERP has its corners at every key
            quats, root = meet_joint_keys(quats, root, np.flatnonzero(known), kn.frames - seen[0],
                                          kn.known)
        if partial is not None and only is None and model.offsets is not None:
            quats, root = meet_pins(quats, root, np.flatnonzero(known),
                                    pin_targets(model, kn, partial, seen[0]), model.parents,
                                    model.offsets, model.joint_names)
        if foot_lock:
            legs = [model.joint_names.index(j) for p in ("leg_l", "leg_r") for j in PARTS[p]]
            held = np.isin(frame, kn.frames[kn.known[:, legs].any(1)])  # a keyed leg stays put
            quats, root = lock_feet(quats, root, known | held, model.parents, model.offsets,
                                    model.joint_names, fps)
        if model.offsets is not None:
            quats, root = limit_holds(quats, root, known | np.isin(frame, kn.frames), model.parents,
                                      model.offsets, model.joint_names)
        span = slice(keys[0] - seen[0], keys[-1] - seen[0] + 1)  # back to the chosen keys' frames
        quats, root = quats[span], root[span]
        known_vals = [v[_among(seen, keys)] for v in seen_vals]
        spent["model"] = time.perf_counter() - start
        start = time.perf_counter()
        frames, values = to_channels(rig, keys, known_vals, quats, root)
        if strength:
            values = blend_strength(rig, keys, known_vals, frames, values, strength)
        spent["convert"] = time.perf_counter() - start
        start = time.perf_counter()
        written, generated = write_keys(rig, keys, known_vals, frames, values, step=step,
                                        tolerance=tolerance, own=kn.own)
        spent["write"] = time.perf_counter() - start
        if timings is not None:
            timings.update(spent)
        return FillResult(keys=keys.tolist(), written=written, windows=len(keys) - 1,
                          bones=len(rig.bones), generated_keys=generated, partial=len(kn.frames))


def pin_targets(model, kn, partial, first):
    """[(frame from `first`, end joint, target)] of each limb (pins.LIMBS) keyed alone on a
    partly known frame whose hips' place is not: the limb's end where the pose shown then puts
    it. Alone: no bone outside the limb's part (mapping.PARTS) is keyed there, so two arms keyed
    together, or an arm with the spine, are staggered keys (timing), not a pin (a place)."""
    frames, pq, pr, known = partial
    names = list(model.joint_names)
    fixed = set(kn.unmapped) if kn is not None else set()
    part_of = {j: set(js) for js in PARTS.values() for j in js}
    sk = Skeleton.of_model(names, model.parents, model.offsets)
    pos = forward_kinematics(pq, pr, sk)[1]
    out = []
    for i, f in enumerate(frames):
        if known[i, -1]:
            continue
        keyed = {names[j] for j in np.flatnonzero(known[i, :-1]) if j not in fixed}
        for end, limb in LIMBS.items():
            if set(limb) <= keyed <= part_of[end]:
                out.append((int(f - first), end, pos[i, names.index(end)]))
    return out


def _ratio(model, fps):
    """Model frames per scene frame."""
    return 1.0 if model.fps is None else model.fps / fps


def generate(model, keys, quats, root, *, fps, graph, spacing, progress=None, partial=None,
             span=None):
    """Canonical poses (quats (F, J, 4), root (F, 3)) of every frame from the first key to the
    last, from the keys' poses (K, J, 4), (K, 3): the model runs on its own time grid, one
    window per gap (sequence.fill_chains). `partial` (frames (P,), quats (P, J, 4), root (P, 3),
    known (P, J + 1)) are the partly known frames between the keys. `span` (first, last key):
    the gaps outside it are context, which their first fill alone serves."""
    ratio = _ratio(model, fps)
    chain = [rot.quat_to_aa(quats).astype(np.float32), root.astype(np.float32)]
    if partial is not None and len(partial[0]):
        pf, pq, pr, pk = partial
        both = np.union1d(keys, pf)
        grid = sequence.model_grid(both, ratio)  # no two frames on one model frame
        at, pat = grid[np.isin(both, keys)], grid[np.isin(both, pf)]
        chain += [at, (pat, rot.quat_to_aa(pq).astype(np.float32), pr.astype(np.float32), pk)]
    else:
        chain.append(sequence.model_grid(keys, ratio))
    only = None
    if span is not None:
        only = [np.flatnonzero((keys[:-1] >= span[0]) & (keys[1:] <= span[1])).tolist()]
    [(r_out, t_out)] = sequence.fill_chains(model, [tuple(chain)], graph=graph, spacing=spacing,
                                            progress=progress, only=only)
    return sequence.resample(r_out, t_out, np.arange(keys[-1] - keys[0] + 1) * ratio)


def to_channels(rig, keys, known_vals, quats, root):
    """The generated frames strictly between keys and, per mapped bone, their channel values
    (F, C), each gap continuous with the key before it (Euler and quaternion signs): all gaps
    in one call, side by side."""
    frames = np.concatenate([np.arange(k0 + 1, k1) for k0, k1 in zip(keys[:-1], keys[1:])])
    gap = np.searchsorted(keys, frames) - 1  # the key before each frame
    values = rig.from_canonical(quats[frames - keys[0]], root[frames - keys[0]], known_vals,
                                frames, segment=gap)
    return frames, values


def write_keys(rig, keys, known_vals, frames, values, *, step=1, tolerance=None, own=None):
    """Key every `step`th generated frame (counted from the first key) in bulk; keys of mapped
    bones at the dropped generated frames are removed, and a channel without a key on one of
    `keys` gets one there. With `tolerance` (degrees, millimetres), Key Reduction: each channel
    gets as few Bezier keys as keep it within the tolerance (keyreduce). `own` (per bone, the
    frames of its own keys among `frames`, or None: a bone not filled) leaves those alone.
    Returns (frames keyed, generated keys written over all channels)."""
    every = (frames - keys[0]) % step == 0 if tolerance is None else np.zeros(len(frames), bool)
    written = 0
    stale(rig)
    # metres per armature unit: the rig's legs against the model's, else the scene's Unit Scale
    metres = rig.scale if rig.model.offsets is not None else bpy.context.scene.unit_settings.scale_length
    for b, bone in enumerate(rig.bones):
        mine = np.ones(len(frames), bool) if own is None else ~_among(frames, own[b]) \
            if own[b] is not None else np.zeros(len(frames), bool)
        if not mine.any():
            continue
        keep = every & mine
        drop = set(frames[mine & ~keep].tolist())
        vals = values[b][keep]
        for c, (path, i, fc, _) in enumerate(bone.curves):
            if fc is None:
                fc = new_curve(rig.cbag, path, i, bone.name)
            _write_curve(fc, frames[keep], vals[:, c], drop, frames[keep],
                         fill_in=(keys, known_vals[b][:, c]))
            if tolerance is None:
                written += int(keep.sum())
                continue
            tol = keyreduce.channel_tolerance(path, *tolerance, metres)
            written += len(keyreduce.reduce_curve(fc, frames[mine], values[b][mine, c], tol))
    return (int(every.sum()) if tolerance is None else len(frames)), written
