"""Fill a clip from the command line, for scripts and evaluation.

    python -m sar_addon.batch INPUT [--armature NAME] [--keys 0,30,60 | --key-every K]
        [--frames START:END] [--method sar|slerp|bezier] [--graph KIND] [--model PATH] --output OUT
    blender --background --python sar_addon/batch.py -- INPUT ... --output OUT

INPUT is a .blend or a .bvh (Blender's BVH importer puts the file's frame 0 on frame 1); frames
are Blender frames. A bone mapping saved on the armature (the panel's Bone Mapping) is used.
Keys of mapped bones strictly between the kept keys are removed, then the gaps are filled: by the
model (sar), by SLERP (slerp) or by Blender's default Bezier interpolation (bezier).
"""
import argparse
import contextlib
import io
import sys
from pathlib import Path

if __name__ == "__main__" and not __package__:  # run as a file by `blender --python` (PEP 366)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import sar_addon  # noqa: F401
    __package__ = "sar_addon"

import bpy
import numpy as np

from . import fill
from .operators import DEFAULT_MODEL

_KEY = bpy.types.Keyframe.bl_rna.properties
_BEZIER = _KEY["interpolation"].enum_items["BEZIER"].value
_AUTO_CLAMPED = _KEY["handle_left_type"].enum_items["AUTO_CLAMPED"].value


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m sar_addon.batch", description=__doc__.split("\n")[0])
    p.add_argument("input")
    p.add_argument("--armature")
    keys = p.add_mutually_exclusive_group()
    keys.add_argument("--keys", help="comma-separated frames to keep, e.g. 0,30,60")
    keys.add_argument("--key-every", type=int, metavar="K", help="keep every Kth frame from START")
    p.add_argument("--frames", metavar="START:END", help="inclusive frame range")
    p.add_argument("--method", choices=("sar", "slerp", "bezier"), default="sar")
    p.add_argument("--graph", choices=fill.GRAPHS, default="pipeline")
    p.add_argument("--model", default=str(DEFAULT_MODEL))
    p.add_argument("--output", required=True)
    return p.parse_args(argv)


def load_input(path):
    path = Path(path)
    if not path.is_file():
        raise fill.FillError(f"input {path} does not exist")
    if path.suffix.lower() == ".blend":
        bpy.ops.wm.open_mainfile(filepath=str(path))
    elif path.suffix.lower() == ".bvh":
        import addon_utils
        bpy.ops.wm.read_factory_settings(use_empty=True)
        addon_utils.enable("io_anim_bvh", default_set=True)
        with contextlib.redirect_stdout(io.StringIO()):
            bpy.ops.import_anim.bvh(filepath=str(path), rotate_mode="NATIVE", frame_start=1,
                                    use_fps_scale=False, update_scene_fps=True)
    else:
        raise fill.FillError(f"input {path} is neither a .blend nor a .bvh file")


def find_armature(name):
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    if name is not None:
        found = [o for o in arms if o.name == name]
        if not found:
            raise fill.FillError(f"no armature named {name!r}; the file has {[o.name for o in arms]}")
        return found[0]
    if len(arms) != 1:
        raise fill.FillError(f"the file has {len(arms)} armatures; pick one with --armature")
    return arms[0]


def _range(text):
    try:
        start, end = (int(v) for v in text.split(":"))
    except ValueError:
        raise fill.FillError(f"--frames {text!r} must be START:END with whole frames, e.g. 0:120") from None
    return start, end


def kept_frames(rig, args):
    """The frames to keep as keys, before anything is removed."""
    frame_range = _range(args.frames) if args.frames else None
    if args.keys:
        try:
            frames = [int(v) for v in args.keys.split(",")]
        except ValueError:
            raise fill.FillError(f"--keys {args.keys!r} must be whole frames separated by commas") from None
        return fill.key_frames(rig, keyframes="MARKERS", markers=frames, frame_range=frame_range)
    if args.key_every:
        return fill.key_frames(rig, keyframes="EVERY", key_every=args.key_every, frame_range=frame_range)
    return fill.key_frames(rig, frame_range=frame_range)


def thin(rig, keep):
    """Remove the mapped bones' keys strictly between the first and last kept frame that are not kept;
    the kept keys become Bezier with auto-clamped handles, Blender's default for new keys."""
    lo, hi = keep[0], keep[-1]
    for fc in fill._bone_curves(rig):
        kp = fc.keyframe_points
        co = np.empty(2 * len(kp), dtype=np.float32)
        kp.foreach_get("co", co)
        frames = np.round(co[0::2]).astype(int)
        for i in reversed(np.flatnonzero((frames > lo) & (frames < hi) & ~np.isin(frames, keep))):
            kp.remove(kp[int(i)], fast=True)
        for point in kp:
            if lo <= point.co[0] <= hi:
                point.interpolation = 'BEZIER'
                point.handle_left_type = point.handle_right_type = 'AUTO_CLAMPED'
        fc.update()


def save_output(path, obj, frame_range):
    path = Path(path)
    if path.suffix.lower() == ".blend":
        bpy.ops.wm.save_as_mainfile(filepath=str(path.resolve()))
    elif path.suffix.lower() == ".bvh":
        import addon_utils
        addon_utils.enable("io_anim_bvh", default_set=True)
        bpy.context.view_layer.objects.active = obj
        obj.select_set(True)
        with contextlib.redirect_stdout(io.StringIO()):
            bpy.ops.export_anim.bvh(filepath=str(path), frame_start=frame_range[0],
                                    frame_end=frame_range[1], rotate_mode="NATIVE")
    else:
        raise fill.FillError(f"output {path} must end in .blend or .bvh")


def run(args):
    load_input(args.input)
    obj = find_armature(args.armature)
    model = fill.SlerpModel() if args.method != "sar" else fill.load_model(args.model)
    rig = fill.Rig(obj, model)
    keep = kept_frames(rig, args)
    thin(rig, keep)
    if args.method != "bezier":
        fill.fill_action(obj, model=model, frame_range=(keep[0], keep[-1]), graph=args.graph)
    start, end = obj.animation_data.action.frame_range
    save_output(args.output, obj, (int(start), int(end)))
    return keep


def main(argv=None):
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    args = parse_args(argv)
    from . import register, unregister
    registered = hasattr(bpy.types.Armature, "sar_bone_map")
    if not registered:  # so that a .blend's saved bone mapping is read
        register()
    try:
        run(args)
    except fill.FillError as e:
        print(f"sar_addon.batch: error: {e}", file=sys.stderr)
        return 1
    finally:
        if not registered:
            unregister()
    return 0


if __name__ == "__main__":
    sys.exit(main())
