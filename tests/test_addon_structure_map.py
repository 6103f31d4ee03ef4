"""Bone mapping by name and by structure, on rigs of each common family built in the test: every
family maps its body joints (and the top joint where the rig has a bone above the hips), and the
same rigs with meaningless bone names map the same by structure alone."""
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import import_bvh, synthetic_bvh  # noqa: E402
from addon_rigs import armature, mixamo_armature, rigify_metarig  # noqa: E402
from sar_addon.core import mapping  # noqa: E402
from sar_addon.blender import rig  # noqa: E402

CMU_CLIP = Path(__file__).resolve().parent / "fixtures" / "cmu" / "131_02.bvh"

# Rest positions of one T-posed body in Blender axes (Z up, facing -Y), metres; sided ones for
# the left (+X), mirrored for the right.
P = {"root": (0, 0, 0), "hips": (0, 0, 1.0), "spine": (0, 0.01, 1.1), "spine1": (0, 0.01, 1.22),
     "chest": (0, 0, 1.34), "neck": (0, 0, 1.5), "neck2": (0, 0, 1.55), "head": (0, -0.01, 1.6),
     "top": (0, -0.01, 1.78),
     "clavicle": (0.06, 0, 1.45), "upperarm": (0.17, 0, 1.45), "armtwist": (0.31, 0, 1.45),
     "forearm": (0.45, 0, 1.45), "foretwist": (0.58, 0, 1.45), "hand": (0.70, 0, 1.45),
     "finger": (0.78, -0.02, 1.45), "fingertip": (0.83, -0.02, 1.45), "thumb": (0.72, -0.04, 1.44),
     "thigh": (0.09, 0, 0.95), "thightwist": (0.09, 0, 0.75), "shin": (0.09, 0, 0.52),
     "shintwist": (0.09, 0.01, 0.3), "foot": (0.09, 0.03, 0.09), "toe": (0.09, -0.1, 0.02)}

SIDES = {"L": {"l": "l", "L": "L", "Left": "Left", "x": 1}, "R": {"l": "r", "L": "R", "Left": "Right", "x": -1}}

# name parent position ({l}, {L}, {Left} are the side); "top" in a fourth column is the tail
FAMILIES = {
    "daz": """
        hip - hips
        abdomen hip spine
        chest abdomen chest
        neck chest neck
        head neck head top
        {l}Collar chest clavicle
        {l}Shldr {l}Collar upperarm
        {l}ForeArm {l}Shldr forearm
        {l}Hand {l}ForeArm hand
        {l}Thigh hip thigh
        {l}Shin {l}Thigh shin
        {l}Foot {l}Shin foot
        {l}Toe {l}Foot toe""",
    "unreal": """
        root - root
        pelvis root hips
        spine_01 pelvis spine
        spine_02 spine_01 spine1
        spine_03 spine_02 chest
        neck_01 spine_03 neck
        head neck_01 head top
        clavicle_{l} spine_03 clavicle
        upperarm_{l} clavicle_{l} upperarm
        upperarm_twist_01_{l} upperarm_{l} armtwist
        lowerarm_{l} upperarm_{l} forearm
        lowerarm_twist_01_{l} lowerarm_{l} foretwist
        hand_{l} lowerarm_{l} hand
        index_01_{l} hand_{l} finger
        thigh_{l} pelvis thigh
        thigh_twist_01_{l} thigh_{l} thightwist
        calf_{l} thigh_{l} shin
        calf_twist_01_{l} calf_{l} shintwist
        foot_{l} calf_{l} foot
        ball_{l} foot_{l} toe
        ik_foot_root root root
        ik_foot_{l} ik_foot_root foot
        ik_hand_root root root
        ik_hand_gun ik_hand_root hand
        ik_hand_{l} ik_hand_gun hand""",
    "character-creator": """
        CC_Base_BoneRoot - root
        CC_Base_Hip CC_Base_BoneRoot hips
        CC_Base_Pelvis CC_Base_Hip hips
        CC_Base_Waist CC_Base_Hip spine
        CC_Base_Spine01 CC_Base_Waist spine1
        CC_Base_Spine02 CC_Base_Spine01 chest
        CC_Base_NeckTwist01 CC_Base_Spine02 neck
        CC_Base_NeckTwist02 CC_Base_NeckTwist01 neck2
        CC_Base_Head CC_Base_NeckTwist02 head top
        CC_Base_{L}_Clavicle CC_Base_Spine02 clavicle
        CC_Base_{L}_Upperarm CC_Base_{L}_Clavicle upperarm
        CC_Base_{L}_UpperarmTwist01 CC_Base_{L}_Upperarm armtwist
        CC_Base_{L}_Forearm CC_Base_{L}_Upperarm forearm
        CC_Base_{L}_ForearmTwist01 CC_Base_{L}_Forearm foretwist
        CC_Base_{L}_Hand CC_Base_{L}_Forearm hand
        CC_Base_{L}_Mid1 CC_Base_{L}_Hand finger
        CC_Base_{L}_Thigh CC_Base_Pelvis thigh
        CC_Base_{L}_ThighTwist01 CC_Base_{L}_Thigh thightwist
        CC_Base_{L}_Calf CC_Base_{L}_Thigh shin
        CC_Base_{L}_CalfTwist01 CC_Base_{L}_Calf shintwist
        CC_Base_{L}_Foot CC_Base_{L}_Calf foot
        CC_Base_{L}_ToeBase CC_Base_{L}_Foot toe""",
    "cmu-upleg": """
        Hips - hips
        {L}HipJoint Hips hips
        {Left}UpLeg {L}HipJoint thigh
        {Left}Leg {Left}UpLeg shin
        {Left}Foot {Left}Leg foot
        {Left}ToeBase {Left}Foot toe
        LowerBack Hips hips
        Spine LowerBack spine
        Spine1 Spine chest
        Neck Spine1 neck
        Neck1 Neck neck2
        Head Neck1 head top
        {Left}Shoulder Spine1 chest
        {Left}Arm {Left}Shoulder upperarm
        {Left}ForeArm {Left}Arm forearm
        {Left}Hand {Left}ForeArm hand
        {Left}FingerBase {Left}Hand finger
        {Left}HandIndex1 {Left}FingerBase fingertip
        {L}Thumb {Left}Hand thumb""",
}
# the right answers, from what each family's bones are for
EXPECTED = {
    "daz": ("joint_Root=", "Hips=hip Spine=abdomen Chest=chest Neck=neck Head=head Shoulder={l}Collar "
            "UpperArm={l}Shldr LowerArm={l}ForeArm Hand={l}Hand UpperLeg={l}Thigh LowerLeg={l}Shin "
            "Foot={l}Foot Toes={l}Toe"),
    "unreal": ("joint_Root=root", "Hips=pelvis Spine=spine_01 Chest=spine_03 Neck=neck_01 Head=head "
               "Shoulder=clavicle_{l} UpperArm=upperarm_{l} LowerArm=lowerarm_{l} Hand=hand_{l} "
               "UpperLeg=thigh_{l} LowerLeg=calf_{l} Foot=foot_{l} Toes=ball_{l}"),
    "character-creator": (
        "joint_Root=CC_Base_BoneRoot", "Hips=CC_Base_Hip Spine=CC_Base_Waist Chest=CC_Base_Spine02 "
        "Neck=CC_Base_NeckTwist01 Head=CC_Base_Head Shoulder=CC_Base_{L}_Clavicle "
        "UpperArm=CC_Base_{L}_Upperarm LowerArm=CC_Base_{L}_Forearm Hand=CC_Base_{L}_Hand "
        "UpperLeg=CC_Base_{L}_Thigh LowerLeg=CC_Base_{L}_Calf Foot=CC_Base_{L}_Foot Toes=CC_Base_{L}_ToeBase"),
    "cmu-upleg": ("joint_Root=", "Hips=Hips Spine=LowerBack Chest=Spine1 Neck=Neck Head=Head "
                  "Shoulder={Left}Shoulder UpperArm={Left}Arm LowerArm={Left}ForeArm Hand={Left}Hand "
                  "UpperLeg={Left}UpLeg LowerLeg={Left}Leg Foot={Left}Foot Toes={Left}ToeBase"),
    "cmu-bvh": ("joint_Root=", "Hips=Hips Spine=lowerback Chest=Chest Neck=lowerneck Head=Head "
                "Shoulder={Left}Collar UpperArm={Left}Shoulder LowerArm={Left}Elbow Hand={Left}Wrist "
                "UpperLeg={Left}Hip LowerLeg={Left}Knee Foot={Left}Ankle Toes={Left}Toe"),
    "mixamo": ("joint_Root=", "Hips=mixamorig:Hips Spine=mixamorig:Spine Chest=mixamorig:Spine2 "
               "Neck=mixamorig:Neck Head=mixamorig:Head Shoulder=mixamorig:{Left}Shoulder "
               "UpperArm=mixamorig:{Left}Arm LowerArm=mixamorig:{Left}ForeArm Hand=mixamorig:{Left}Hand "
               "UpperLeg=mixamorig:{Left}UpLeg LowerLeg=mixamorig:{Left}Leg Foot=mixamorig:{Left}Foot "
               "Toes=mixamorig:{Left}ToeBase"),
    "rigify-metarig": ("joint_Root=", "Hips=spine Spine=spine.001 Chest=spine.003 Neck=spine.004 "
                       "Head=spine.006 Shoulder=shoulder.{L} UpperArm=upper_arm.{L} LowerArm=forearm.{L} "
                       "Hand=hand.{L} UpperLeg=thigh.{L} LowerLeg=shin.{L} Foot=foot.{L} Toes=toe.{L}"),
}
EXPECTED["mixamo-no-prefix"] = tuple(e.replace("mixamorig:", "") for e in EXPECTED["mixamo"])
EXPECTED["bandai-bvh"] = ("joint_Root=joint_Root", " ".join(
    f"{j}={j}" for j in mapping.CANONICAL[1:6]) + " " + " ".join(
    f"{j[:-2]}={j[:-2]}_{{L}}" for j in mapping.CANONICAL if j.endswith("_L")))


def expected(family):
    root, body = EXPECTED[family]
    out = {}
    for item in [root] + body.split():
        joint, bone = item.split("=")
        if joint in mapping.CANONICAL:
            if bone:
                out[joint] = bone
            continue
        for s, fill in SIDES.items():
            out[f"{joint}_{s}"] = bone.format(**fill)
    return out


def rows(text):
    """(bone, parent, head, tail or None) rows of a FAMILIES spec, sided lines once per side."""
    out, seen = [], set()
    for line in text.strip().splitlines():
        name, parent, where, *tail = line.split()
        for fill in (SIDES.values() if "{" in line else [SIDES["L"]]):
            x, bone = fill["x"], name.format(**fill)
            if bone in seen:
                continue
            seen.add(bone)
            head, end = P[where], P[tail[0]] if tail else None
            out.append((bone, None if parent == "-" else parent.format(**fill),
                        (x * head[0], *head[1:]), end and (x * end[0], *end[1:])))
    return out


def build(family, tmp_path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if family in FAMILIES:
        spec = rows(FAMILIES[family])
        obj = armature(family, [r[:3] for r in spec])
        bpy.ops.object.mode_set(mode="EDIT")
        for name, _, _, tail in spec:
            if tail is not None:
                obj.data.edit_bones[name].tail = tail
        bpy.ops.object.mode_set(mode="OBJECT")
        return obj
    if family == "mixamo":
        return mixamo_armature()
    if family == "mixamo-no-prefix":
        return mixamo_armature(prefix="")
    if family == "rigify-metarig":
        return rigify_metarig()
    if family == "cmu-bvh":
        if not CMU_CLIP.is_file():
            pytest.skip("tests/fixtures/cmu is absent")
        return import_bvh(CMU_CLIP)
    if family == "bandai-bvh":
        synthetic_bvh(tmp_path / "clip.bvh", n_frames=3)
        return import_bvh(tmp_path / "clip.bvh")
    raise KeyError(family)


def rename(obj):
    """Give every bone a meaningless name (bone_001, ...); return {new name: old name}."""
    old = [b.name for b in obj.data.bones]
    for i, b in enumerate(obj.data.bones):
        b.name = f"bone_{i + 1:03d}"
    return {f"bone_{i + 1:03d}": n for i, n in enumerate(old)}


@pytest.mark.parametrize("family", sorted(EXPECTED))
def test_family_maps_every_joint(family, tmp_path):
    obj = build(family, tmp_path)
    found, why = rig.auto_map(obj)
    want = expected(family)
    assert found == want
    hips = obj.data.bones[found["Hips"]]
    assert ("joint_Root" in found) == (hips.parent is not None)  # the 22nd joint is a bone if there is one
    assert set(found) | {"joint_Root"} == set(mapping.CANONICAL)
    assert set(why) == set(found) and set(why.values()) <= {"name", "structure"}
    mapping.check_core(found)


@pytest.mark.parametrize("family", ["mixamo", "rigify-metarig", "unreal", "character-creator", "daz",
                                    "cmu-upleg"])
def test_renamed_rig_maps_as_the_named_one(family, tmp_path):
    obj = build(family, tmp_path)
    named, _ = rig.auto_map(obj)
    old = rename(obj)
    found, why = rig.auto_map(obj)
    assert {j: old[b] for j, b in found.items()} == named
    assert set(why.values()) == {"structure"}


def test_names_win_where_they_are_clear_and_structure_fills_the_rest(tmp_path):
    """CMU's Chest by name, though the arms hang from Chest2; unknown names are filled by
    structure; a name that contradicts the tree (a "LeftHand" under the right forearm) loses."""
    obj = build("cmu-upleg", tmp_path)
    obj.data.bones["Neck"].name = "bone_a"
    obj.data.bones["Neck1"].name = "bone_b"
    obj.data.bones["RightHand"].name = "xyz"
    obj.data.bones["LeftFingerBase"].name = "RightHand"  # a misnamed finger on the left hand
    found, why = rig.auto_map(obj)
    assert (found["Neck"], why["Neck"]) == ("bone_a", "structure")
    assert (found["Hand_R"], why["Hand_R"]) == ("xyz", "structure")
    assert (found["Chest"], why["Chest"]) == ("Spine1", "name")
    assert (found["Hand_L"], why["Hand_L"]) == ("LeftHand", "name")


def test_facing_and_sides_come_from_the_rest(tmp_path):
    """The same Mixamo rig turned to face +Y (the object turned 180 degrees): left is still the
    character's left, because the toes say which way it faces."""
    import math
    obj = build("mixamo", tmp_path)
    named, _ = rig.auto_map(obj)
    old = rename(obj)
    obj.rotation_euler[2] = math.pi
    bpy.context.view_layer.update()
    found, _ = rig.auto_map(obj)
    assert {j: old[b] for j, b in found.items()} == named


def test_a_bone_above_the_hips_is_the_top_joint(tmp_path):
    """Daz exports put a figure bone above the hip: it carries joint_Root (by structure: no name
    says so), and the rig maps all 22 joints."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    spec = [("Genesis", None, P["root"], None)] + [
        (n, p or "Genesis", h, t) for n, p, h, t in rows(FAMILIES["daz"])]
    obj = armature("daz-figure", [r[:3] for r in spec])
    found, why = rig.auto_map(obj)
    assert found == {**expected("daz"), "joint_Root": "Genesis"} and len(found) == 22
    assert why["joint_Root"] == "structure" and why["Hips"] == "name"
