"""The F-curves of an armature's action: its channelbag (5.0 layered actions and 4.5's), new curves,
every stored field of a key, which a failed fill, strength and Key Reduction read and put back, and
a fill's reads of its keys (each curve once while `reading`) and of its values at given frames."""
import hashlib
from contextlib import contextmanager

import bpy
import numpy as np
from bpy_extras import anim_utils

from ..core.errors import FillError
from ..core.frames import among

# Every stored property of a key, (name, values per key, dtype): what a failed fill puts back.
KEY_FIELDS = (("co", 2, np.float32), ("handle_left", 2, np.float32), ("handle_right", 2, np.float32),
              ("interpolation", 1, np.int32), ("handle_left_type", 1, np.int32),
              ("handle_right_type", 1, np.int32), ("easing", 1, np.int32), ("type", 1, np.int32),
              ("back", 1, np.float32), ("amplitude", 1, np.float32), ("period", 1, np.float32),
              ("select_control_point", 1, bool), ("select_left_handle", 1, bool),
              ("select_right_handle", 1, bool))
KEY_TYPES = ("KEYFRAME", "BREAKDOWN", "MOVING_HOLD", "EXTREME", "JITTER", "GENERATED")
GENERATED = KEY_TYPES.index("GENERATED")  # the type of the keys a fill writes (Blender's own)
MEMO = "_keys_read"  # a rig's attribute while `reading` it
SORT_WORK = 100_000  # old keys x new keys above which a write sorts them (in_time_order)
PER_KEY = 40  # a key's value set alone costs about what 40 keys' values written in bulk cost


def snapshot(cbag):
    """The action's curves and groups, key by key, as `restore` needs them."""
    curves = {}
    for fc in cbag.fcurves:
        n = len(fc.keyframe_points)
        state = []
        for name, width, dtype in KEY_FIELDS:
            values = np.empty(n * width, dtype=dtype)
            fc.keyframe_points.foreach_get(name, values)
            state.append((name, values))
        curves[fc.data_path, fc.array_index] = (n, state)
    return curves, {g.name for g in cbag.groups}


def restore(cbag, saved):
    """Put the action back exactly as `snapshot` saw it: a fill that fails, at any point, leaves
    no trace (curves it created are removed, keys it added, moved or changed are reset)."""
    curves, groups = saved
    for fc in list(cbag.fcurves):
        if (fc.data_path, fc.array_index) not in curves:
            cbag.fcurves.remove(fc)
            continue
        n, state = curves[fc.data_path, fc.array_index]
        kp = fc.keyframe_points
        for i in reversed(range(n, len(kp))):
            kp.remove(kp[i], fast=True)
        kp.add(n - len(kp))
        for name, values in state:
            kp.foreach_set(name, values)
        fc.update()
    for g in [g for g in cbag.groups if g.name not in groups]:
        cbag.groups.remove(g)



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


def fingerprint(obj):
    """A hash of every key of obj's action (frames, values, types), or None without one: what
    tells that the keys changed since it was taken."""
    try:
        cbag = channelbag(obj)
    except FillError:
        return None
    h = hashlib.sha1()
    for fc in cbag.fcurves:
        kp = fc.keyframe_points
        co = np.empty(2 * len(kp), dtype=np.float32)
        types = np.empty(len(kp), dtype=np.int32)
        kp.foreach_get("co", co)
        kp.foreach_get("type", types)
        h.update(f"{fc.data_path}{fc.array_index}".encode())
        h.update(co.tobytes())
        h.update(types.tobytes())
    return h.hexdigest()


def is_generated(fc):
    """(n,) True on the keys of fc that a fill wrote."""
    types = np.empty(len(fc.keyframe_points), dtype=np.int32)
    fc.keyframe_points.foreach_get("type", types)
    return types == GENERATED


@contextmanager
def reading(rig):
    """Inside it, read_keys reads each of rig's curves from Blender once, until the fill writes
    (`stale`): a fill reads each curve for its key set, its per-bone keys and its context, and on
    a long action each read of every curve costs milliseconds. Outside it every read is fresh."""
    mine = MEMO not in rig.__dict__
    if mine:
        setattr(rig, MEMO, {})
    try:
        yield rig
    finally:
        if mine:
            rig.__dict__.pop(MEMO, None)


def stale(rig):
    """What `reading` has read of rig's curves is out of date (they are about to be written):
    from here every read is fresh. Returns what it had read, {curve pointer: read_keys}, which
    stays true of each curve until that curve is written (write_curve's `known`)."""
    return rig.__dict__.pop(MEMO, None) or {}


def read_keys(rig, fc):
    """(frames, values, generated) of fc's keys, one read of each field (see `reading`)."""
    memo = rig.__dict__.get(MEMO)
    got = None if memo is None else memo.get(fc.as_pointer())
    if got is None:
        co = key_co(fc.keyframe_points)
        got = (co[:, 0], co[:, 1], is_generated(fc))
        if memo is not None:
            memo[fc.as_pointer()] = got
    return got


def key_co(kp):
    """(n, 2) frames and values of the keys `kp`, float32 as Blender keeps them."""
    co = np.empty(2 * len(kp), dtype=np.float32)
    kp.foreach_get("co", co)
    return co.reshape(-1, 2)


def values_at(fc, frames, default=0.0, keys=None):
    """fc.evaluate at each of `frames` (float64; `default` throughout where fc is None). Given
    fc's keys (frames, values), a frame with a key on it takes that key's own value, which is what
    evaluate returns there to the bit (tests/test_addon_fill.py), without a call: a fill reads
    every curve at its keys' frames, and a call per frame and curve was most of that read. A curve
    with modifiers, or with two keys on one frame, is evaluated throughout."""
    frames = np.asarray(frames, dtype=np.float64)
    if fc is None:
        return np.full(len(frames), default, dtype=np.float64)
    out = np.empty(len(frames))
    hit = np.zeros(len(frames), dtype=bool)
    times = None if keys is None else np.asarray(keys[0], dtype=np.float64)
    if times is not None and len(times) and not len(fc.modifiers) and (np.diff(times) > 0).all():
        at = np.minimum(np.searchsorted(times, frames), len(times) - 1)
        hit = times[at] == frames
        out[hit] = keys[1][at[hit]]
    for i in np.flatnonzero(~hit):
        out[i] = fc.evaluate(frames[i])
    return out


def read_now(rig, fc):
    """(frames, values) of fc's keys as `reading` has them, or None outside it (a read of its own
    costs more than evaluating a few frames)."""
    return read_keys(rig, fc)[:2] if MEMO in rig.__dict__ else None


def new_curve(cbag, path, index, group):
    try:
        return cbag.fcurves.new(path, index=index, group_name=group)
    except TypeError:  # Blender 4.5 channelbags and legacy actions: no group_name
        fc = cbag.fcurves.new(path, index=index)
        grp = cbag.groups.get(group) or cbag.groups.new(group)
        fc.group = grp
        return fc


def bone_curves(rig):
    """Every F-curve of a mapped bone (any channel), which decides the keyed frames."""
    prefixes = tuple(f'pose.bones["{bpy.utils.escape_identifier(b.name)}"].' for b in rig.bones)
    return [fc for fc in rig.cbag.fcurves if fc.data_path.startswith(prefixes)]


def key_times(fc, generated=False):
    """The frames of fc's keys; those a fill wrote (type GENERATED) only with `generated`."""
    times = key_co(fc.keyframe_points)[:, 0]
    return times if generated else times[~is_generated(fc)]


def selected_keys(fc):
    """(n,) True on the keys of fc whose key point is selected."""
    sel = np.empty(len(fc.keyframe_points), dtype=bool)
    fc.keyframe_points.foreach_get("select_control_point", sel)
    return sel


def write_curve(fc, frames, values, drop, generated=(), fill_in=None, known=None):
    """Set keys (frames (n,), values (n,)) in bulk; overwrite keys at those frames, remove keys at
    `drop` frames; every other key keeps its exact values. `fill_in` (frames, values): keys set
    only where fc has none. The keys at `generated` frames are typed GENERATED, so that the next
    fill can tell them from the animator's. Each of the curve's fields is read once (after a
    removal, twice), or not at all given `known`, fc's read_keys since it was last written: on a
    long curve each read costs a fifth of a millisecond."""
    kp = fc.keyframe_points
    if known is not None and len(known[0]) == len(kp):
        co = np.stack(known[:2], -1).astype(np.float32, copy=False)
    else:
        co, known = key_co(kp), None
    gone = np.flatnonzero(among(np.round(co[:, 0]), list(drop))) if drop else ()
    for i in gone[::-1]:
        kp.remove(kp[int(i)], fast=True)
    if len(gone):
        co, known = key_co(kp), None
    n = len(kp)
    frames, values = np.asarray(frames).astype(np.int64), np.asarray(values, dtype=np.float32)
    have = np.round(co[:, 0]).astype(np.int64)
    # the keys in time order (a curve's keys are, but for keys just added), the last key of a
    # frame where there are two
    in_order = not (np.diff(have) < 0).any()
    order = np.arange(n) if in_order else np.argsort(have, kind="stable")
    ordered = have if in_order else have[order]
    if fill_in is not None:
        wanted = np.asarray(fill_in[0], np.int64)
        lack = ordered[np.minimum(np.searchsorted(ordered, wanted), n - 1)] != wanted if n \
            else np.ones(len(wanted), bool)
        frames = np.concatenate([frames, wanted[lack]])
        values = np.concatenate([values, np.asarray(fill_in[1], np.float32)[lack]])
    at = np.searchsorted(ordered, frames, side="right") - 1
    hit = (at >= 0) & (ordered[np.maximum(at, 0)] == frames) if n else np.zeros(len(frames), bool)
    if hit.all() and in_order and not len(gone):  # every frame has its key (a refill)
        index = order[at]
        retype = among(frames, generated) & ~(is_generated(fc) if known is None else known[2])[index]
        set_keys(fc, co, index, values, retype)
        return
    sel = selected_keys(fc)
    co[order[at[hit]], 1] = values[hit]
    new = np.stack([frames[~hit], values[~hit]], -1).astype(np.float32)
    kp.add(len(new))
    co = np.concatenate([co, new])
    kp.foreach_set("co", co.ravel())
    kp.foreach_set("select_control_point", np.concatenate([sel, np.zeros(len(new), bool)]))
    if len(generated):
        types = np.empty(len(kp), dtype=np.int32)
        kp.foreach_get("type", types)
        types[among(np.round(co[:, 0]), generated)] = GENERATED
        kp.foreach_set("type", types)
    if n * len(new) > SORT_WORK:
        in_time_order(kp, co[:, 0])
    fc.update()


def in_time_order(kp, times):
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


def set_keys(fc, co, index, values, retype):
    """Set the changed values of fc's keys at `index` (`co`: all its keys as read, changed in
    place), type GENERATED those at `retype`, and recalculate the handles without update()'s
    sort (no key moves): one by one for a few keys of a long curve, else in one bulk write
    (PER_KEY). bpy writes no slice in bulk and recalculates no fewer handles than the curve's,
    yet Blender's recalculation (0.2 us a key) costs less than two handles set from here (10 us)
    until a key in 50 changes, and with Continuous Acceleration, the default, a key's handles
    read its whole run: only Blender's equal a full write's (model/tools/refill_write)."""
    changed = (co[index, 1] != values) | retype
    index, values, retype = index[changed], values[changed], retype[changed]
    if not len(index):
        return
    kp = fc.keyframe_points
    if PER_KEY * len(index) < len(kp):
        first = int(index.min())
        keys = kp[first:int(index.max()) + 1]
        for i, v in zip((index - first).tolist(), values.tolist()):
            keys[i].co[1] = v
    else:
        co[index, 1] = values
        kp.foreach_set("co", co.ravel())
    if retype.any():
        types = np.empty(len(kp), dtype=np.int32)
        kp.foreach_get("type", types)
        types[index[retype]] = GENERATED
        kp.foreach_set("type", types)
    kp.handles_recalc()
