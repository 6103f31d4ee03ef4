"""Rigify's generated human rig for the tests: generated once per session into a .blend, keyed
on its controls (FK or IK per limb), and its deform poses copied onto the plain metarig, which
is the reference a fill of the rig is compared with."""
import numpy as np

LIMBS = {"arm_l": "upper_arm_parent.L", "arm_r": "upper_arm_parent.R",
         "leg_l": "thigh_parent.L", "leg_r": "thigh_parent.R"}
SPINE = ("torso", "hips", "chest", "neck", "head", "shoulder.L", "shoulder.R")
FK = {"arm": ("upper_arm_fk", "forearm_fk", "hand_fk"),
      "leg": ("thigh_fk", "shin_fk", "foot_fk", "toe_fk")}
IK = {"arm": ("upper_arm_ik", "hand_ik"), "leg": ("thigh_ik", "foot_ik", "toe_ik")}


def generate(path):
    """Generate Rigify's human rig from its metarig and save both in `path` (about 13 s)."""
    import addon_utils
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    bpy.context.scene.render.fps = 30  # the model's rate
    bpy.ops.wm.save_as_mainfile(filepath=str(path))


def open_rig(path):
    """(rig, metarig) of a fresh copy of the generated file."""
    import addon_utils
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(path))
    addon_utils.enable("rigify", default_set=True)
    rig = bpy.data.objects["rig"]
    bpy.context.view_layer.objects.active = rig
    return rig, bpy.data.objects["metarig"]


def random_turn(rng, amount):
    from mathutils import Quaternion
    aa = rng.normal(size=3) * amount
    return Quaternion(aa / max(np.linalg.norm(aa), 1e-12), float(np.linalg.norm(aa)))


def key_rotation(pb, q, frame):
    if pb.rotation_mode == "QUATERNION":
        pb.rotation_quaternion = q
        pb.keyframe_insert("rotation_quaternion", frame=frame)
    else:
        pb.rotation_euler = q.to_euler(pb.rotation_mode)
        pb.keyframe_insert("rotation_euler", frame=frame)


def key_poses(rig, keys, ik=(), seed=0, spine=0.12, limbs=0.3, pole=False):
    """Key random poses on the controls at `keys`, each limb of `ik` in IK (its switch at 0), the
    rest in FK. An IK limb's pose is an FK pose snapped to its IK controls by the fill's own
    solver (as an animator snaps with Rigify's IK/FK buttons), then keyed there; with `pole`,
    the IK limbs aim their knees and elbows at pole targets."""
    import bpy
    from sar_addon.blender import control_read, control_solve, controls
    from sar_addon.core.models import SlerpModel
    rng = np.random.default_rng(seed)
    pose, scene = rig.pose.bones, bpy.context.scene
    rig.animation_data_create()
    for limb, bone in LIMBS.items():
        pose[bone]["IK_FK"] = 1.0
        pose[bone]["pole_vector"] = bool(pole and limb in ik)
    for f in keys:
        scene.frame_set(f)
        for name in SPINE:
            key_rotation(pose[name], random_turn(rng, spine), f)
        pose["torso"].location = rng.normal(size=3) * 0.03 + [0.0, 0.0, -0.08]
        pose["torso"].keyframe_insert("location", frame=f)
        for limb in LIMBS:
            for name in FK[limb[:3]]:
                pb = pose[f"{name}.{limb[-1].upper()}"]
                q = random_turn(rng, limbs)
                if limb in ik:
                    pb.rotation_quaternion = q
                else:
                    key_rotation(pb, q, f)
    bpy.context.view_layer.update()
    if not ik:
        return
    control = controls.ControlRig(rig, SlerpModel(), *controls.find_table(rig))
    for f in keys:  # each key's FK pose, then the IK limbs snapped onto it
        scene.frame_set(f)
        for limb in LIMBS:
            pose[LIMBS[limb]]["IK_FK"] = 1.0
        bpy.context.view_layer.update()
        R, H = control_read.evaluated_chains(rig, control.chains)
        for limb in ik:
            pose[LIMBS[limb]]["IK_FK"] = 0.0
        bpy.context.view_layer.update()
        control.bones = [c for c in control.controls(every=True) if c.limb in ik and c.ik]
        control_solve.solve(control, R, H[0])
        for c in control.bones:
            pb = pose[c.name]
            key_rotation(pb, pb.matrix_basis.to_quaternion(), f)
            pb.keyframe_insert("location", frame=f)
    for limb in ik:
        pose[LIMBS[limb]]["IK_FK"] = 0.0
        for name in FK[limb[:3]]:
            pose[f"{name}.{limb[-1].upper()}"].rotation_quaternion = (1, 0, 0, 0)
    scene.frame_set(keys[0])


def chain_heads(rig, keys):
    """{metarig bone: [(rotation away from rest (3, 3), head (3,)) per key]} of the rig's deform
    chains at `keys` (armature axes), the rig's bones in between from their own deform bone."""
    import bpy
    from sar_addon.blender import control_read, controls
    from sar_addon.core.controls_math import orthonormal
    from sar_addon.core.models import SlerpModel
    control = controls.ControlRig(rig, SlerpModel(), *controls.find_table(rig))
    out = {}
    for f in keys:
        bpy.context.scene.frame_set(f)
        R, H = control_read.evaluated_chains(rig, control.chains)
        for k, c in enumerate(control.chains):
            out.setdefault(c.bones[0][4:], []).append((R[k] @ c.rest.T, H[k]))
        for name in ("spine.002", "spine.005"):
            d = rig.pose.bones["DEF-" + name]
            r = orthonormal(np.array(d.matrix)[:3, :3])
            rest = np.array(d.bone.matrix_local)[:3, :3]
            out.setdefault(name, []).append((r @ rest.T, np.array(d.head)))
    return out


def copy_to_metarig(rig, meta, keys):
    """Key the metarig at `keys` with the rig's deform poses there, bone for bone, parents
    first: each bone turned from its rest as its deform chain is (the deform bones' rolls are
    Rigify's own), the spine's head its location."""
    import bpy
    from mathutils import Matrix
    poses = chain_heads(rig, keys)
    names = sorted(poses, key=lambda n: len(meta.pose.bones[n].parent_recursive))
    meta.animation_data_create()
    for i, f in enumerate(keys):
        bpy.context.scene.frame_set(f)
        for name in names:
            m = np.eye(4)
            turn, m[:3, 3] = poses[name][i]
            rest = np.array(meta.pose.bones[name].bone.matrix_local)[:3, :3]
            m[:3, :3] = turn @ rest
            meta.pose.bones[name].matrix = Matrix(m)
            bpy.context.view_layer.update()
        for name in names:
            pb = meta.pose.bones[name]
            pb.scale = (1.0, 1.0, 1.0)
            key_rotation(pb, pb.rotation_quaternion.copy() if pb.rotation_mode == "QUATERNION"
                          else pb.rotation_euler.to_quaternion(), f)
            if pb.parent is None:
                pb.keyframe_insert("location", frame=f)


def heads(obj, bones, frames):
    """(frames, bones, 3) world positions of the bones' heads as Blender evaluates them."""
    import bpy
    out = np.empty((len(frames), len(bones), 3))
    for i, f in enumerate(frames):
        bpy.context.scene.frame_set(int(f))
        for k, b in enumerate(bones):
            out[i, k] = obj.matrix_world @ obj.pose.bones[b].head
    return out
