"""First-run demo: four key poses written in code, filled by SAR and by Blender's default curves.

    python -m model.tools.demo [--out DIR] [--model PATH]

Needs nothing but the clone and a model file: it builds a canonical-skeleton armature in an empty
bpy scene, keys a stand, a step, a reach and a stand further on about a second apart, and writes
DIR/demo.blend (armatures "SAR" and "Blender default" side by side), DIR/demo.png (stick figures,
SAR above Blender's default) and DIR/demo_curves.png (hip height and left knee angle).
"""
import argparse
import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from model.tools.canonical import canonical_bvh, skeleton
from model.eval.figures import pyplot, save, stick_strip
from sar_addon.core.mapping import CANONICAL
from sar_addon.core import rotations as rot
from sar_addon.core.bvh import write_bvh
from sar_addon.core.skeleton import forward_kinematics

FPS = 30
KEY_FRAMES = (1, 31, 61, 91)
STRIP_EVERY = 6
SIDE_BY_SIDE = 1.2  # metres between the two armatures, along Blender's X
LABELS = ("SAR", "Blender default")

# A straight-legged stand, arms down, facing +Z with Y up: local (z, x, y) Euler degrees,
# R = Rz Rx Ry as in the Bandai files. Taken from the first frames of the dataset's
# raise-up-hand clips with each bone swung onto its ideal direction, so that the twist about
# every bone is the data's own (a trained model has only seen those twists).
STAND = {
    "joint_Root": (0, 0, 0), "Hips": (90, 0, 0), "Spine": (71, 87, -71), "Chest": (-3, -2, 0),
    "Neck": (0, -1, 0), "Head": (-3, 1, 0),
    "Shoulder_L": (-91, 0, -87), "UpperArm_L": (-82, 29, 1), "LowerArm_L": (6, 23, -14),
    "Hand_L": (14, 5, 0),
    "Shoulder_R": (89, 0, -93), "UpperArm_R": (-82, 28, 1), "LowerArm_R": (0, -2, -13),
    "Hand_R": (13, 5, -3),
    "UpperLeg_L": (180, -10, 0), "LowerLeg_L": (0, 0, 0), "Foot_L": (2, 10, -64),
    "Toes_L": (0, 0, -17),
    "UpperLeg_R": (180, 12, -180), "LowerLeg_R": (0, 0, 0), "Foot_R": (6, 15, -65),
    "Toes_R": (-1, -1, -16),
}


def pose(root, **bends):
    """(quats (J, 4), root (3,) metres): STAND with `bends` applied, joint -> (x, y, z) degrees
    about the joint's own local axes (R = STAND Rx Ry Rz).

    Every Bandai bone lies along its local +X, so x twists a bone and y, z swing it. Checked with
    forward_kinematics (tests/test_demo.py): on the legs +y swings the child backward (hip flexion,
    thigh forward, is UpperLeg -y; knee flexion is LowerLeg +y) and +z outward; on the arms
    UpperArm -y raises the arm forward (about -165 puts the hand overhead), LowerArm -y bends the
    elbow forward; on Hips, which STAND turns 90 degrees about Z, +y leans the body back.
    """
    unknown = set(bends) - set(CANONICAL)
    if unknown:
        raise ValueError(f"unknown joint {sorted(unknown)[0]!r}; use one of {CANONICAL}")
    euler = np.radians([STAND[j] for j in CANONICAL])  # (J, 3) z, x, y
    quats = rot.matrix_to_quat(rot.euler_to_matrix(euler, "ZXY"))
    for joint, degrees in bends.items():
        j = CANONICAL.index(joint)
        bend = rot.matrix_to_quat(rot.euler_to_matrix(np.radians(degrees), "XYZ"))
        quats[j] = rot.quat_mul(quats[j], bend)
    return quats, np.asarray(root, dtype=np.float64)


def key_poses():
    """The demo's keys at KEY_FRAMES: (quats (K, J, 4), root (K, 3) metres)."""
    poses = [
        pose((0, 0.93, 0)),                                               # stand
        pose((0, 0.89, 0.35), UpperLeg_L=(0, -30, 0), LowerLeg_L=(0, 15, 0),  # step forward
             Foot_L=(0, -10, 0), UpperLeg_R=(0, 15, 0), LowerLeg_R=(0, 20, 0),
             UpperArm_L=(0, 20, 0), UpperArm_R=(0, -25, 0), LowerArm_R=(0, -20, 0)),
        pose((0, 0.94, 0.6), UpperArm_R=(0, -165, 0), Spine=(0, 0, -5),      # reach up, right arm
             Head=(0, 0, -15)),
        pose((0, 0.93, 0.9)),                                             # stand, further on
    ]
    return np.stack([q for q, _ in poses]), np.stack([r for _, r in poses])


# ---- Blender -------------------------------------------------------------------------------

def build_armature(quats, root):
    """An armature of the canonical skeleton (through Blender's BVH importer, so its rest pose is
    the one a Bandai clip gets), with the poses keyed at KEY_FRAMES as auto-clamped Bezier keys."""
    import addon_utils
    import bpy
    from sar_addon.blender.fcurves import channelbag
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "keys.bvh"
        write_bvh(path, canonical_bvh(quats, root * 100.0, 1 / FPS))
        addon_utils.enable("io_anim_bvh", default_set=True)
        with contextlib.redirect_stdout(io.StringIO()):
            bpy.ops.import_anim.bvh(filepath=str(path), rotate_mode="NATIVE", global_scale=0.01,
                                    frame_start=1, use_fps_scale=False, update_scene_fps=True)
    obj = bpy.context.object
    for fc in channelbag(obj).fcurves:  # the importer keys frames 1, 2, ...: spread them out
        for point, frame in zip(fc.keyframe_points, KEY_FRAMES):
            point.co.x = frame
            point.interpolation = "BEZIER"
            point.handle_left_type = point.handle_right_type = "AUTO_CLAMPED"
        fc.update()
    return obj


def _name(obj, name, x):
    obj.name = obj.data.name = obj.animation_data.action.name = name
    obj.location.x = x


def make_scene(quats, root, model):
    """Returns (SAR armature, Blender-default armature); the first is filled by `model`."""
    import bpy
    from sar_addon.blender.fill import fill_action
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sar = build_armature(quats, root)
    default = sar.copy()
    default.data = sar.data.copy()
    bpy.context.scene.collection.objects.link(default)
    action = sar.animation_data.action.copy()
    default.animation_data.action = action
    default.animation_data.action_slot = action.slots[0]
    _name(sar, LABELS[0], -SIDE_BY_SIDE / 2)
    _name(default, LABELS[1], SIDE_BY_SIDE / 2)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = KEY_FRAMES[0], KEY_FRAMES[-1]
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    fill_action(sar, model=model, foot_lock=True)  # the panel's defaults
    scene.frame_set(KEY_FRAMES[0])
    return sar, default


def sample_motion(obj, model):
    """Canonical (quats (F, J, 4), root (F, 3) metres) of obj at every frame of the keys' range."""
    from sar_addon.blender.rig import Rig
    rig = Rig(obj, model)
    frames = np.arange(KEY_FRAMES[0], KEY_FRAMES[-1] + 1, dtype=np.float64)
    return rig.pose(frames)


# ---- pictures ------------------------------------------------------------------------------

def finish_curves(fig, top, bottom, keys, xlabel, path):
    """The hip-height (top) and knee (bottom) plots' key lines, legends and labels, saved."""
    for ax in (top, bottom):
        for k in keys:
            ax.axvline(k, color="red", lw=0.5, alpha=0.4)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    top.set_ylabel("hip height (m)")
    bottom.set_ylabel("left knee flexion (deg)")
    bottom.set_xlabel(xlabel)
    save(fig, path)


def knee_angle(positions, side="L"):
    """(F,) flexion of a knee in degrees: 0 for a straight leg."""
    hip, knee, foot = (positions[:, CANONICAL.index(f"{j}_{side}")]
                       for j in ("UpperLeg", "LowerLeg", "Foot"))
    a, b = knee - hip, foot - knee
    cos = (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def save_strip(path, positions):
    """Stick figures seen from the side, SAR above Blender's default, keys titled in red."""
    stick_strip(path, positions, np.arange(KEY_FRAMES[0], KEY_FRAMES[-1] + 1), KEY_FRAMES,
                "SAR Inbetween demo: side view, forward to the right (blue left, red right limbs)",
                every=STRIP_EVERY)


def save_curves(path, roots, positions):
    plt = pyplot()
    frames = np.arange(KEY_FRAMES[0], KEY_FRAMES[-1] + 1)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for label, style in zip(roots, ("-", "--")):
        top.plot(frames, roots[label][:, 1], style, label=label)
        bottom.plot(frames, knee_angle(positions[label]), style, label=label)
    keys = np.array(KEY_FRAMES) - KEY_FRAMES[0]
    first = next(iter(roots))
    top.plot(KEY_FRAMES, roots[first][keys, 1], "o", color="red", label="keys")
    bottom.plot(KEY_FRAMES, knee_angle(positions[first])[keys], "o", color="red", label="keys")
    finish_curves(fig, top, bottom, KEY_FRAMES, f"frame ({FPS} fps)", path)


# ---- command line --------------------------------------------------------------------------

def parse_args(argv):
    from sar_addon.core.models import DEFAULT_MODEL
    p = argparse.ArgumentParser(prog="python -m model.tools.demo", description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default out/)")
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL,
                   help=f"TorchScript model (default {DEFAULT_MODEL})")
    return p.parse_args(argv)


def main(argv=None):
    import bpy
    from sar_addon.core.errors import FillError
    from sar_addon.core.models import load_model
    args = parse_args(sys.argv[1:] if argv is None else argv)
    if not args.model.is_file():
        print(f"model.tools.demo: no model at {args.model}; make one with `python3 build.py export` "
              f"(or pass --model PATH)", file=sys.stderr)
        return 1
    times = {}
    t = time.perf_counter()
    try:
        model = load_model(args.model)
    except FillError as e:
        print(f"model.tools.demo: {e}", file=sys.stderr)
        return 1
    times["load model"] = time.perf_counter() - t
    t = time.perf_counter()
    quats, root = key_poses()
    sar, default = make_scene(quats, root, model)
    times["key poses + SAR fill"] = time.perf_counter() - t
    args.out.mkdir(parents=True, exist_ok=True)
    blend = (args.out / "demo.blend").resolve()
    t = time.perf_counter()
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), check_existing=False)
    times["save .blend"] = time.perf_counter() - t
    t = time.perf_counter()
    skel = skeleton()
    motions = {label: sample_motion(obj, model) for label, obj in zip(LABELS, (sar, default))}
    positions = {label: forward_kinematics(q, r, skel)[1] for label, (q, r) in motions.items()}
    save_strip(args.out / "demo.png", positions)
    save_curves(args.out / "demo_curves.png", {k: r for k, (_, r) in motions.items()}, positions)
    times["pictures"] = time.perf_counter() - t
    print(f"model.tools.demo: keys at frames {', '.join(map(str, KEY_FRAMES))} ({FPS} fps), "
          f"filled with {args.model} (version {model.version})")
    for what, path in (("Blender file (armatures 'SAR' and 'Blender default')", blend),
                       ("stick figures, SAR above Blender default", args.out / "demo.png"),
                       ("hip height and knee curves", args.out / "demo_curves.png")):
        print(f"  {path}  {what}")
    print("  times: " + ", ".join(f"{k} {v:.2f} s" for k, v in times.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
