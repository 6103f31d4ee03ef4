"""Rigs in other rest poses: Mixamo (FBX-style axes, scale and rolls), Rigify's metarig (A-pose),
and a Bandai import whose rest was edited. Blender's own pose evaluation is the reference."""
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, synthetic_bvh  # noqa: E402
from addon_rigs import MIXAMO, key_random_poses, mixamo_armature, rigify_metarig  # noqa: E402
from sar_addon.blender import fill  # noqa: E402
from sar_addon.blender.fcurves import channelbag  # noqa: E402
from sar_addon.blender.rig import Rig  # noqa: E402
from sar_addon.core import retarget, rotations as rot  # noqa: E402
from sar_addon.core.channels import channels_to_quat  # noqa: E402
from sar_addon.core.errors import FillError  # noqa: E402
from sar_addon.core.models import DEFAULT_GRAPH, load_model  # noqa: E402

MODEL = Path(__file__).resolve().parents[1] / "sar_addon" / "sar_model.pt"
CMU_CLIP = Path(__file__).resolve().parent / "fixtures" / "cmu" / "131_02.bvh"
KEYS = [1, 31]


def moved_bandai(tmp_path):
    synthetic_bvh(tmp_path / "clip.bvh")
    arm = import_bvh(tmp_path / "clip.bvh")
    bpy.ops.object.mode_set(mode="EDIT")
    bones = arm.data.edit_bones
    bones["LowerArm_L"].head.z -= 8.0  # the left arm lowered, 20 cm at the hand, and a knee bent
    bones["Hand_L"].head.z -= 20.0
    bones["LowerLeg_L"].head.y -= 5.0
    bpy.ops.object.mode_set(mode="OBJECT")
    for fc in list(channelbag(arm).fcurves):
        channelbag(arm).fcurves.remove(fc)
    return arm


def cmu_rig(tmp_path):
    """The CMU clip's rig (zero-length hip, spine, neck and collar joints), its motion removed."""
    arm = import_bvh(CMU_CLIP)
    for fc in list(channelbag(arm).fcurves):
        channelbag(arm).fcurves.remove(fc)
    return arm


def renamed_mixamo(tmp_path):
    """Mixamo with meaningless bone names: mapped by structure alone."""
    return mixamo_armature(rename={n: f"bone_{i:03d}" for i, (n, _, _) in enumerate(MIXAMO)})


RIGS = {"mixamo": lambda tmp: mixamo_armature(), "rigify": lambda tmp: rigify_metarig(),
        "bandai-edited-rest": moved_bandai, "cmu": cmu_rig, "mixamo-renamed": renamed_mixamo}


@pytest.fixture(params=sorted(RIGS))
def rig_obj(request, tmp_path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = RIGS[request.param](tmp_path)
    bpy.context.scene.render.fps = 30  # the model's rate: no resampling
    key_random_poses(obj, KEYS, seed=1)
    return obj


@pytest.fixture(scope="module")
def model():
    return load_model(MODEL)


def blender_pose(obj, frame):
    """Armature-space (heads (B, 3), rotations (B, 3, 3)) by bone name, as Blender evaluates them."""
    bpy.context.scene.frame_set(frame)
    return {pb.name: (np.array(pb.head), np.array(pb.matrix.to_3x3())) for pb in obj.pose.bones}


def canonical_positions(quats, root, model):
    G = retarget.global_rotations(rot.quat_to_matrix(quats), model.parents)
    p = np.zeros(quats.shape[:-1] + (3,))
    for j, par in enumerate(model.parents):
        if par >= 0:
            p[..., j, :] = p[..., par, :] + np.einsum("...ij,j->...i", G[..., par, :, :], model.offsets[j])
    hips = model.joint_names.index("Hips")
    return p - p[..., hips:hips + 1, :] + root[..., None, :], G


def test_bones_point_where_blender_puts_them(rig_obj, model):
    """Every mapped bone that has one mapped child points the same way in the canonical skeleton
    as in Blender's evaluated pose, and the hips sit where Blender puts them. (Where unmapped bones
    lie between two mapped ones, as Mixamo's Spine1, their own turn bends the segment.)"""
    rig = Rig(rig_obj, model)
    names = model.joint_names
    quats, root = rig.pose(np.array(KEYS + [16], dtype=np.float64))
    pos, G = canonical_positions(quats, root, model)
    kids = retarget.mapped_children(model.parents, [n in rig.map for n in names])
    checked = 0
    for f, frame in enumerate(KEYS + [16]):
        pose = blender_pose(rig_obj, frame)
        hips = rig.axes @ pose[rig.map["Hips"]][0] * rig.scale
        np.testing.assert_allclose(G[f, 0] @ root[f], hips, atol=1e-5)  # root: in the top joint's frame
        for j, ch in kids.items():
            if len(ch) != 1 and names[j] not in ("Hips", "Chest"):
                continue
            for k, _ in ch[:1]:  # the first child: for hips and chest the central one
                if rig_obj.data.bones[rig.map[names[k]]].parent.name != rig.map[names[j]]:
                    continue
                want = rig.axes @ (pose[rig.map[names[k]]][0] - pose[rig.map[names[j]]][0])
                if np.linalg.norm(want) < 1e-6:
                    continue  # a zero-length bone (CMU's lowerback) points nowhere
                got = pos[f, k] - pos[f, j]
                cos = want @ got / np.linalg.norm(want) / np.linalg.norm(got)
                assert cos > 1 - 1e-8, (names[j], names[k], frame)
                checked += 1
    assert checked >= 3 * 12


def test_round_trip_reproduces_the_channels(rig_obj, model):
    rig = Rig(rig_obj, model)
    frames = np.array([1.0, 9.0, 23.0, 31.0])
    vals = rig.sample(frames)
    quats, root = rig.to_canonical(vals, frames)
    back = rig.from_canonical(quats, root, [v[0] for v in vals], frames)
    for b, v, w in zip(rig.bones, vals, back):
        n = b.n_rot
        q0 = channels_to_quat(v[:, :n], b.mode)
        q1 = channels_to_quat(w[:, :n], b.mode)
        assert rot.quat_angle(q0, q1).max() < 1e-6, b.name
        np.testing.assert_allclose(w[:, n:], v[:, n:], atol=1e-5)  # armature units (cm, m)


def test_rest_pose_is_carried_over(rig_obj, model):
    """At the rig's rest pose, each canonical bone takes the rig's rest direction: an A-pose
    rig gives the model an A-pose, a T-pose rig a T-pose."""
    for fc in list(channelbag(rig_obj).fcurves):
        channelbag(rig_obj).fcurves.remove(fc)
    for pb in rig_obj.pose.bones:
        pb.rotation_quaternion, pb.rotation_euler, pb.location = (1, 0, 0, 0), (0, 0, 0), (0, 0, 0)
        pb.rotation_axis_angle = (0, 0, 1, 0)
        pb.keyframe_insert("location", frame=1)
        pb.keyframe_insert("location", frame=2)
    rig = Rig(rig_obj, model)
    quats, root = rig.pose(np.array([1.0]))
    pos, _ = canonical_positions(quats, root, model)
    bones = rig_obj.data.bones
    for arm in ("UpperArm_L", "LowerArm_R", "UpperLeg_L"):
        child = {"UpperArm_L": "LowerArm_L", "LowerArm_R": "Hand_R", "UpperLeg_L": "LowerLeg_L"}[arm]
        j, k = model.joint_names.index(arm), model.joint_names.index(child)
        want = rig.axes @ (np.array(bones[rig.map[child]].head_local) - np.array(bones[rig.map[arm]].head_local))
        got = pos[0, k] - pos[0, j]
        assert want @ got / np.linalg.norm(want) / np.linalg.norm(got) > 1 - 1e-8


def test_fill_writes_the_models_poses_and_keeps_the_users_keys(rig_obj, model):
    rig = Rig(rig_obj, model)
    quats, root = rig.pose(np.array(KEYS, dtype=np.float64))
    before = curves_co(rig_obj)
    result = fill.fill_action(rig_obj, model=model)
    assert result.keys == KEYS and result.written == 29
    n = KEYS[1] - KEYS[0] + 1
    r_in = np.zeros((1, n) + quats.shape[1:-1] + (3,), dtype=np.float32)
    t_in = np.zeros((1, n, 3), dtype=np.float32)
    r_in[0, [0, -1]], t_in[0, [0, -1]] = rot.quat_to_aa(quats), root
    known = np.zeros((1, n), dtype=bool)
    known[0, [0, -1]] = True
    r_out, t_out = model.fill(r_in, t_in, known, DEFAULT_GRAPH, 8)
    frames = np.arange(KEYS[0] + 1, KEYS[1], dtype=np.float64)
    got_q, got_r = Rig(rig_obj, model).pose(frames)  # anew: the fill may add curves
    _, G_want = canonical_positions(rot.aa_to_quat(r_out[0, 1:-1].astype(np.float64)), t_out[0, 1:-1], model)
    _, G_got = canonical_positions(got_q, got_r, model)
    mapped = [model.joint_names.index(j) for j in rig.map]
    err = rot.quat_angle(rot.matrix_to_quat(G_got[:, mapped]), rot.matrix_to_quat(G_want[:, mapped]))
    assert err.max() < 1e-4  # every mapped bone turned as the model says, in world axes
    world_root = np.einsum("fij,fj->fi", G_want[:, 0], t_out[0, 1:-1])  # in the top joint's frame
    np.testing.assert_allclose(np.einsum("fij,fj->fi", G_got[:, 0], got_r), world_root, atol=1e-4)
    after = curves_co(rig_obj)
    mapped_bones = set(rig.map.values())
    for key, co in before.items():
        bone = key[0].split('"')[1]
        if bone in mapped_bones and ("rotation" in key[0] or bone == rig.map["Hips"]):
            assert len(after[key]) == n
            np.testing.assert_array_equal(after[key][np.isin(after[key][:, 0], KEYS)], co)
        else:  # bones the model does not drive, and other channels, keep their curves exactly
            np.testing.assert_array_equal(after[key], co)


def test_at_rest_the_model_sees_a_standing_body(rig_obj, model):
    """Twist as well as direction: at a T- or A-posed rig's rest, the spine and legs the model
    sees are within 40 degrees of retarget.STANDING, joint by joint (aligned from the canonical
    rest instead, legs would be half turned, their twist arbitrary). A rig that rests in the
    canonical rest keeps it where its rest was not edited."""
    for fc in list(channelbag(rig_obj).fcurves):
        channelbag(rig_obj).fcurves.remove(fc)
    for pb in rig_obj.pose.bones:
        pb.matrix_basis.identity()
    rig = Rig(rig_obj, model)
    quats, _ = rig.pose(np.array([1.0]))
    names = model.joint_names
    canonical_rest = rig_obj.name == "clip"  # the Bandai import, its left arm and knee edited
    for joint in ("Spine", "Chest", "UpperLeg_L", "LowerLeg_L", "Foot_L", "UpperLeg_R", "LowerLeg_R",
                  "Foot_R"):
        j = names.index(joint)
        if joint not in rig.map:
            continue
        if canonical_rest:
            angle = np.degrees(rot.quat_angle(quats[0, j], rot.quat_identity()))
            assert angle < (0.5 if joint in ("Spine", "Chest") or joint.endswith("_R") else 15), joint
        else:
            assert np.degrees(rot.quat_angle(quats[0, j], retarget.STANDING[j])) < 40, joint


@pytest.mark.parametrize("scale", [(0.01, 0.02, 0.01), (-0.01, 0.01, 0.01), (3.0, 3.0, 3.0)])
def test_stretched_mirrored_and_scaled_armatures_fill(scale, model):
    """Object scale, uneven or negative, changes nothing the model sees: the fill is finite and
    the rig's pose, read back, is the model's."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = mixamo_armature()
    obj.scale = scale
    bpy.context.view_layer.update()
    bpy.context.scene.render.fps = 30
    key_random_poses(obj, KEYS, seed=2)
    reference = Rig(obj, model).pose(np.array(KEYS, dtype=np.float64))
    result = fill.fill_action(obj, model=model)
    assert result.written == 29
    quats, root = Rig(obj, model).pose(np.arange(KEYS[0], KEYS[1] + 1, dtype=np.float64))
    assert np.isfinite(quats).all() and np.isfinite(root).all()
    assert rot.quat_angle(quats[[0, -1]], reference[0]).max() < 1e-5  # the keys kept


def test_a_rig_with_no_direction_at_the_hips_is_refused_by_bone_before_the_model(tmp_path):
    """Every bone on one spot: no rest alignment exists, so the fill stops before the model runs,
    naming the bone and why, and never blaming the model file."""
    from addon_rigs import armature
    bpy.ops.wm.read_factory_settings(use_empty=True)
    names = ["hips", "spine", "thigh.L", "shin.L", "foot.L", "thigh.R", "shin.R", "foot.R",
             "upper_arm.L", "forearm.L", "upper_arm.R", "forearm.R"]
    parents = [None, "hips", "hips", "thigh.L", "shin.L", "hips", "thigh.R", "shin.R", "spine",
               "upper_arm.L", "spine", "upper_arm.R"]
    obj = armature("flat", [(n, p, (0, 0, 1)) for n, p in zip(names, parents)])
    key_random_poses(obj, KEYS, seed=0)

    class Untouchable:  # a model that must not be called
        def __getattr__(self, name):
            return getattr(load_model(MODEL), name)

        def fill(self, *a, **k):
            raise AssertionError("the model ran")

    with pytest.raises(FillError) as e:
        fill.fill_action(obj, model=Untouchable())
    assert str(e.value).startswith("bone 'hips' cannot be aligned with the model's skeleton (joint "
                                   "Hips: every mapped child (Spine, UpperLeg_L, UpperLeg_R) sits on")
    assert "model file" not in str(e.value)
