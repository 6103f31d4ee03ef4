"""The first-run demo: the files it writes, the keys it sets, and that its poses are what they say."""
import numpy as np
import pytest

pytest.importorskip("bpy")

import bpy  # noqa: E402
from addon_clip import curves_co, model_file, slerp_reference  # noqa: E402
from model.tools import demo  # noqa: E402
from model.tools.canonical import canonical_bvh, skeleton  # noqa: E402
from sar_addon.blender.fcurves import channelbag  # noqa: E402
from sar_addon.blender.rig import Rig  # noqa: E402
from sar_addon.core import footlock, rotations as rot  # noqa: E402
from sar_addon.core.mapping import CANONICAL  # noqa: E402
from sar_addon.core.models import load_model  # noqa: E402
from sar_addon.core.pipeline import skeleton_of  # noqa: E402
from sar_addon.core.skeleton import forward_kinematics  # noqa: E402

FRAMES = np.arange(demo.KEY_FRAMES[0], demo.KEY_FRAMES[-1] + 1)
KEYS = np.array(demo.KEY_FRAMES) - demo.KEY_FRAMES[0]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("demo")
    quats, root = demo.key_poses()
    model = model_file(d / "tiny.pt", canonical_bvh(quats, root * 100.0))  # untrained: SLERP
    assert demo.main(["--out", str(d / "out"), "--model", str(model)]) == 0
    return d / "out", model


@pytest.fixture(scope="module")
def reopened(run):
    out, model = run
    bpy.ops.wm.open_mainfile(filepath=str(out / "demo.blend"))
    return bpy.data.objects["SAR"], bpy.data.objects["Blender default"], load_model(model)


def test_blend_reopens_with_both_armatures_and_the_key_range(reopened):
    sar, default, _ = reopened
    assert sar.type == default.type == "ARMATURE"
    assert sar.animation_data.action.name == "SAR"
    assert default.animation_data.action.name == "Blender default"
    assert sar.location.x < default.location.x
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end, scene.render.fps) == (1, 91, 30)


def test_blender_default_keeps_only_the_keys_and_sar_fills_every_frame(reopened):
    sar, default, _ = reopened
    filled, keys = curves_co(sar), curves_co(default)
    assert filled.keys() == keys.keys()
    written = [c for c in keys if c[0].endswith(".rotation_euler") or c[0] == 'pose.bones["Hips"].location']
    assert len(written) == 3 * len(CANONICAL) + 3  # every rotation and the hip trajectory
    for curve, co in keys.items():
        assert co[:, 0].tolist() == list(demo.KEY_FRAMES)
        want = FRAMES if curve in written else np.array(demo.KEY_FRAMES)  # rest offsets stay keys
        assert filled[curve][:, 0].tolist() == want.tolist(), curve
        assert np.array_equal(filled[curve][np.isin(want, demo.KEY_FRAMES)], co), curve  # keys kept
    point = channelbag(default).fcurves[0].keyframe_points[1]
    assert (point.interpolation, point.handle_left_type) == ("BEZIER", "AUTO_CLAMPED")


def test_keys_are_the_written_poses(reopened):
    sar, _, model = reopened
    rig = Rig(sar, model)
    quats, root = rig.pose(np.array(demo.KEY_FRAMES, dtype=np.float64))
    want_q, want_r = demo.key_poses()
    assert np.degrees(rot.quat_angle(quats, want_q)).max() < 1e-3
    np.testing.assert_allclose(root, want_r, atol=1e-5)


def test_untrained_model_fills_with_slerp_and_foot_lock(reopened):
    sar, default, model = reopened
    got_q, got_r = demo.sample_motion(sar, model)
    want_q, want_r = slerp_reference(got_q, got_r, KEYS)
    legs = [CANONICAL.index(n) for leg in footlock.LEGS for n in leg[:3]]
    rest = [j for j in range(len(CANONICAL)) if j not in legs]
    assert np.degrees(rot.quat_angle(got_q[:, rest], want_q[:, rest])).max() < 1e-2
    # the legs as the panel's default Foot Lock bends them (its IK on nearly straight legs turns
    # float32 differences of the fill into a tenth of a degree)
    lock_q, _ = footlock.lock_feet(want_q, want_r, np.isin(np.arange(len(FRAMES)), KEYS),
                                   skeleton_of(model), demo.FPS)
    assert np.degrees(rot.quat_angle(got_q[:, legs], lock_q[:, legs])).max() < 0.5
    assert np.degrees(rot.quat_angle(lock_q[:, legs], want_q[:, legs])).max() > 1.0  # it locked
    np.testing.assert_allclose(got_r, want_r, atol=1e-5)
    bez_q, bez_r = demo.sample_motion(default, model)  # Blender's curves are not SLERP
    assert np.abs(bez_r - want_r).max() > 1e-3


@pytest.mark.parametrize("name, min_shape", [("demo.png", (400, 1200)), ("demo_curves.png", (500, 800))])
def test_pictures_are_not_blank(run, name, min_shape):
    import matplotlib.image
    image = matplotlib.image.imread(run[0] / name)
    assert image.shape[0] >= min_shape[0] and image.shape[1] >= min_shape[1]
    assert image[..., :3].std() > 0.05


def test_missing_model_names_the_export_command(tmp_path, capsys):
    assert demo.main(["--out", str(tmp_path), "--model", str(tmp_path / "none.pt")]) == 1
    assert "python3 build.py export" in capsys.readouterr().err
    assert not (tmp_path / "demo.blend").exists()


def _positions(quats, root):
    return forward_kinematics(quats, root, skeleton())[1]


def _at(p, joint):
    return p[CANONICAL.index(joint)]


def test_stand_is_upright_facing_forward():
    p = _positions(*demo.pose((0, 0.93, 0)))
    assert _at(p, "Head")[1] > _at(p, "Chest")[1] > _at(p, "Hips")[1] > _at(p, "LowerLeg_L")[1] \
        > _at(p, "Foot_L")[1] > 0.0
    for side, sign in (("L", 1), ("R", -1)):  # the character's left is +X when it faces +Z
        assert sign * _at(p, f"Hand_{side}")[0] > 0.1 and sign * _at(p, f"Foot_{side}")[0] > 0.03
        assert _at(p, f"Toes_{side}")[2] - _at(p, f"Foot_{side}")[2] > 0.08
    thigh = _at(p, "LowerLeg_L") - _at(p, "UpperLeg_L")
    assert np.degrees(np.arccos(-thigh[1] / np.linalg.norm(thigh))) < 1.0  # straight down


def test_documented_bend_axes():
    stand = _positions(*demo.pose((0, 0.93, 0)))
    for side in "LR":
        knee = _positions(*demo.pose((0, 0.93, 0), **{f"LowerLeg_{side}": (0, 30, 0)}))
        assert _at(knee, f"Foot_{side}")[2] - _at(stand, f"Foot_{side}")[2] < -0.15  # foot goes back
        hip = _positions(*demo.pose((0, 0.93, 0), **{f"UpperLeg_{side}": (0, -30, 0)}))
        assert _at(hip, f"LowerLeg_{side}")[2] - _at(stand, f"LowerLeg_{side}")[2] > 0.15
        reach = _positions(*demo.pose((0, 0.93, 0), **{f"UpperArm_{side}": (0, -165, 0)}))
        assert _at(reach, f"Hand_{side}")[1] > _at(reach, "Head")[1] + 0.25
    lean = _positions(*demo.pose((0, 0.93, 0), Hips=(0, 20, 0)))
    assert _at(lean, "Head")[2] < -0.1


def test_pose_rejects_an_unknown_joint():
    with pytest.raises(ValueError, match="unknown joint 'Knee_L'"):
        demo.pose((0, 1, 0), Knee_L=(0, 30, 0))
