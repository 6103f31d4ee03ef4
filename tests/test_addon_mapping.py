import pytest

from sar_addon.core.mapping import CANONICAL, CORE, check_core, coverage, map_bones, missing_core

MIXAMO = ["mixamorig:" + n for n in (
    "Hips Spine Spine1 Spine2 Neck Head HeadTop_End LeftShoulder LeftArm LeftForeArm LeftHand "
    "LeftHandIndex1 RightShoulder RightArm RightForeArm RightHand LeftUpLeg LeftLeg LeftFoot "
    "LeftToeBase LeftToe_End RightUpLeg RightLeg RightFoot RightToeBase").split()]
CMU = ("Hips LHipJoint LeftUpLeg LeftLeg LeftFoot LeftToeBase RHipJoint RightUpLeg RightLeg RightFoot "
       "RightToeBase LowerBack Spine Spine1 Neck Neck1 Head LeftShoulder LeftArm LeftForeArm LeftHand "
       "RightShoulder RightArm RightForeArm RightHand").split()
CLASSIC = ("Hips Spine Chest Neck Head LeftCollar LeftShoulder LeftElbow LeftWrist RightCollar "
           "RightShoulder RightElbow RightWrist LeftHip LeftKnee LeftAnkle RightHip RightKnee "
           "RightAnkle").split()
ASF = ("root lhipjoint lfemur ltibia lfoot ltoes rhipjoint rfemur rtibia rfoot rtoes lowerback "
       "upperback thorax lowerneck upperneck head lclavicle lhumerus lradius lwrist lhand rclavicle "
       "rhumerus rradius rwrist rhand").split()
METARIG = ("spine spine.001 spine.002 spine.003 spine.004 spine.005 spine.006 shoulder.L upper_arm.L "
           "forearm.L hand.L shoulder.R upper_arm.R forearm.R hand.R pelvis.L thigh.L shin.L foot.L "
           "toe.L heel.02.L pelvis.R thigh.R shin.R foot.R toe.R heel.02.R breast.L").split()
RIGIFY = ["root", "torso", "hips", "chest", "thigh_fk.L", "thigh_ik.L", "upper_arm_fk.L",
          "ORG-thigh.L", "MCH-thigh_parent.L"] + [
    "DEF-" + n for n in METARIG if not n.startswith(("pelvis", "heel", "breast"))] + [
    "DEF-thigh.L.001", "DEF-upper_arm.R.001", "DEF-shin.L.001", "DEF-forearm.L.001"]
GAME = ("pelvis spine chest neck head L_clavicle L_upperarm L_forearm L_hand R_clavicle R_upperarm "
        "R_forearm R_hand thigh_l calf_l foot_l ball_l thigh_r calf_r foot_r ball_r").split()
DAZ = ("hip abdomen chest neck head lCollar lShldr lForeArm lHand rCollar rShldr rForeArm rHand "
       "lThigh lShin lFoot lToe rThigh rShin rFoot rToe").split()
UNREAL = ("root pelvis spine_01 spine_02 spine_03 neck_01 head clavicle_l upperarm_l "
          "upperarm_twist_01_l lowerarm_l hand_l index_01_l clavicle_r upperarm_r lowerarm_r hand_r "
          "thigh_l thigh_twist_01_l calf_l foot_l ball_l thigh_r calf_r foot_r ball_r ik_foot_root "
          "ik_foot_l ik_hand_root ik_hand_gun ik_hand_l").split()
CC = ["CC_Base_" + n for n in (
    "BoneRoot Hip Pelvis Waist Spine01 Spine02 NeckTwist01 NeckTwist02 Head L_Clavicle L_Upperarm "
    "L_UpperarmTwist01 L_Forearm L_Hand R_Clavicle R_Upperarm R_Forearm R_Hand L_Thigh L_ThighTwist01 "
    "L_Calf L_Foot L_ToeBase R_Thigh R_Calf R_Foot R_ToeBase").split()]


def test_bandai_names_map_to_themselves():
    assert map_bones(CANONICAL) == {j: j for j in CANONICAL}
    assert coverage(map_bones(CANONICAL)) == (22, 22)


@pytest.mark.parametrize("names, expected", [
    (MIXAMO, {"Hips": "mixamorig:Hips", "Spine": "mixamorig:Spine", "Chest": "mixamorig:Spine2",
              "Shoulder_L": "mixamorig:LeftShoulder", "UpperArm_L": "mixamorig:LeftArm",
              "LowerArm_R": "mixamorig:RightForeArm", "UpperLeg_L": "mixamorig:LeftUpLeg",
              "LowerLeg_L": "mixamorig:LeftLeg", "Toes_R": "mixamorig:RightToeBase"}),
    (CMU, {"Spine": "LowerBack", "Chest": "Spine1", "Neck": "Neck", "UpperLeg_R": "RightUpLeg",
           "Foot_L": "LeftFoot", "Shoulder_R": "RightShoulder", "Hand_L": "LeftHand"}),
    (CLASSIC, {"Shoulder_L": "LeftCollar", "UpperArm_L": "LeftShoulder", "LowerArm_L": "LeftElbow",
               "Hand_R": "RightWrist", "UpperLeg_L": "LeftHip", "LowerLeg_R": "RightKnee",
               "Foot_L": "LeftAnkle", "Chest": "Chest", "Spine": "Spine"}),
    (ASF, {"Hips": "root", "Spine": "lowerback", "Chest": "thorax", "Neck": "lowerneck",
           "UpperLeg_L": "lfemur", "LowerLeg_R": "rtibia", "UpperArm_L": "lhumerus",
           "LowerArm_R": "rradius", "Hand_L": "lwrist", "Shoulder_R": "rclavicle"}),
    (METARIG, {"Hips": "spine", "Spine": "spine.001", "Chest": "spine.003", "Neck": "spine.004",
               "Head": "spine.006", "UpperArm_L": "upper_arm.L", "LowerArm_L": "forearm.L",
               "UpperLeg_R": "thigh.R", "LowerLeg_R": "shin.R", "Toes_L": "toe.L"}),
    (RIGIFY, {"Hips": "DEF-spine", "Chest": "DEF-spine.003", "UpperLeg_L": "DEF-thigh.L",
              "UpperArm_R": "DEF-upper_arm.R", "LowerArm_L": "DEF-forearm.L", "Foot_R": "DEF-foot.R"}),
    (GAME, {"Hips": "pelvis", "Shoulder_L": "L_clavicle", "UpperArm_R": "R_upperarm",
            "UpperLeg_L": "thigh_l", "LowerLeg_L": "calf_l", "Toes_R": "ball_r"}),
    (DAZ, {"Hips": "hip", "Spine": "abdomen", "Chest": "chest", "Shoulder_L": "lCollar",
           "UpperArm_L": "lShldr", "LowerArm_R": "rForeArm", "UpperLeg_R": "rThigh", "Toes_L": "lToe"}),
    (UNREAL, {"joint_Root": "root", "Hips": "pelvis", "Spine": "spine_01", "Chest": "spine_03",
              "Neck": "neck_01", "UpperArm_L": "upperarm_l", "Hand_L": "hand_l", "Foot_R": "foot_r"}),
    (CC, {"Hips": "CC_Base_Hip", "Spine": "CC_Base_Waist", "Chest": "CC_Base_Spine02",
          "Neck": "CC_Base_NeckTwist01", "UpperArm_L": "CC_Base_L_Upperarm",
          "LowerLeg_R": "CC_Base_R_Calf", "Toes_L": "CC_Base_L_ToeBase"}),
])
def test_rig_families(names, expected):
    got = map_bones(names)
    assert {j: got.get(j) for j in expected} == expected
    assert missing_core(got) == []
    assert len(set(got.values())) == len(got)  # one bone per joint


def test_rigify_controls_and_twist_segments_are_ignored():
    got = map_bones(RIGIFY)
    assert all(b.startswith("DEF-") and not b.endswith(".001") or b == "DEF-spine.001" for b in got.values())
    assert coverage(got) == (21, 22)


def test_missing_core_joints_are_named():
    names = [n for n in MIXAMO if "LeftLeg" not in n and "RightArm" not in n]
    got = map_bones(names)
    assert missing_core(got) == ["LowerLeg_L", "UpperArm_R"]
    with pytest.raises(ValueError, match="core joint.s. LowerLeg_L, UpperArm_R; rename"):
        check_core(got)
    with pytest.raises(ValueError, match=", ".join(CORE)):
        check_core(map_bones(["Bone", "Bone.001", "lowerback_ctrl"]))


def test_twist_chain_takes_a_joints_twist_segments_only():
    from sar_addon.core.mapping import twist_chain
    parent = {"DEF-spine": None, "DEF-spine.001": "DEF-spine", "DEF-thigh.L": "DEF-spine",
              "DEF-thigh.L.001": "DEF-thigh.L", "DEF-shin.L": "DEF-thigh.L.001",
              "DEF-shin.L.001": "DEF-shin.L", "DEF-foot.L": "DEF-shin.L.001",
              "DEF-foot.L.001": "DEF-spine"}  # a namesake elsewhere is no segment
    taken = {"DEF-spine", "DEF-spine.001", "DEF-thigh.L", "DEF-shin.L", "DEF-foot.L"}
    assert twist_chain("DEF-thigh.L", parent, taken) == ["DEF-thigh.L", "DEF-thigh.L.001"]
    assert twist_chain("DEF-shin.L", parent, taken) == ["DEF-shin.L", "DEF-shin.L.001"]
    assert twist_chain("DEF-spine", parent, taken) == ["DEF-spine"]  # .001 is a joint of its own
    assert twist_chain("DEF-foot.L", parent, taken) == ["DEF-foot.L"]
