"""Key Reduction where the animator sees it: how far the joints of the reduced fill land from the
dense fill's, and how many keys it writes, at the default tolerance.

    python -m model.tools.bench_keys [--model PATH] [--clip BVH] [--frames 300]

The joints are read from Blender itself (each frame set, every mapped bone's head as the
depsgraph poses it), not from the add-on's own kinematics, so that the figure checks the add-on
rather than repeating it. Without a clip, the bench's demo rig (bench_fill.demo_rig); with one,
the clip thinned to a key every 30 frames. `bench.run_all` records the demo rig's figures.
"""
import argparse
import contextlib
import io
import json
import sys
import time
from pathlib import Path

import numpy as np

EVERY = 31  # a key every 31 frames: gaps of 30, as the bench's other fills


def joint_positions(obj, frames):
    """(F, B, 3) world positions of the heads of obj's mapped bones at `frames`, as Blender's
    depsgraph poses them, in scene units."""
    import bpy
    from sar_addon.blender.rig import bone_map
    names = list(bone_map(obj).values())
    scene, world = bpy.context.scene, np.array(obj.matrix_world)
    out = np.empty((len(frames), len(names), 3))
    for f, frame in enumerate(frames):
        scene.frame_set(int(frame))
        heads = np.array([obj.pose.bones[n].head for n in names])
        out[f] = heads @ world[:3, :3].T + world[:3, 3]
    return out


def clip_rig(path, every=EVERY):
    """The BVH at `path` imported into a fresh scene and thinned to a key every `every` frames
    (the last frame of the last whole gap); returns the armature."""
    import addon_utils
    import bpy
    from sar_addon.blender.fcurves import channelbag
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("io_anim_bvh", default_set=True)
    with contextlib.redirect_stdout(io.StringIO()):
        bpy.ops.import_anim.bvh(filepath=str(path), rotate_mode="NATIVE", global_scale=0.01,
                                frame_start=1, use_fps_scale=False, update_scene_fps=True)
    obj = bpy.context.object
    for fc in channelbag(obj).fcurves:
        kp = fc.keyframe_points
        last = 1 + (len(kp) - 1) // (every - 1) * (every - 1)
        for k in reversed(list(kp)):
            if (round(k.co[0]) - 1) % (every - 1) or round(k.co[0]) > last:
                kp.remove(k, fast=True)
        fc.update()
    return obj


def key_reduction(model, clip=None, frames=300, tolerance=None, every=EVERY):
    """{max_cm, mean_cm, keys_per_filled_frame, seconds}: the clip at `clip` (a BVH; None: the
    demo rig, `frames` frames filled) filled densely with Foot Lock, then again with Key
    Reduction at `tolerance` (default: the add-on's), the joints compared over every filled
    frame; keys per filled frame are per channel, seconds the reduced fill's."""
    from model.tools import bench_fill
    from sar_addon.blender import fcurves, fill, keyreduce
    from sar_addon.blender.rig import Rig
    tolerance = tolerance or (keyreduce.DEGREES, keyreduce.MILLIMETRES)
    obj = clip_rig(clip, every) if clip else bench_fill.demo_rig(frames // (every - 1) + 1, every)
    cbag = fcurves.channelbag(obj)
    saved = fcurves.snapshot(cbag)
    dense = fill.fill_action(obj, model=model, foot_lock=True)
    filled = [f for f in range(dense.keys[0], dense.keys[-1] + 1) if f not in dense.keys]
    before = joint_positions(obj, filled)
    fcurves.restore(cbag, saved)
    start = time.perf_counter()
    reduced = fill.fill_action(obj, model=model, foot_lock=True, tolerance=tolerance)
    seconds = time.perf_counter() - start
    off = np.linalg.norm(joint_positions(obj, filled) - before, axis=-1) * 100.0
    channels = sum(len(b.curves) for b in Rig(obj, model).bones)
    return {"max_cm": float(off.max()), "mean_cm": float(off.mean()),
            "keys_per_filled_frame": reduced.generated_keys / (channels * len(filled)),
            "seconds": seconds}


def main(argv=None):
    from sar_addon.core.models import DEFAULT_MODEL, load_model
    p = argparse.ArgumentParser(prog="python -m model.tools.bench_keys",
                                description=__doc__.split("\n")[0])
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    p.add_argument("--clip", type=Path, default=None, help="a BVH clip (default: the demo rig)")
    p.add_argument("--frames", type=int, default=300, help="frames of the demo rig to fill")
    args = p.parse_args(argv)
    print(json.dumps(key_reduction(load_model(args.model), args.clip, args.frames), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
