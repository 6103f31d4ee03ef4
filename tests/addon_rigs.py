"""Rigs that do not rest in the canonical pose, built in bpy for the retargeting tests."""
import math

import numpy as np

# a T-pose in metres, Blender axes (Z up, facing -Y): (name, parent, head)
MIXAMO = [
    ("Hips", None, (0, 0, 1.0)), ("Spine", "Hips", (0, 0.01, 1.1)),
    ("Spine1", "Spine", (0, 0.01, 1.22)), ("Spine2", "Spine1", (0, 0.0, 1.34)),
    ("Neck", "Spine2", (0, 0.0, 1.5)), ("Head", "Neck", (0, -0.01, 1.6)),
    ("HeadTop_End", "Head", (0, -0.01, 1.78)),
]
for side, x in (("Left", 1.0), ("Right", -1.0)):
    MIXAMO += [
        (f"{side}Shoulder", "Spine2", (0.06 * x, 0.0, 1.45)), (f"{side}Arm", f"{side}Shoulder", (0.17 * x, 0.0, 1.45)),
        (f"{side}ForeArm", f"{side}Arm", (0.45 * x, 0.0, 1.45)), (f"{side}Hand", f"{side}ForeArm", (0.70 * x, 0.0, 1.45)),
        (f"{side}HandIndex1", f"{side}Hand", (0.78 * x, -0.02, 1.45)),
        (f"{side}UpLeg", "Hips", (0.09 * x, 0.0, 0.95)), (f"{side}Leg", f"{side}UpLeg", (0.09 * x, 0.0, 0.52)),
        (f"{side}Foot", f"{side}Leg", (0.09 * x, 0.03, 0.09)), (f"{side}ToeBase", f"{side}Foot", (0.09 * x, -0.1, 0.02)),
        (f"{side}Toe_End", f"{side}ToeBase", (0.09 * x, -0.18, 0.02)),
    ]


def mixamo_armature(seed=0, prefix="mixamorig:", rename=None):
    """A Mixamo-named armature as Blender's FBX importer makes one: Y-up bones in centimetres under
    an object turned 90 degrees about X and scaled 0.01, with random bone rolls. `rename`
    {Mixamo name: bone name} renames bones (the prefix is then not added)."""
    import bpy
    def to_data(v):  # world (Z up, metres) -> the FBX importer's data (Y up, centimetres)
        return 100.0 * np.array([v[0], v[2], -v[1]])

    spec = [((rename or {}).get(n, prefix + n), p and (rename or {}).get(p, prefix + p), to_data(h))
            for n, p, h in MIXAMO]
    obj = armature("mixamo", spec, seed, up=(0, 1, 0))
    obj.rotation_euler = (math.pi / 2, 0, 0)
    obj.scale = (0.01, 0.01, 0.01)
    bpy.context.view_layer.update()  # matrix_world
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    return obj


def armature(name, spec, seed=0, up=(0, 0, 1)):
    """An armature object from (bone, parent or None, head) rows: a bone with one child ends on
    its head, with several (or none, at the top) it points `up`, and an end bone continues its
    parent's direction; bone rolls are random."""
    import bpy
    rng = np.random.default_rng(seed)
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    heads = {n: np.array(h, dtype=np.float64) for n, _, h in spec}
    children = {}
    for n, p, _ in spec:
        children.setdefault(p, []).append(n)
    size = np.ptp(np.array(list(heads.values())), axis=0).max() or 1.0  # bones need a length
    for bone, parent, head in spec:
        kids = [k for k in children.get(bone, []) if np.linalg.norm(heads[k] - heads[bone]) > 1e-9]
        if len(kids) == 1:
            tail = heads[kids[0]]
        elif kids or parent is None or np.linalg.norm(heads[bone] - heads[parent]) < 1e-9:
            tail = heads[bone] + 0.05 * size * np.asarray(up, dtype=np.float64)
        else:
            tail = heads[bone] + 0.5 * (heads[bone] - heads[parent])
        eb = data.edit_bones.new(bone)
        eb.head, eb.tail = heads[bone], tail
        eb.roll = rng.uniform(-math.pi, math.pi)
        if parent:
            eb.parent = data.edit_bones[parent]
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def rigify_metarig():
    """Rigify's human metarig, as its Add > Armature menu makes it (arms in an A-pose)."""
    import addon_utils
    import bpy
    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    return bpy.context.object


def key_random_poses(obj, frames, seed=0, amount=0.5, travel=0.4):
    """Key every bone at `frames` with random rotations of up to `amount` radians, in each bone's
    own rotation mode, and move the root bone by up to `travel` metres."""
    import bpy
    from sar_addon.core import rotations as rot
    rng = np.random.default_rng(seed)
    obj.animation_data_create()
    scale = obj.matrix_world.to_scale()[0]
    for f in frames:
        for pb in obj.pose.bones:
            q = rot.aa_to_quat(rng.normal(size=3) * amount / 2)
            if pb.rotation_mode == "QUATERNION":
                pb.rotation_quaternion = q
                path = "rotation_quaternion"
            elif pb.rotation_mode == "AXIS_ANGLE":
                aa = rot.quat_to_aa(q)
                angle = np.linalg.norm(aa)
                pb.rotation_axis_angle = (angle, *(aa / max(angle, 1e-9)))
                path = "rotation_axis_angle"
            else:
                from mathutils import Quaternion
                pb.rotation_euler = Quaternion(q).to_euler(pb.rotation_mode)
                path = "rotation_euler"
            pb.keyframe_insert(path, frame=f)
            if pb.parent is None:
                pb.location = rng.uniform(-travel, travel, 3) / scale
                pb.keyframe_insert("location", frame=f)
    bpy.context.scene.frame_set(frames[0])
