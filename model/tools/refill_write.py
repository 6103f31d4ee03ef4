"""The ways through bpy to write a refill's changed keys, measured against a full rewrite: why
fcurves.set_keys sets the changed values one by one and lets Blender recalculate the handles.

    python -m model.tools.refill_write [--frames 3000] [--smoothing CONT_ACCEL|NONE] [--rounds 5]

On the demo rig (bench_fill.demo_rig) keyed on every frame, 4 gaps of 30 frames get new values on
each of 69 curves (22 bones' rotations and the root's location), once per way: its CPU seconds
(the fastest of interleaved rounds), its largest handle and FCurve.evaluate difference from a full
rewrite, and the largest change it makes beyond the written keys and one key each side. bpy writes
no slice of a curve's keys and recalculates the handles of no fewer than all of them, so every way
pays per changed key through RNA or per key of the curve in C.
"""
import argparse
import sys
import time

import numpy as np

GAP = 30
CURVES = 69
F32 = np.float32


def action(frames, smoothing):
    """The demo rig keyed on each of 1..frames + 1, its CURVES curves (auto_smoothing
    `smoothing`) written as a fill writes them."""
    from model.tools.bench_fill import demo_rig
    from sar_addon.blender.fcurves import channelbag, key_co, write_curve
    obj = demo_rig(frames // GAP + 1, GAP + 1)
    curves = [fc for fc in channelbag(obj).fcurves if "rotation" in fc.data_path][:CURVES - 3]
    curves += [fc for fc in channelbag(obj).fcurves if "location" in fc.data_path][:3]
    rng = np.random.default_rng(0)
    for fc in curves:
        fc.auto_smoothing = smoothing
        keys, values = key_co(fc.keyframe_points).T
        f = np.setdiff1d(np.arange(keys[0], keys[-1] + 1), keys).astype(int)
        write_curve(fc, f, np.interp(f, keys, values) + 0.05 * np.sin(f * rng.uniform(0.05, 0.3)),
                    set(), f)
    return curves


def edits(curves, lo, hi):
    """Per curve (curve, its keys as read (frames, values), the indices of the generated keys
    strictly inside lo..hi, their new values)."""
    from sar_addon.blender.fcurves import key_co
    rng = np.random.default_rng(1)
    out = []
    for fc in curves:
        co = key_co(fc.keyframe_points)
        index = np.flatnonzero((co[:, 0] > lo) & (co[:, 0] < hi) & ((co[:, 0] - 1) % (GAP + 1) != 0))
        out.append((fc, co, index, (co[index, 1] + rng.normal(0, 0.01, len(index))).astype(F32)))
    return out


def auto_clamped(x, y, index):
    """Blender's AUTO_CLAMPED handles (left, right) (len(index), 2) of the keys `index` of a curve
    with keys at (x, y) and no auto smoothing, in float32 as Blender computes them: both handles
    along the sum of the unit-x steps to the neighbours, a third of each step long (x / 2.5614
    per summed unit), flat on an extreme and at the ends, and clamped to the neighbour's value
    where they would pass it, the other handle aligned with the clamped one."""
    n = len(x)
    before, after = np.maximum(index - 1, 0), np.minimum(index + 1, n - 1)
    xi, yi = x[index], y[index]
    xp = np.where(index > 0, x[before], F32(2) * xi - x[after])
    yp = np.where(index > 0, y[before], F32(2) * yi - y[after])
    xn = np.where(index < n - 1, x[after], F32(2) * xi - xp)
    yn = np.where(index < n - 1, y[after], F32(2) * yi - yp)
    la, lb = xi - xp, xn - xi
    la, lb = np.where(la == 0, F32(1), la), np.where(lb == 0, F32(1), lb)
    tx, ty = (xn - xi) / lb + (xi - xp) / la, (yn - yi) / lb + (yi - yp) / la
    length = tx * F32(2.5614)
    la = np.minimum(la, F32(5) * lb)
    lb = np.minimum(lb, F32(5) * la)
    fa, fb = la / length, lb / length
    left = np.stack([xi + tx * -fa, yi + ty * -fa], -1)
    right = np.stack([xi + tx * fb, yi + ty * fb], -1)
    inner = (index > 0) & (index < n - 1)
    d1, d2 = yp - yi, yn - yi
    extreme = inner & (((d1 <= 0) & (d2 <= 0)) | ((d1 >= 0) & (d2 >= 0)))
    rising, falling = inner & ~extreme & (d1 <= 0), inner & ~extreme & (d1 > 0)
    past_left = (rising & (yp > left[:, 1])) | (falling & (yp < left[:, 1]))
    past_right = (rising & (yn < right[:, 1])) | (falling & (yn > right[:, 1]))
    left[past_left, 1], right[past_right, 1] = yp[past_left], yn[past_right]
    h1, h2 = left[:, 0] - xi, xi - right[:, 0]
    aligned_right = yi + ((yi - left[:, 1]) / h1) * h2
    aligned_left = yi + ((yi - right[:, 1]) / h2) * h1
    right[past_left, 1] = aligned_right[past_left]
    only_right = past_right & ~past_left
    left[only_right, 1] = aligned_left[only_right]
    flat = extreme | (index == 0) | (index == n - 1)
    left[flat, 1], right[flat, 1] = yi[flat], yi[flat]
    return left, right


def full_rewrite(work):
    """Every key's frame and value in bulk (foreach_set), then F-Curve.update()."""
    for fc, co, index, values in work:
        co = co.copy()
        co[index, 1] = values
        fc.keyframe_points.foreach_set("co", co.ravel())
        fc.update()


def by_key_update(work):
    """The values one by one (kp[i].co[1] = v), then F-Curve.update()."""
    for fc, _, index, values in work:
        kp = fc.keyframe_points
        for i, v in zip(index.tolist(), values.tolist()):
            kp[i].co[1] = v
        fc.update()


def by_key_recalc(work):
    """The values one by one through one slice of the keys, then handles_recalc() (no sort)."""
    for fc, _, index, values in work:
        kp = fc.keyframe_points
        first = int(index[0])
        keys = kp[first:int(index[-1]) + 1]
        for i, v in zip((index - first).tolist(), values.tolist()):
            keys[i].co[1] = v
        kp.handles_recalc()


def shipped(work):
    """fcurves.write_curve as the fill calls it, given the keys the fill read (the keys it
    writes all generated, as edits chose them)."""
    from sar_addon.blender.fcurves import write_curve
    for fc, co, index, values in work:
        frames = np.round(co[index, 0]).astype(int)
        write_curve(fc, frames, values, set(), frames,
                    known=(co[:, 0], co[:, 1], np.ones(len(co), bool)))


def handles_here(work):
    """The values and both handles of the changed keys and one each side, computed here
    (auto_clamped), one key at a time: no recalculation by Blender."""
    for fc, co, index, values in work:
        co = co.copy()
        co[index, 1] = values
        near = np.arange(max(int(index[0]) - 1, 0), min(int(index[-1]) + 2, len(co)))
        left, right = auto_clamped(co[:, 0], co[:, 1], near)
        kp = fc.keyframe_points
        keys = kp[int(near[0]):int(near[-1]) + 1]
        for k, c, hl, hr in zip(keys, co[near].tolist(), left.tolist(), right.tolist()):
            k.co, k.handle_left, k.handle_right = c, hl, hr


WAYS = {"full rewrite: foreach_set co, update()": full_rewrite,
        "kp[i].co[1] = v, update()": by_key_update,
        "kp[a:b][j].co[1] = v, handles_recalc()": by_key_recalc,
        "fcurves.write_curve (the fill's)": shipped,
        "co and both handles computed here, key by key": handles_here}


def state(curves):
    """Per curve, its keys' (co, handle_left, handle_right), (K, 2) each."""
    out = []
    for fc in curves:
        kp, fields = fc.keyframe_points, []
        for name in ("co", "handle_left", "handle_right"):
            a = np.empty(2 * len(kp), F32)
            kp.foreach_get(name, a)
            fields.append(a.reshape(-1, 2))
        out.append(fields)
    return out


def measure(frames, smoothing, rounds):
    """{way: (CPU seconds, its state, its curves evaluated around the gaps, the state before)}."""
    mid = frames // GAP // 2
    lo, hi = 1 + (GAP + 1) * (mid - 2), 1 + (GAP + 1) * (mid + 2)
    at = np.arange(lo - 20, hi + 20, 0.05)
    out = {}
    for r in range(rounds):
        for name, way in WAYS.items():
            curves = action(frames, smoothing)
            work = edits(curves, lo, hi)
            before = state(curves)
            t = time.process_time()
            way(work)
            spent = time.process_time() - t
            if name not in out or spent < out[name][0]:
                out[name] = (spent, state(curves), [[fc.evaluate(f) for f in at] for fc in curves],
                             before, (lo, hi), sum(len(w[2]) for w in work))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m model.tools.refill_write",
                                description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=3000)
    p.add_argument("--smoothing", choices=("CONT_ACCEL", "NONE"), default="CONT_ACCEL")
    p.add_argument("--rounds", type=int, default=5)
    a = p.parse_args(argv)
    import bpy
    got = measure(a.frames, a.smoothing, a.rounds)
    _, ref, ref_eval, _, (lo, hi), keys = got[next(iter(WAYS))]
    print(f"bpy {bpy.app.version_string}: {a.frames} frames, {CURVES} curves, {keys} keys "
          f"changed, auto_smoothing {a.smoothing}\n")
    print("| way | CPU ms | handles from the full rewrite's | evaluate from its | change beyond "
          "the keys and one each side |\n|---|---|---|---|---|")
    for name, (spent, now, evals, before, _, _) in got.items():
        handles = max(float(np.abs(n[j] - r[j]).max()) for n, r in zip(now, ref) for j in (1, 2))
        evaluated = float(np.abs(np.asarray(evals) - np.asarray(ref_eval)).max())
        far = [(b[0][:, 0] < lo - 1) | (b[0][:, 0] > hi + 1) for b in before]
        moved = max(float(np.abs(n[j][m] - b[j][m]).max())
                    for n, b, m in zip(now, before, far) for j in range(3))
        print(f"| {name} | {1e3 * spent:.1f} | {handles:.1e} | {evaluated:.1e} | {moved:.1e} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
