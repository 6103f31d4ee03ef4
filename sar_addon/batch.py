"""Fill a clip from the command line, for scripts and evaluation.

    python -m sar_addon.batch INPUT [--armature NAME] [--keys 1,31,61 | --key-every K]
        [--frames START:END] [--method sar|slerp|bezier] [--graph KIND] [--quality final|draft]
        [--model PATH]
        [--map FILE.json] [--tolerance [DEG,MM]] [--strength PART=PCT,...] [--[no-]foot-lock]
        [--bake] [--seed N] [--previous OUT.bvh] --output OUT [--overwrite]
    python -m sar_addon.batch INPUT [--armature NAME] [--map FILE.json] --show-map
    blender --background --python sar_addon/batch.py -- INPUT ... --output OUT

INPUT is a .blend or a .bvh. Frames are Blender frames: a BVH's first frame (frame 0 in the
file) is frame 1. The bone mapping is --map's, else the one saved on the armature (the panel's
Bone Mapping), else found by bone names and structure; --show-map prints it and exits. A rig
with a control table (Rigify's generated rig, sar_addon/rigs/) is read from its deform bones and
keyed on its controls.
Keys of mapped bones strictly between the first and last kept key that are not kept are
removed, then the gaps are filled: by the model (sar), by SLERP (slerp) or by Blender's default
Bezier interpolation (bezier). Everything is checked before anything is written, and nothing
outside the kept keys' span changes.
"""
import argparse
import contextlib
import errno
import io
import os
import shutil
import sys
import tempfile
from pathlib import Path

if __name__ == "__main__" and not __package__:  # run as a file by `blender --python` (PEP 366)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import sar_addon  # noqa: F401
    __package__ = "sar_addon"

import bpy
import numpy as np

from .blender import bvh_in, bvh_out, controls, fcurves, fill, keyreduce, refill, rig as rigging, strength
from .blender.fcurves import KEY_FIELDS
from .core import mapping, quality
from .core.frames import consecutive_runs
from .core.bvh import BVHError, parse_bvh, read_text
from .core.errors import FillError
from .core.files import replacing
from .core.progress import TerminalProgress
from .core.models import DEFAULT_GRAPH, DEFAULT_MODEL, FILL_GRAPHS, SlerpModel, load_model

_KEY = bpy.types.Keyframe.bl_rna.properties
_BEZIER = _KEY["interpolation"].enum_items["BEZIER"].value
_AUTO_CLAMPED = _KEY["handle_left_type"].enum_items["AUTO_CLAMPED"].value
SUFFIXES = (".blend", ".bvh")
EPILOG = """\
The clip is the span of the mapped bones' keys (a BVH has a key on every frame, 1 to its frame
count). Kept frames (--keys, --key-every) must lie inside it and hold a key on every mapped bone's
channel; --frames is clipped to it. Without them the keys are kept as they are, keys on some bones
only among them (staggered keys, a limb keyed alone as a pin: the fill takes them per bone).
--bones fills only those bones; every other bone stays as it is and the fill follows it.
--key-every 1 keeps every frame and writes the motion unchanged. BVH in and BVH out: the output
is the input file with only the filled frames' lines rewritten (same hierarchy, offsets, channel
order, units and frame time). The output is never the input unless --overwrite is given; then the
input is first copied to INPUT.bak.
"""


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m sar_addon.batch", description=__doc__.split("\n")[0],
                                epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input")
    p.add_argument("--armature")
    keys = p.add_mutually_exclusive_group()
    keys.add_argument("--keys", help="comma-separated Blender frames to keep, e.g. 1,31,61 (a BVH's "
                                     "first frame is 1); default: every keyed frame")
    keys.add_argument("--key-every", type=int, metavar="K",
                      help="keep every Kth frame from the start of the clip or of --frames")
    p.add_argument("--frames", metavar="START:END", help="inclusive frame range, clipped to the clip")
    p.add_argument("--method", choices=("sar", "slerp", "bezier"), default="sar")
    p.add_argument("--graph", choices=FILL_GRAPHS, default=DEFAULT_GRAPH)
    p.add_argument("--quality", choices=quality.QUALITIES, default="final",
                   help="final: SAR's fill (--graph); draft: one pass of the network over each "
                        "gap, fast, for a preview")
    p.add_argument("--seed", metavar="N", default="0",
                   help="the variation: 0 (default) is the one fill, each other whole number "
                        "another plausible fill of the same keys, the same on every run")
    p.add_argument("--model", default=str(DEFAULT_MODEL))
    p.add_argument("--map", metavar="FILE.json",
                   help='bone mapping {"joint": "bone", ...}, the form the panel saves')
    p.add_argument("--show-map", action="store_true",
                   help="print the bone mapping, its coverage and why each bone was chosen, then "
                        "exit without writing anything")
    p.add_argument("--tolerance", metavar="DEGREES,MM", nargs="?", const="",
                   help="Key Reduction: as few Bezier keys as keep each rotation channel within "
                        "DEGREES and every joint within MM millimetres of the fill (alone: the "
                        "panel's default, "
                        f"{keyreduce.DEGREES:g},{keyreduce.MILLIMETRES:g})")
    p.add_argument("--strength", metavar="PART=PCT,...", default="",
                   help="how much of the fill each body part takes, 0 to 100 (default 100; 0 is "
                        "Blender's interpolation of the keys): parts " + ", ".join(strength.PARTS)
                        + "; groups " + ", ".join(strength.GROUPS) + ", e.g. legs=100,arms=50")
    p.add_argument("--foot-lock", action=argparse.BooleanOptionalAction, default=None,
                   help="pin planted feet in the filled frames (sar only; default on with "
                        "--method sar)")
    p.add_argument("--bones", metavar="NAME,...",
                   help="fill only these bones (Fill Selected Bones); every other bone keeps its "
                        "keys and curves, and the fill follows its motion on every frame")
    p.add_argument("--bake", action="store_true",
                   help="key the mapped deform bones even where constraints or drivers move them "
                        "(a rig without a control table); the keys show once those are muted")
    p.add_argument("--previous", metavar="OUT.bvh",
                   help="an earlier output of this BVH input with the same options: gaps whose "
                        "keys (and the keys beside them) are unchanged keep its lines as they are, "
                        "and only the others are filled")
    p.add_argument("--output", help="required unless --show-map")
    p.add_argument("--overwrite", action="store_true",
                   help="allow --output to be the input; the input is kept as INPUT.bak")
    return p.parse_args(argv)


def check_paths(args):
    """(input, output) paths, or the error that stops the run before anything is read or written."""
    src, out = Path(args.input), Path(args.output)
    if src.is_dir():
        raise FillError(f"input {src} is a folder; give a .bvh or .blend file")
    if not src.exists():
        raise FillError(f"input {src} does not exist")
    if not src.is_file():
        raise FillError(f"input {src} is not a regular file; give a .bvh or .blend file")
    if src.suffix.lower() not in SUFFIXES:
        raise FillError(f"input {src} is neither a .blend nor a .bvh file")
    if out.is_dir():
        raise FillError(f"output {out} is a folder; give a file name ending in .blend or .bvh")
    if out.suffix.lower() not in SUFFIXES:
        raise FillError(f"output {out} must end in .blend or .bvh")
    folder = out.resolve().parent
    if not folder.is_dir():
        what = "is not a folder" if folder.exists() else "does not exist"
        raise FillError(f"output folder {folder} {what}; create it or choose another --output")
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as e:
        raise FillError(f"output folder {folder} is not writable ({e.strerror}); "
                             f"choose another --output") from None
    if out.exists() and os.path.samefile(src, out):
        backup = backup_path(src)
        if not args.overwrite:
            raise FillError(f"output {out} is the input; give another --output, or "
                                 f"--overwrite to replace it (the input is kept as {backup.name})")
        if backup.exists():
            raise FillError(f"backup {backup} already exists and --overwrite never replaces a "
                                 f"backup; move it away first")
    return src, out


def backup_path(path):
    return path.with_name(path.name + ".bak")


def read_bvh_input(src):
    """(text, BVH) of a BVH input, read by the project's own parser before Blender sees it."""
    try:
        text = read_text(src, source=str(src))
        bvh = parse_bvh(text, source=str(src))
    except BVHError as e:
        raise FillError(str(e)) from None
    if len(bvh.values) < 3:
        raise FillError(f"{src}: the clip has {len(bvh.values)} frame(s); a fill needs at least "
                             f"two keys with a frame between them")
    return text, bvh


def load_input(path, bvh_input=None):
    if bvh_input is not None:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        bvh_in.import_bvh(path, *bvh_input)
        return
    try:
        bpy.ops.wm.open_mainfile(filepath=str(path))
    except RuntimeError as e:
        raise FillError(f"{path}: Blender cannot open it: {_last_line(e)}") from None


def _last_line(error):
    lines = [l.strip() for l in str(error).splitlines() if l.strip()]
    return next((l for l in reversed(lines) if not l.startswith("Location:")), "unknown error")


def find_armature(name):
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    if name is not None:
        found = [o for o in arms if o.name == name]
        if not found:
            raise FillError(f"no armature named {name!r}; the file has {[o.name for o in arms]}")
        return found[0]
    if len(arms) != 1:
        raise FillError(f"the file has {len(arms)} armatures; pick one with --armature")
    return arms[0]


def check_key_options(args):
    """Syntax of --keys, --key-every and --frames: (keys or None, every or None, range or None)."""
    keys = every = frame_range = None
    if args.keys is not None:
        if not args.keys.strip(" ,"):
            raise FillError("--keys is empty; give the frames to keep separated by commas, "
                                 "e.g. --keys 1,31,61")
        try:
            keys = sorted({int(v) for v in args.keys.split(",") if v.strip()})
        except ValueError:
            raise FillError(f"--keys {args.keys!r} must be whole frames separated by commas, "
                                 f"e.g. 1,31,61") from None
        if len(keys) < 2:
            raise FillError(f"--keys {args.keys!r} names one frame; a fill needs at least two")
    if args.key_every is not None:
        if args.key_every < 1:
            raise FillError(f"--key-every must be at least 1 frame, not {args.key_every}")
        every = args.key_every
    if args.frames is not None:
        try:
            frame_range = tuple(int(v) for v in args.frames.split(":"))
            if len(frame_range) != 2:
                raise ValueError
        except ValueError:
            raise FillError(f"--frames {args.frames!r} must be START:END with whole frames, "
                                 f"e.g. 1:120") from None
        if frame_range[1] < frame_range[0]:
            raise FillError(f"--frames {args.frames} is empty: the end comes before the start")
    return keys, every, frame_range


def check_animator_options(args):
    """fill_action's keyword arguments for --tolerance, --strength, --foot-lock and --seed, or
    the one-line error."""
    lock = args.method == "sar" if args.foot_lock is None else args.foot_lock
    out = {"strength": strength.parse(args.strength), "foot_lock": lock, "bake": args.bake}
    if args.foot_lock and args.method != "sar":
        raise FillError(f"--foot-lock needs --method sar (the model's skeleton), not "
                             f"{args.method}; drop --foot-lock")
    if args.tolerance is not None:
        try:
            values = [float(v) for v in args.tolerance.split(",")] if args.tolerance else []
            if len(values) > 2:
                raise ValueError
        except ValueError:
            raise FillError(f"--tolerance {args.tolerance!r} must be DEGREES or DEGREES,MM, "
                                 f"e.g. --tolerance 0.5,2") from None
        degrees, mm = values + [keyreduce.DEGREES, keyreduce.MILLIMETRES][len(values):]
        if not (degrees > 0 and mm > 0):
            raise FillError(f"--tolerance {args.tolerance} must be above 0 degrees and 0 mm")
        out["tolerance"] = (degrees, mm)
    seed = args.seed.strip()
    if not seed.isdigit():
        raise FillError(f"--seed {args.seed!r} must be a whole number, 0 or more, e.g. "
                             f"--seed 3 (0 is the one fill)")
    out["seed"] = int(seed)
    return out


def key_table(rig):
    """(clip (first, last) keyed frame of the mapped bones, frames holding a key on every channel
    the fill reads): the frames a run may keep."""
    curves = [fc for fc in fcurves.bone_curves(rig)]
    read = [fc for b in rig.bones for _, _, fc, _ in b.curves if fc is not None]
    frames = {}
    for fc in curves:
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        frames[fc.data_path, fc.array_index] = np.unique(np.round(co[0::2]).astype(int))
    every = np.concatenate(list(frames.values())) if frames else np.zeros(0, int)
    if not len(every):
        raise FillError(f"no keys on the mapped bones of {rig.obj.name!r}; key at least two poses")
    full = None
    for fc in read:
        f = frames[fc.data_path, fc.array_index]
        full = f if full is None else np.intersect1d(full, f, assume_unique=True)
    return (int(every.min()), int(every.max())), (np.unique(every) if full is None else full)


def _frames(frames, limit=8):
    frames = [int(f) for f in frames]
    return ", ".join(map(str, frames[:limit])) + (f" and {len(frames) - limit} more" if len(frames) > limit else "")


def kept_frames(rig, options):
    """The frames to keep as keys and a note on what was clipped, before anything is removed."""
    keys, every, frame_range = options
    (first, last), keyed = key_table(rig)
    clip = f"the clip's frames {first}..{last}"
    lo, hi, note = first, last, ""
    if frame_range is not None:
        lo, hi = max(frame_range[0], first), min(frame_range[1], last)
        if hi < lo:
            raise FillError(f"--frames {frame_range[0]}:{frame_range[1]} lies outside {clip}; "
                                 f"choose a range inside it")
        if (lo, hi) != frame_range:
            note = f"--frames {frame_range[0]}:{frame_range[1]} clipped to {lo}:{hi}, {clip}"
    if keys is not None:
        outside = [k for k in keys if not lo <= k <= hi]
        if outside:
            hint = " (a BVH's first frame is frame 1)" if 0 in outside and first == 1 else ""
            where = clip if frame_range is None else f"frames {lo}..{hi} (--frames within {clip})"
            raise FillError(f"--keys {_frames(outside)} lie(s) outside {where}{hint}; "
                                 f"keep frames inside it")
        keep = np.array(keys)
    elif every is not None:
        keep = np.arange(lo, hi + 1, every)
    else:
        keep = keyed[(keyed >= lo) & (keyed <= hi)]
    unkeyed = np.setdiff1d(keep, keyed)
    if len(unkeyed):
        raise FillError(f"frame(s) {_frames(unkeyed)} hold no key on every mapped bone's "
                             f"channel (whole-pose keys are on {_frames(keyed)}); keep keyed frames "
                             f"(--keys), or key the whole pose there first")
    if len(keep) < 2:
        raise FillError(f"only {len(keep)} key(s) in frames {lo}..{hi}; a fill needs at least two")
    if every is None and keep[-1] - keep[0] + 1 == len(keep):
        raise FillError(f"every frame of {lo}..{hi} holds a key, so there is nothing to fill; "
                             f"choose the frames to keep with --keys or --key-every")
    return keep, note


def thin(rig, keep, only=None):
    """Remove the mapped bones' (or `only` those bones') keys strictly between the first and last
    kept frame that are not kept; the kept keys become Bezier with auto-clamped handles, Blender's
    default for new keys. Each curve is rebuilt in bulk (removing keys one by one costs minutes on
    a long clip)."""
    lo, hi = keep[0], keep[-1]
    for fc in fcurves.bone_curves(rig):
        if only is not None and fc.data_path.split('"')[1] not in only:
            continue
        kp = fc.keyframe_points
        state = {}
        for name, width, dtype in KEY_FIELDS:
            values = np.empty(len(kp) * width, dtype=dtype)
            kp.foreach_get(name, values)
            state[name] = values.reshape(len(kp), width)
        at = state["co"][:, 0]
        frames = np.round(at).astype(int)
        stay = ~((frames > lo) & (frames < hi) & ~np.isin(frames, keep))
        span = (at >= lo) & (at <= hi)
        state["interpolation"][span] = _BEZIER
        state["handle_left_type"][span] = state["handle_right_type"][span] = _AUTO_CLAMPED
        kp.clear()
        kp.add(int(stay.sum()))
        for name, values in state.items():
            kp.foreach_set(name, values[stay].ravel())
        fc.update()


def read_previous(path, src, out, bvh_input):
    """The text of --previous, an earlier output of this BVH input: same hierarchy and frames."""
    if bvh_input is None or src.suffix.lower() != ".bvh" or out.suffix.lower() != ".bvh":
        raise FillError("--previous needs a .bvh input and a .bvh output")
    text, bvh = read_bvh_input(Path(path))
    head = lambda t: t[:t.index("MOTION")]
    if head(text) != head(bvh_input[0]) or len(bvh.values) != len(bvh_input[1].values):
        raise FillError(f"--previous {path} is not an output of {src}: its hierarchy or frame "
                             f"count differs; leave --previous out to fill every gap")
    return text


def unchanged_gaps(keep, text, previous):
    """Indices of the gaps between the kept Blender frames `keep` whose fill an earlier output
    (`previous`, its text) holds: the lines of their keys and of the keys beside them (a gap's
    fill reads one key beyond each end, refill.REACH) are the same in both."""
    a, b = (bvh_out.split_lines(t) for t in (text, previous))
    ra, rb = bvh_out.motion_rows(a), bvh_out.motion_rows(b)
    same = [a[ra[f - 1]].split() == b[rb[f - 1]].split() for f in keep]
    reach = refill.REACH
    return [i for i in range(len(keep) - 1)
            if all(same[max(0, i - reach):i + 2 + reach])]


def save_output(path, obj, filled, bvh_input=None, reuse=None):
    """Write the result to `path`, whole or not at all (core.files); `reuse` (an earlier output's
    text, frames) keeps those frames' lines of it."""
    if bvh_input is not None and path.suffix.lower() == ".bvh":
        text, bvh = bvh_input
        bvh_out.write_filled(path, text, bvh, obj, filled, reuse)
        return
    with replacing(path) as tmp:
        try:
            if path.suffix.lower() == ".blend":
                bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=True)
                whole_blend(tmp)
            else:
                import addon_utils
                addon_utils.enable("io_anim_bvh", default_set=True)
                bpy.context.view_layer.objects.active = obj
                obj.select_set(True)
                start, end = obj.animation_data.action.frame_range
                with contextlib.redirect_stdout(io.StringIO()):
                    bpy.ops.export_anim.bvh(filepath=str(tmp), frame_start=int(start),
                                            frame_end=int(end), rotate_mode="NATIVE")
        except RuntimeError as e:
            raise FillError(f"could not write {path}: {_last_line(e)}; nothing was "
                                 f"written") from None


def whole_blend(path):
    """Raise ENOSPC where the .blend at `path` lacks its end: Blender reports a save that a full
    disk cut short as saved (seen with bpy 5.0 on a full tmpfs). An uncompressed file ends in its
    ENDB block, a compressed one in the footer of zstd's seekable format."""
    with open(path, "rb") as f:
        head = f.read(7)
        f.seek(max(0, os.path.getsize(path) - 64))
        tail = f.read()
    whole = b"ENDB" in tail if head == b"BLENDER" else \
        tail.endswith(b"\xb1\xea\x92\x8f") if head.startswith(b"\x28\xb5\x2f\xfd") else True
    if not whole:
        raise OSError(errno.ENOSPC, "Blender wrote an incomplete file")


def run(args):
    """Check everything, fill in memory, then write the output (and the backup of an input it
    replaces); returns the kept frames. Nothing is written before the fill has succeeded."""
    if args.show_map:
        return show_map(args)
    if args.output is None:
        raise FillError("--output is required (or --show-map to print the bone mapping)")
    src, out = check_paths(args)
    options = check_key_options(args)
    animator = check_animator_options(args)
    bvh_input = read_bvh_input(src) if src.suffix.lower() == ".bvh" else None
    previous = read_previous(args.previous, src, out, bvh_input) if args.previous else None
    model_path, graph = quality.choose(args.quality, args.model, args.graph)
    model = SlerpModel() if args.method != "sar" else load_model(model_path)
    load_input(src, bvh_input)
    obj = find_armature(args.armature)
    bones_map = rigging.read_map_file(args.map, obj) if args.map else None
    rig = controls.open_rig(obj, model, bones_map, animator["bake"])
    keep, note = kept_frames(rig, options)
    rig.sample(keep.astype(np.float64))  # every kept key finite, whatever the method
    filled = np.setdiff1d(np.arange(keep[0], keep[-1] + 1), keep)
    as_keyed = options[0] is None and options[1] is None  # the keys as they are, per bone
    only = set(args.bones.split(",")) if args.bones else None
    reuse, runs = None, [(0, len(keep) - 2)]
    if previous is not None:  # fill only the runs of gaps whose keys changed
        same = set(unchanged_gaps(keep, bvh_input[0], previous))
        runs = consecutive_runs([i for i in range(len(keep) - 1) if i not in same])
        gap = lambda i: np.arange(keep[i] + 1, keep[i + 1])
        reuse = (previous, np.concatenate([gap(i) for i in sorted(same)] or [np.zeros(0, int)]))
        filled = np.setdiff1d(filled, reuse[1])
        note = "; ".join(filter(None, [note, f"{len(same)} of {len(keep) - 1} gaps as --previous "
                                              f"has them"]))
    if len(filled):
        if not as_keyed:
            thin(rig, keep, only)
        shown = TerminalProgress(sys.stderr, f"sar_addon.batch: filling {len(filled)} frames")
        try:
            for i, (g0, g1) in enumerate(runs if args.method != "bezier" else ()):
                fill.fill_action(obj, model=model, keyframes="KEYED" if as_keyed else "MARKERS",
                                 markers=keep.tolist(),
                                 frame_range=(int(keep[g0]), int(keep[g1 + 1])), graph=graph,
                                 bones_map=bones_map, only=only,
                                 progress=lambda x, i=i: shown((i + x) / len(runs)), **animator)
        finally:
            shown.done()
    if out.exists() and os.path.samefile(src, out):
        shutil.copy2(src, backup_path(src))
    save_output(out, obj, filled, bvh_input, reuse)
    print(f"sar_addon.batch: kept {len(keep)} keys ({_frames(keep)}), filled {len(filled)} frames "
          f"with {args.method}" + (f"; {note}" if note else "")
          + ("; keys baked on the deform bones show once their constraints are muted"
             if args.bake else "") + f"; wrote {out}")
    return keep


def show_map(args):
    """Print the bone mapping a run would use, with its coverage and reasons; writes nothing."""
    src = Path(args.input)
    if not src.is_file() or src.suffix.lower() not in SUFFIXES:
        raise FillError(f"input {src} must be an existing .blend or .bvh file")
    bvh_input = read_bvh_input(src) if src.suffix.lower() == ".bvh" else None
    load_input(src, bvh_input)
    obj = find_armature(args.armature)
    if args.map:
        found = rigging.read_map_file(args.map, obj)
        rows = rigging.mapping_rows(obj, found, dict.fromkeys(found, f"--map {args.map}"))
    else:
        rows = controls.mapping_rows(obj)
    have, total = mapping.coverage({j: b for j, b, _ in rows if b})
    missing = mapping.missing_core({j: b for j, b, _ in rows if b})
    print(f"bone mapping of {obj.name!r}: {have}/{total} joints mapped"
          + (f"; missing core joint(s) {', '.join(missing)}" if missing else ""))
    width = max(len(b) for _, b, _ in rows)
    for joint, bone, reason in rows:
        print(f"  {joint:<11} {bone or '-':<{width}}  {reason}")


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
    except FillError as e:
        print(f"sar_addon.batch: error: {e}", file=sys.stderr)
        return 1
    finally:
        if not registered:
            unregister()
    return 0


if __name__ == "__main__":
    sys.exit(main())
