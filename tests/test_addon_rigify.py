"""Rigify's generated rig, keyed on its controls (FK, IK legs, IK on all four limbs, the rig's
default IK stretch): between the keys its deform bones follow the fill the plain metarig gets
from the same deform poses; keys stay, nothing is keyed on DEF-, ORG- or MCH- bones, one undo
restores the action, and the batch command fills it in a .blend. A rig whose deform bones
follow constraints the add-on does not know is refused before anything is written."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import addon_rigify as rigify  # noqa: E402
from addon_rigs import key_random_poses, mixamo_armature  # noqa: E402
import sar_addon  # noqa: E402
from sar_addon import batch  # noqa: E402
from sar_addon.blender import control_solve, controls, fill, rig as rigging  # noqa: E402
from sar_addon.blender.fcurves import channelbag, snapshot  # noqa: E402
from sar_addon.blender.rig import Rig  # noqa: E402
from sar_addon.core.errors import FillError  # noqa: E402
from sar_addon.core.models import DEFAULT_MODEL, SlerpModel, load_model  # noqa: E402

KEYS = [1, 9, 17]


@pytest.fixture(scope="session")
def rig_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("rigify") / "rig.blend"
    rigify.generate(path)
    return path


def _deform(rig):
    table = controls.find_table(rig)[1]
    joints = list(table["joints"])
    return joints, [table["joints"][j]["deform"] for j in joints]


def _curves(obj):
    return [fc for fc in channelbag(obj).fcurves]


def _filled_against_metarig(rig_file, ik, pole=False):
    """(errors (frames between keys, joints) in metres, rig), checking on the way that the
    keyed poses and keys stay and that only controls are keyed."""
    rig, meta = rigify.open_rig(rig_file)
    rigify.key_poses(rig, KEYS, ik=ik, pole=pole)
    rigify.copy_to_metarig(rig, meta, KEYS)
    joints, deform = _deform(rig)
    frames = np.arange(KEYS[0], KEYS[-1] + 1)
    before = rigify.heads(rig, deform, frames)
    keyed = {(fc.data_path, fc.array_index): [fc.evaluate(k) for k in KEYS] for fc in _curves(rig)}
    model = SlerpModel()
    fill.fill_action(meta, model=model)
    result = fill.fill_action(rig, model=model)
    assert result.keys == KEYS and result.written == KEYS[-1] - KEYS[0] + 1 - len(KEYS)
    got = rigify.heads(rig, deform, frames)
    want = rigify.heads(meta, [d[4:] for d in deform], frames)
    gap = ~np.isin(frames, KEYS)
    np.testing.assert_allclose(got[~gap], before[~gap], atol=1e-5)  # the keyed poses stay
    for fc in _curves(rig):
        assert not fc.data_path.startswith(('pose.bones["DEF-', 'pose.bones["ORG-',
                                            'pose.bones["MCH-')), fc.data_path
        if (fc.data_path, fc.array_index) in keyed:  # the keys' own values stay
            np.testing.assert_allclose([fc.evaluate(k) for k in KEYS],
                                       keyed[fc.data_path, fc.array_index], atol=1e-6)
    return np.linalg.norm(got - want, axis=-1)[gap], rig


def test_the_rig_reads_as_the_metarig_with_its_deform_poses(rig_file):
    rig, meta = rigify.open_rig(rig_file)
    rigify.key_poses(rig, KEYS, ik=("leg_l", "leg_r"))
    rigify.copy_to_metarig(rig, meta, KEYS)
    model = load_model(DEFAULT_MODEL)  # the canonical skeleton's axes matter
    frames = np.array(KEYS, dtype=np.float64)
    got_q, got_r = controls.open_rig(rig, model).pose(frames)
    want_q, want_r = Rig(meta, model).pose(frames)
    np.testing.assert_allclose(np.abs((got_q * want_q).sum(-1)), 1.0, atol=1e-6)
    np.testing.assert_allclose(got_r, want_r, atol=1e-5)


def test_a_filled_twist_is_held_by_the_controls(rig_file):
    """Rigify spreads a limb's twist over its deform segments; the solve still settles on a
    pose whose upper arm and thigh are twisted away from the keys."""
    from sar_addon.core import rotations as rot
    rig, _ = rigify.open_rig(rig_file)
    rigify.key_poses(rig, KEYS, ik=("leg_l", "leg_r"))
    control = controls.open_rig(rig, SlerpModel())
    q, r = control.pose(np.array([5.0]))
    names = control.model.joint_names
    for joint in ("UpperArm_L", "UpperLeg_R"):
        j = names.index(joint)
        q[:, j] = rot.quat_mul(q[:, j], rot.aa_to_quat(np.array([0.0, 0.4, 0.0])))
    previous = [np.zeros((1, len(c.curves))) for c in control.bones]
    control.from_canonical(q, r, previous, np.array([5.0]), np.zeros(1, int))
    assert control.passes[0] < control_solve.PASSES


def test_fk_limbs_follow_the_metarig(rig_file):
    err, rig = _filled_against_metarig(rig_file, ik=())
    assert err.mean() < 0.01 and err.max() < 0.03, (err.mean(), err.max())
    written = {fc.data_path.split('"')[1] for fc in _curves(rig)}
    assert {"thigh_fk.L", "hand_fk.R", "torso", "chest"} <= written
    assert not written & {"foot_ik.L", "hand_ik.L", "thigh_ik.L"}


def test_ik_legs_fk_arms_follow_the_metarig(rig_file):
    err, rig = _filled_against_metarig(rig_file, ik=("leg_l", "leg_r"))
    assert err.mean() < 0.02 and err.max() < 0.03, (err.mean(), err.max())
    assert rig.pose.bones["thigh_parent.L"]["IK_Stretch"] == 1.0  # the rig's default stretch
    written = {fc.data_path.split('"')[1] for fc in _curves(rig)}
    assert {"foot_ik.L", "thigh_ik.R", "upper_arm_fk.L"} <= written
    assert not written & {"thigh_fk.L", "shin_fk.R"}


def test_ik_on_all_limbs_follows_the_metarig(rig_file):
    err, rig = _filled_against_metarig(rig_file, ik=tuple(rigify.LIMBS))
    assert err.mean() < 0.02 and err.max() < 0.03, (err.mean(), err.max())
    written = {fc.data_path.split('"')[1] for fc in _curves(rig)}
    assert {"hand_ik.L", "upper_arm_ik.R", "foot_ik.R"} <= written


def test_ik_legs_with_pole_targets_follow_the_metarig(rig_file):
    err, rig = _filled_against_metarig(rig_file, ik=("leg_l", "leg_r"), pole=True)
    assert err.mean() < 0.02 and err.max() < 0.03, (err.mean(), err.max())
    written = {fc.data_path.split('"')[1] for fc in _curves(rig)}
    assert {"thigh_ik_target.L", "foot_ik.R"} <= written and "thigh_ik.L" not in written


def test_foot_lock_key_reduction_and_strength_work_on_the_controls(rig_file):
    rig, _ = rigify.open_rig(rig_file)
    rigify.key_poses(rig, KEYS, ik=("leg_l", "leg_r"))
    joints, deform = _deform(rig)
    before = rigify.heads(rig, deform, KEYS)
    fill.fill_action(rig, model=load_model(DEFAULT_MODEL), foot_lock=True,
                     tolerance=(0.5, 2.0), strength={"arm_l": 0.0})
    np.testing.assert_allclose(rigify.heads(rig, deform, KEYS), before, atol=1e-5)
    bag = channelbag(rig).fcurves
    foot = bag.find('pose.bones["foot_ik.L"].location', index=2)
    assert 3 < len(foot.keyframe_points) < KEYS[-1] - KEYS[0] + 1  # Key Reduction: few keys
    arm = bag.find('pose.bones["upper_arm_fk.L"].rotation_quaternion', index=1)
    assert len(arm.keyframe_points) == len(KEYS)  # strength 0: the keys' own interpolation


def test_operator_fills_the_controls_and_one_undo_restores(rig_file):
    rig, _ = rigify.open_rig(rig_file)
    sar_addon.register()
    try:
        rigify.key_poses(rig, KEYS)
        from sar_addon.ui import menus, panels
        for fc in _curves(rig):  # Fill Selected Gap finds the keys selected on the controls
            for kp in fc.keyframe_points:
                kp.select_control_point = round(kp.co[0]) in KEYS[1:]
        assert menus.selected_gap(rig) == (KEYS[1], KEYS[2])
        lines = [text for _, text in panels.status_lines(rig, "")]
        assert "Controls keyed through rigify.json" in lines and "Bones mapped: 21/22" in lines
        bpy.ops.ed.undo_push(message="keys")
        before = snapshot(channelbag(rig))
        assert bpy.ops.anim.sar_fill('EXEC_DEFAULT', True, use_foot_lock=False) == {'FINISHED'}
        fc = channelbag(rig).fcurves.find('pose.bones["thigh_fk.L"].rotation_quaternion')
        assert len(fc.keyframe_points) == KEYS[-1] - KEYS[0] + 1
        bpy.ops.ed.undo()
        rig = bpy.data.objects["rig"]
        after = snapshot(channelbag(rig))
        assert after[0].keys() == before[0].keys()
        for key, (n, state) in before[0].items():
            assert after[0][key][0] == n
            for (name, a), (_, b) in zip(state, after[0][key][1]):
                np.testing.assert_array_equal(a, b, err_msg=f"{key} {name}")
    finally:
        sar_addon.unregister()


def test_batch_fills_the_rig_in_a_blend(rig_file, tmp_path, capsys):
    rig, _ = rigify.open_rig(rig_file)
    rigify.key_poses(rig, KEYS)
    src, out = tmp_path / "keyed.blend", tmp_path / "filled.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src), copy=True)
    assert batch.main([str(src), "--armature", "rig", "--show-map"]) == 0
    shown = capsys.readouterr().out
    assert "DEF-thigh.L + DEF-thigh.L.001" in shown and "thigh_fk.L" in shown, shown
    assert batch.main([str(src), "--armature", "rig", "--method", "slerp",
                       "--output", str(out)]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    fc = channelbag(bpy.data.objects["rig"]).fcurves.find(
        'pose.bones["thigh_fk.L"].rotation_quaternion', index=0)
    co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
    fc.keyframe_points.foreach_get("co", co)
    assert co[0::2].tolist() == list(range(KEYS[0], KEYS[-1] + 1))


def test_deform_bones_driven_by_unknown_constraints_are_refused(tmp_path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = mixamo_armature()
    key_random_poses(arm, [1, 9], seed=2)
    target = bpy.data.objects.new("target", None)
    bpy.context.scene.collection.objects.link(target)
    con = arm.pose.bones["mixamorig:LeftArm"].constraints.new("COPY_ROTATION")
    con.target = target
    arm.pose.bones["mixamorig:LeftLeg"].driver_add("rotation_quaternion", 1)
    before = snapshot(channelbag(arm))
    with pytest.raises(FillError) as e:
        fill.fill_action(arm, model=SlerpModel())
    msg = str(e.value)
    assert "\n" not in msg and "UpperArm_L (mixamorig:LeftArm: copy rotation)" in msg, msg
    assert "LowerLeg_L (mixamorig:LeftLeg: a driver)" in msg, msg
    assert "control table" in msg and "Bake to Deform Bones" in msg, msg
    after = snapshot(channelbag(arm))
    assert {k: v[0] for k, v in after[0].items()} == {k: v[0] for k, v in before[0].items()}
    result = fill.fill_action(arm, model=SlerpModel(), bake=True)
    assert result.written == 7


def _controlled_mixamo():
    """(armature, {joint: deform bone}): a Mixamo rig (FBX axes, centimetres) whose every bone
    copies the transforms of a control bone CTRL_<bone> in a twin hierarchy: a control rig no
    shipped table knows."""
    arm = mixamo_armature()
    found = rigging.auto_map(arm)[0]
    bpy.ops.object.mode_set(mode="EDIT")
    bones = arm.data.edit_bones
    for b in list(bones):
        c = bones.new("CTRL_" + b.name)
        c.head, c.tail, c.roll = b.head, b.tail, b.roll
    for b in [b for b in bones if not b.name.startswith("CTRL_") and b.parent]:
        bones["CTRL_" + b.name].parent = bones["CTRL_" + b.parent.name]
    bpy.ops.object.mode_set(mode="OBJECT")
    for pb in [pb for pb in arm.pose.bones if not pb.name.startswith("CTRL_")]:
        con = pb.constraints.new("COPY_TRANSFORMS")
        con.target, con.subtarget = arm, "CTRL_" + pb.name
        arm.pose.bones["CTRL_" + pb.name].rotation_mode = "QUATERNION"
    return arm, found


def _key_twins(pairs, keys, seed=3):
    """Key the same random rotations (and root location) on each (pose bone, pose bone) pair."""
    rng = np.random.default_rng(seed)
    for f in keys:
        for a, b in pairs:
            q = rigify.random_turn(rng, 0.3)
            for pb in (a, b):
                rigify.key_rotation(pb, q, f)
            if a.parent is None:
                a.location = b.location = rng.normal(size=3) * 10.0
                for pb in (a, b):
                    pb.keyframe_insert("location", frame=f)


def test_another_control_rig_is_filled_through_a_table_of_its_own(tmp_path, monkeypatch):
    import json
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm, found = _controlled_mixamo()
    plain = mixamo_armature()  # the same rig without controls, keyed on its bones
    for obj in (arm, plain):
        obj.animation_data_create()
    _key_twins([(arm.pose.bones["CTRL_" + pb.name], pb) for pb in plain.pose.bones], KEYS)
    monkeypatch.setattr(controls, "user_tables", lambda: tmp_path)
    with pytest.raises(FillError, match=r"follow constraints or drivers.*control table in "):
        fill.fill_action(arm, model=SlerpModel())
    hips = found["Hips"]
    table = {"detect": ["CTRL_" + hips], "root": "CTRL_" + hips, "limbs": {},
             "joints": {j: {"deform": b, "fk": "CTRL_" + b} for j, b in found.items()
                        if j != "joint_Root"}}
    broken = {**table, "joints": {"Hips": {"fk": "CTRL_" + hips}}}
    (tmp_path / "twin.json").write_text(json.dumps(broken), encoding="utf-8")
    with pytest.raises(FillError, match=r"twin.json: an entry lacks 'deform'"):
        fill.fill_action(arm, model=SlerpModel())
    (tmp_path / "twin.json").write_text(json.dumps(table), encoding="utf-8")
    rows = dict((j, (b, w)) for j, b, w in controls.mapping_rows(arm))
    assert rows["Hips"] == (hips, f"writes CTRL_{hips} (root)"), rows["Hips"]
    fill.fill_action(arm, model=SlerpModel())
    fill.fill_action(plain, model=SlerpModel())
    names = [b for j, b in found.items() if j != "joint_Root"]
    frames = np.arange(KEYS[0], KEYS[-1] + 1)
    got, want = rigify.heads(arm, names, frames), rigify.heads(plain, names, frames)
    np.testing.assert_allclose(got, want, atol=1e-4)  # metres: the same fill, through controls
    assert not any(fc.data_path.split('"')[1] in names for fc in _curves(arm))
