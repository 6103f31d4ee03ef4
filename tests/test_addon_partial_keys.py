"""Keys on some bones only (issue 28): staggered keys, a limb keyed alone as a pin, and Fill
Selected Bones, through fill_action, the operator and the batch command."""
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, synthetic_bvh  # noqa: E402
from sar_addon import batch  # noqa: E402
from sar_addon.blender import fill  # noqa: E402
from sar_addon.blender.fcurves import channelbag  # noqa: E402
from sar_addon.blender.rig import Rig  # noqa: E402
from sar_addon.core import rotations as rot  # noqa: E402
from sar_addon.core.bvh import read_bvh  # noqa: E402
from sar_addon.core.mapping import CANONICAL, PARTS  # noqa: E402
from sar_addon.core.models import SlerpModel, load_model  # noqa: E402
from sar_addon.core.pins import pin_targets  # noqa: E402
from sar_addon.core.pipeline import skeleton_of  # noqa: E402
from sar_addon.core.skeleton import forward_kinematics  # noqa: E402

MODEL = Path(__file__).resolve().parents[1] / "sar_addon" / "sar_model.pt"
ARMS = PARTS["arm_l"] + PARTS["arm_r"]
LEG_L = PARTS["leg_l"]


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    path = tmp_path_factory.mktemp("partial") / "clip.bvh"
    synthetic_bvh(path, n_frames=61)
    return path


def keyed(path, frames_of):
    """The clip imported with each bone's keys only at frames_of(bone)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = import_bvh(path)
    for fc in channelbag(arm).fcurves:
        keep = frames_of(fc.data_path.split('"')[1])
        kp = fc.keyframe_points
        for i in reversed(range(len(kp))):
            if round(kp[i].co[0]) not in keep:
                kp.remove(kp[i], fast=True)
        fc.update()
    return arm


def staggered(bone):
    return [1, 21, 41, 61] if bone in ARMS else [1, 31, 61]


def per_joint_slerp(q, r, frames_of):
    """Each joint (and the hips' place) between its own keys: the reference (0-based rows)."""
    out_q, out_r = q.copy(), r.copy()
    for j, name in enumerate(CANONICAL):
        ks = np.array(frames_of(name)) - 1
        for a, b in zip(ks[:-1], ks[1:]):
            u = (np.arange(a, b + 1) - a) / (b - a)
            out_q[a:b + 1, j] = rot.quat_slerp(q[a, j], q[b, j], u)
            if name == "Hips":
                out_r[a:b + 1] = r[a] + (r[b] - r[a]) * u[:, None]
    return out_q, out_r


def test_staggered_keys_are_known_per_bone_and_each_bone_fills_between_its_own(clip):
    frames = np.arange(1, 62, dtype=np.float64)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    q, r = Rig(import_bvh(clip), SlerpModel()).pose(frames)  # the capture
    arm = keyed(clip, staggered)
    before = curves_co(arm)
    result = fill.fill_action(arm, model=SlerpModel())
    assert result.keys == [1, 61] and result.partial == 3  # 21, 31 and 41 are partly known
    got_q, got_r = Rig(arm, SlerpModel()).pose(frames)
    ref_q, ref_r = per_joint_slerp(q, r, staggered)
    assert rot.quat_angle(got_q, ref_q).max() < 1e-4
    np.testing.assert_allclose(got_r, ref_r, atol=1e-5)
    # not what a fill of whole-pose keys gives: the legs at 21 and 41 are not held at their
    # Bezier values there, and the arms' keys at 31 are not taken from their curves
    legs = [CANONICAL.index(j) for j in PARTS["leg_l"] + PARTS["leg_r"]]
    assert rot.quat_angle(got_q[20, legs], q[20, legs]).max() > 0.01
    after = curves_co(arm)
    for (path, i), co in before.items():  # every key the animator set is still there, exactly
        kept = after[path, i]
        assert all(any((row == k).all() for row in kept) for k in co)


def test_a_limb_keyed_alone_is_a_pin_the_body_moves_to_meet(clip):
    model = load_model(MODEL)

    def pinned(bone):
        return [1, 16, 31] if bone in LEG_L else [1, 31]

    arm = keyed(clip, pinned)
    rig = Rig(arm, model)
    shown_q, shown_r = rig.pose(np.array([16.0]))  # the pose Blender shows at the pin
    sk = rig_skeleton(model)
    foot = CANONICAL.index("Foot_L")
    target = forward_kinematics(shown_q, shown_r, sk)[1][0, foot]
    fill.fill_action(arm, model=model, foot_lock=True)
    q, r = Rig(arm, model).pose(np.array([16.0]))
    assert np.linalg.norm(forward_kinematics(q, r, sk)[1][0, foot] - target) < 0.01
    free = keyed(clip, lambda bone: [1, 31])
    fill.fill_action(free, model=model, foot_lock=True)
    fq, fr = Rig(free, model).pose(np.array([16.0]))
    assert np.linalg.norm(fr - r) > 1e-3  # the hips moved to meet the pin


def rig_skeleton(model):
    from sar_addon.core.skeleton import Skeleton
    return Skeleton(tuple(model.joint_names), np.asarray(model.parents), np.asarray(model.offsets),
                    list(model.joint_names).index("Hips"))


@pytest.mark.parametrize("method", ["sar", "slerp"])
def test_fill_selected_bones_leaves_every_other_bone_as_it_is(clip, tmp_path, method):
    out = tmp_path / "out.bvh"
    assert batch.main([str(clip), "--keys", "1,31,61", "--bones", ",".join(LEG_L), "--method",
                       method, "--model", str(MODEL), "--output", str(out)]) == 0
    src, got = read_bvh(clip), read_bvh(out)
    legs = [src.names.index(j) for j in LEG_L]
    rest = [j for j in range(len(src.names)) if j not in legs]
    np.testing.assert_allclose(got.rotations[:, rest], src.rotations[:, rest], atol=1e-5)
    np.testing.assert_allclose(got.positions[:, rest], src.positions[:, rest], atol=1e-4)
    assert rot.quat_angle(got.rotations[1:30, legs], src.rotations[1:30, legs]).max() > 0.01
    keys = [0, 30, 60]
    assert rot.quat_angle(got.rotations[keys][:, legs], src.rotations[keys][:, legs]).max() < 1e-4


def test_a_pin_is_one_limb_keyed_alone_and_staggered_limbs_are_not():
    model = load_model(MODEL)
    J = len(CANONICAL)

    def row(*parts, root=False):
        k = np.zeros(J + 1, bool)
        for p in parts:
            k[[CANONICAL.index(j) for j in PARTS[p]]] = True
        k[J] = root
        return k

    known = np.array([row("leg_l"), row("arm_l", "arm_r"), row("arm_l", "spine"),
                      row("leg_r", root=True), row("arm_r")])
    frames = np.arange(5) + 10
    q = np.tile(np.array([1.0, 0, 0, 0]), (5, J, 1))
    r = np.tile([0.0, 0.9, 0.0], (5, 1))
    pins = pin_targets(skeleton_of(model), frames, q, r, known)
    assert [(f, end) for f, end, _ in pins] == [(10, "Foot_L"), (14, "Hand_R")]


def test_staggered_keys_and_a_pin_through_the_operator_undo_in_one_step(clip):
    import sar_addon

    def frames_of(bone):
        return [1, 16, 31] if bone in LEG_L else [1, 11, 21, 31] if bone in ARMS else [1, 31]

    arm = keyed(clip, frames_of)
    name = arm.name
    sar_addon.register()
    try:
        bpy.context.view_layer.objects.active = arm
        before = curves_co(arm)
        bpy.ops.ed.undo_push(message="before")
        assert bpy.ops.anim.sar_fill('EXEC_DEFAULT', True, model_path=str(MODEL)) == {"FINISHED"}
        after = curves_co(bpy.data.objects[name])
        for key, co in before.items():  # the animator's keys, exactly, and every frame filled
            assert all(any((row == k).all() for row in after[key]) for k in co)
            if filled(key):
                assert sorted(after[key][:, 0]) == list(range(1, 32))
        bpy.ops.ed.undo()
        undone = curves_co(bpy.data.objects[name])
        assert all(np.array_equal(undone[k], before[k]) for k in before)
    finally:
        sar_addon.unregister()


def test_the_batch_command_fills_staggered_keys_in_a_blend_as_keyed(clip, tmp_path):
    arm = keyed(clip, staggered)
    name, before = arm.name, curves_co(arm)
    src, out = tmp_path / "staggered.blend", tmp_path / "out.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    assert batch.main([str(src), "--method", "slerp", "--output", str(out)]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    after = curves_co(bpy.data.objects[name])
    for key, co in before.items():
        assert all(any((row == k).all() for row in after[key]) for k in co)
        if filled(key):
            assert sorted(after[key][:, 0]) == list(range(1, 62))


def filled(key):
    """Whether the fill writes this (data path, index): rotations, and the hips' location."""
    return "rotation" in key[0] or key[0].startswith('pose.bones["Hips"].location')
