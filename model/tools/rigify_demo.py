"""Rigify demo: Rigify's generated human rig keyed on its controls (two steps with the legs in IK,
as generated, and the arms in FK), filled by SAR on those controls, beside Blender's own
interpolation of the same keys.

    python -m model.tools.rigify_demo [--out DIR] [--model PATH]

Writes DIR/rigify.blend (the filled rig), DIR/rigify.png (stick figures of the deform bones, SAR
above Blender's default) and DIR/rigify_curves.png (hip height and left knee flexion).
"""
import argparse
import sys
from pathlib import Path

import numpy as np

from model.eval.figures import pyplot, stick_strip
from model.tools.canonical import skeleton
from model.tools.demo import finish_curves, knee_angle
from sar_addon.core.skeleton import forward_kinematics

KEYS = (1, 16, 31, 46, 61)
# world offsets (x, y, z) in metres at each key; the rig faces -Y
TORSO = ((0, 0, -0.05), (0, -0.2, -0.02), (0, -0.3, -0.07), (0, -0.55, -0.02), (0, -0.75, -0.06))
FEET = {"foot_ik.L": ((0, 0, 0), (0, -0.3, 0.12), (0, -0.5, 0), (0, -0.5, 0), (0, -0.5, 0)),
        "foot_ik.R": ((0, 0, 0), (0, 0, 0), (0, 0, 0), (0, -0.5, 0.12), (0, -1.0, 0))}
ARMS = (0.0, 0.35, 0.2, -0.35, -0.2)  # the left arm's swing forward (radians), the right's against
LABELS = ("SAR on the controls", "Blender default")


def key_step(rig):
    """Key the step on rig's controls: torso and feet by location, the arms' FK swing."""
    import bpy
    from mathutils import Quaternion
    pose = rig.pose.bones
    rig.animation_data_create()
    for bone in ("upper_arm_parent.L", "upper_arm_parent.R"):
        pose[bone]["IK_FK"] = 1.0
    for i, f in enumerate(KEYS):
        for name, where in [("torso", TORSO), *FEET.items()]:
            pb = pose[name]
            pb.location = np.array(pb.bone.matrix_local.to_3x3()).T @ np.array(where[i])
            pb.keyframe_insert("location", frame=f)
            pb.keyframe_insert("rotation_quaternion", frame=f)
        for side, sign in (("L", 1.0), ("R", -1.0)):
            pb = pose[f"upper_arm_fk.{side}"]
            pb.rotation_quaternion = Quaternion((1.0, 0.0, 0.0), sign * ARMS[i])
            pb.keyframe_insert("rotation_quaternion", frame=f)
    bpy.context.scene.frame_set(KEYS[0])


def positions(rig, model):
    """(frames, joints, 3) canonical joint positions of the rig's deform chains, every frame."""
    from sar_addon.blender import controls
    control = controls.open_rig(rig, model)
    q, r = control.pose(np.arange(KEYS[0], KEYS[-1] + 1, dtype=np.float64))
    return forward_kinematics(q, r, skeleton())[1]


def save_curves(path, moves):
    plt = pyplot()
    frames = np.arange(KEYS[0], KEYS[-1] + 1)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for (label, pos), style in zip(moves.items(), ("-", "--")):
        top.plot(frames, pos[:, 1, 1], style, label=label)
        bottom.plot(frames, knee_angle(pos), style, label=label)
    finish_curves(fig, top, bottom, KEYS, "frame (30 fps); keys in red", path)


def main(argv=None):
    import bpy
    import addon_utils  # after bpy, which provides it
    from sar_addon.blender import fill
    from sar_addon.core.models import DEFAULT_MODEL, load_model
    p = argparse.ArgumentParser(prog="python -m model.tools.rigify_demo")
    p.add_argument("--out", type=Path, default=Path("docs"))
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    model = load_model(args.model)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    bpy.context.scene.render.fps = 30
    rig = bpy.data.objects["rig"]
    bpy.context.view_layer.objects.active = rig
    key_step(rig)
    moves = {LABELS[1]: positions(rig, model)}
    result = fill.fill_action(rig, model=model)
    moves = {LABELS[0]: positions(rig, model), **moves}
    args.out.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str((args.out / "rigify.blend").resolve()))
    stick_strip(args.out / "rigify.png", moves, np.arange(KEYS[0], KEYS[-1] + 1), KEYS,
                "Rigify's rig keyed on its controls (legs IK, arms FK): side view, forward to "
                "the right (blue left, red right limbs)", every=5)
    save_curves(args.out / "rigify_curves.png", moves)
    print(f"model.tools.rigify_demo: filled {result.written} frames on {result.bones} controls "
          f"with {model.version}; wrote {args.out}/rigify.blend, rigify.png, rigify_curves.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
