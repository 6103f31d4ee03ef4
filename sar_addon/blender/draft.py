"""Live Fill's fill while a key moves: the gaps beside one key refilled and written in place, so
that the keys a transform holds stay where it put them. A transform keeps pointers into the
curves' keys, so a write here adds and removes no key: it sets the values of the generated keys
already on the gaps' frames (and moves their handles with them), through bulk writes that tag
no update; an update would evaluate the action again and put a bone posed in the viewport back
on its key. In the viewport the pose of a keyed frame stands for its key until it is keyed.
"""
import bpy
import numpy as np

from . import fill, refill, seeds
from ..core import pipeline, variation
from ..core.frames import among
from .controls import ControlRig, open_rig
from .fcurves import GENERATED, reading, stale
from .strength import blend as blend_strength


def gaps_beside(keys, frame):
    """(first, last) keys around the key at `frame` (the gaps on either side of it, at most
    two), or None where `frame` is no key of `keys` or no gap is beside it."""
    keys = np.asarray(keys)
    at = np.flatnonzero(keys == frame)
    if not len(at) or len(keys) < 2:
        return None
    i = int(at[0])
    return int(keys[max(i - 1, 0)]), int(keys[min(i + 1, len(keys) - 1)])


def posed(rig, frame):
    """Make `rig` read the pose bones' current channels at `frame` in place of what its curves
    say there: the pose set in the viewport, not yet keyed. Its sample is what rig.pose and
    fill.read_clip read through."""
    sample = rig.sample

    def with_pose(frames):
        values = sample(frames)
        rows = np.flatnonzero(np.asarray(frames) == frame)
        for b, v in zip(rig.bones, values):
            for c, (path, i, _, _) in enumerate(b.curves):
                v[rows, c] = rig.obj.path_resolve(path)[i]
        return values

    rig.sample = with_pose
    return rig


def write_in_place(rig, frames, values, own=None):
    """Set the generated keys of the mapped bones at `frames` to `values` (per bone (F, C)),
    moving each key's handles by as much as its value: no key added or removed, no update
    tagged. `own` (per bone, the frames of its own keys, or None) are left alone. Returns the
    keys set."""
    written = 0
    for b, bone in enumerate(rig.bones):
        mine = np.ones(len(frames), bool) if own is None or own[b] is None \
            else ~among(frames, own[b])
        at_frames = frames[mine]
        if not len(at_frames):
            continue
        for c, (_, _, fc, _) in enumerate(bone.curves):
            if fc is None:
                continue
            kp, n = fc.keyframe_points, len(fc.keyframe_points)
            fields = {name: np.empty(2 * n, np.float32)
                      for name in ("co", "handle_left", "handle_right")}
            types = np.empty(n, np.int32)
            kp.foreach_get("type", types)
            for name, a in fields.items():
                kp.foreach_get(name, a)
            times = np.round(fields["co"][0::2]).astype(np.int64)
            at = np.minimum(np.searchsorted(at_frames, times), len(at_frames) - 1)
            hit = (types == GENERATED) & (at_frames[at] == times)
            new = values[b][mine, c][at[hit]].astype(np.float32)
            delta = new - fields["co"][1::2][hit]
            for name, a in fields.items():
                a[1::2][hit] = new if name == "co" else a[1::2][hit] + delta
                kp.foreach_set(name, a)
            written += int(hit.sum())
    return written


def fill_beside(obj, frame, *, model, pose=False, **options):
    """Refill the gaps beside obj's key at `frame` and write them in place (write_in_place),
    each gap with the seed stored for it (two seeds: each gap alone), remembered as
    refill.DRAFTED; `pose`: the pose bones' channels at `frame` stand for that key. `options`:
    fill_range's. Returns the (first, last) keys refilled, or None where no gap is beside
    `frame` or the rig moves through controls (only Blender evaluates those, at a frame set)."""
    rig = open_rig(obj, model, options.get("bones_map"), options.get("bake", False))
    if isinstance(rig, ControlRig):
        return None
    if options.get("fps") is None:
        options["fps"] = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    if pose:
        posed(rig, frame)
    kept = seeds.stored(obj.animation_data.action)
    with reading(rig):
        span = gaps_beside(fill.key_frames(rig, keyframes="KEYED"), frame)
        if span is None:
            return None
        gaps = [(span[0], frame), (frame, span[1])] if span[0] < frame < span[1] else [span]
        chosen = [variation.seed_at(kept, *g) for g in gaps]
        if len(set(chosen)) == 1:
            gaps, chosen = [span], chosen[:1]
        for gap, seed in zip(gaps, chosen):
            fill_range(rig, gap, model=model, seed=seed, **options)
    return span


def fill_range(rig, span, *, model, graph, fps, seed=0, spacing=8, foot_lock=False,
               strength=None, **_):
    """The fill of the keys of `span` (first, last) as fill.fill_steps makes it (keys, context
    and seed alike), written in place and remembered as refill.DRAFTED. Key Reduction and Step
    (in `_`, with the mapping and Bake, which open_rig took) change which keys a fill writes,
    and no key is added here: their generated keys take the fill's values where they are."""
    keys = fill.key_frames(rig, keyframes="KEYED", frame_range=span)
    kn = fill.knowledge(rig, keys)
    clip, seen_vals = fill.read_clip(rig, kn, pipeline.ratio(model, fps))
    [(quats, root)] = pipeline.fill(model, [clip], fps=fps, graph=graph, spacing=spacing,
                                    foot_lock=foot_lock, seed=seed)
    known_vals = [v[among(clip.frames, kn.keys)] for v in seen_vals]
    frames, values = fill.run_steps(fill.convert_steps(rig, kn.keys, known_vals, quats, root,
                                                       {"convert": 0.0}))
    if strength:
        values = blend_strength(rig, kn.keys, known_vals, frames, values, strength)
    stale(rig)
    write_in_place(rig, frames, values, kn.own)
    refill.mark(rig, list(zip(kn.keys[:-1].tolist(), kn.keys[1:].tolist())))
