"""Rigify's generated rig filled on its controls, against the plain metarig keyed with the same
deform poses and filled there: the figures behind the README's Rigify section.

    python -m model.tools.rigify_compare [--keys 1,9,17] [--methods slerp,sar]

Each case (FK limbs, IK legs, IK on all four limbs, IK legs with pole targets) keys random poses
on the controls as tests/test_addon_rigify.py does (its helpers, tests/addon_rigify.py), fills
both rigs, and prints the deform bones' world joint positions' mean and largest distance between
the keys, the joint where it is largest, and the solve's cost per filled frame.
"""
import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
import addon_rigify as rigify  # noqa: E402

CASES = (("FK limbs", (), False), ("IK legs, FK arms", ("leg_l", "leg_r"), False),
         ("IK all four", tuple(rigify.LIMBS), False),
         ("IK legs + poles", ("leg_l", "leg_r"), True))


def compare(path, keys, model, ik, pole):
    """(errors (frames between keys, joints) in metres, joint names, seconds per filled frame)."""
    from sar_addon.blender import controls, fill
    rig, meta = rigify.open_rig(path)
    rigify.key_poses(rig, keys, ik=ik, pole=pole)
    rigify.copy_to_metarig(rig, meta, keys)
    table = controls.find_table(rig)[1]
    joints = list(table["joints"])
    deform = [table["joints"][j]["deform"] for j in joints]
    frames = np.arange(keys[0], keys[-1] + 1)
    fill.fill_action(meta, model=model, foot_lock=False)
    spent = {}
    fill.fill_action(rig, model=model, foot_lock=False, timings=spent)
    gap = ~np.isin(frames, keys)
    got = rigify.heads(rig, deform, frames)
    want = rigify.heads(meta, [d[4:] for d in deform], frames)
    return np.linalg.norm(got - want, axis=-1)[gap], joints, spent["convert"] / gap.sum()


def main(argv=None):
    import bpy  # noqa: F401 (before the add-on's modules)
    from sar_addon.core.models import DEFAULT_MODEL, SlerpModel, load_model
    p = argparse.ArgumentParser(prog="python -m model.tools.rigify_compare")
    p.add_argument("--keys", default="1,9,17")
    p.add_argument("--methods", default="slerp,sar")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    keys = [int(k) for k in args.keys.split(",")]
    models = {"slerp": SlerpModel, "sar": lambda: load_model(DEFAULT_MODEL)}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rig.blend"
        rigify.generate(path)
        for method in args.methods.split(","):
            for label, ik, pole in CASES:
                err, joints, per_frame = compare(path, keys, models[method](), ik, pole)
                worst = joints[int(np.argmax(err.max(axis=0)))]
                print(f"keys {args.keys} {method:5s} {label:18s} mean {err.mean() * 100:.2f} cm, "
                      f"max {err.max() * 100:.2f} cm ({worst}), solve {per_frame * 1000:.0f} ms "
                      f"per frame", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
