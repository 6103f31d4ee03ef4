"""Strength per body part: 0 % leaves a part as Blender interpolates its keys (the evaluated pose,
every frame), 100 % is the plain fill, between is SLERP and a linear hip."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, synthetic_bvh, thin  # noqa: E402
from sar_addon.blender import fcurves, fill, strength  # noqa: E402
from sar_addon.blender.fcurves import channelbag  # noqa: E402
from sar_addon.core import rotations as rot  # noqa: E402
from sar_addon.core.errors import FillError  # noqa: E402
from sar_addon.core.models import SlerpModel  # noqa: E402

KEYS = [1, 31, 61]
FRAMES = range(1, 62)


@pytest.fixture(scope="module")
def path(tmp_path_factory):
    d = tmp_path_factory.mktemp("strength")
    synthetic_bvh(d / "clip.bvh")
    return d / "clip.bvh"


@pytest.fixture
def arm(path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = import_bvh(path)
    thin(obj, KEYS)
    return obj


def poses(obj):
    """{bone: (F, 4, 4)} evaluated basis matrices at every frame, through the depsgraph."""
    out = {b.name: [] for b in obj.pose.bones}
    for f in FRAMES:
        bpy.context.scene.frame_set(f)
        for b in obj.pose.bones:
            out[b.name].append(np.array(b.matrix_basis))
    return {k: np.array(v) for k, v in out.items()}


def plain_fill(obj):
    cbag = channelbag(obj)
    saved = fcurves.snapshot(cbag)
    fill.fill_action(obj, model=SlerpModel())
    filled = poses(obj)
    fcurves.restore(cbag, saved)
    return filled


def bones_of(*parts):
    return {j for p in parts for j in strength.PARTS[p]}  # the Bandai rig's bones are the joints


@pytest.mark.parametrize("zero", ["arm_l", "root", "leg_r"])
def test_zero_is_blenders_interpolation_and_full_the_plain_fill(arm, zero):
    blender = poses(arm)
    full = plain_fill(arm)
    before = curves_co(arm)
    strengths = dict.fromkeys(strength.PARTS, 1.0) | {zero: 0.0}
    fill.fill_action(arm, model=SlerpModel(), strength=strengths)
    got = poses(arm)
    for bone in got:
        ref = blender[bone] if bone in bones_of(zero) else full[bone]
        np.testing.assert_allclose(got[bone], ref, atol=2e-6, err_msg=bone)
    moved = [b for b in bones_of(zero) if np.abs(full[b] - blender[b]).max() > 1e-3]
    assert moved  # the two differ there: the test sees which one the part took
    after = curves_co(arm)
    for key, co in before.items():  # the user's keys stay as they were
        np.testing.assert_array_equal(after[key][np.isin(after[key][:, 0], co[:, 0])], co)


def test_half_is_halfway(arm):
    blender = poses(arm)
    full = plain_fill(arm)
    fill.fill_action(arm, model=SlerpModel(), strength={"spine": 0.5, "root": 0.5})
    got = poses(arm)
    for bone in ("Spine", "Head", "Hips"):
        q = [rot.matrix_to_quat(p[:, :3, :3]) for p in (blender[bone], got[bone], full[bone])]
        whole = rot.quat_angle(q[0], q[2])
        np.testing.assert_allclose(rot.quat_angle(q[0], q[1]), whole / 2, atol=1e-5)
        np.testing.assert_allclose(rot.quat_angle(q[1], q[2]), whole / 2, atol=1e-5)
    mid = (blender["Hips"][:, :3, 3] + full["Hips"][:, :3, 3]) / 2
    np.testing.assert_allclose(got["Hips"][:, :3, 3], mid, atol=1e-4)


def test_zero_with_key_reduction_writes_no_keys_on_that_part(arm):
    before = curves_co(arm)
    fill.fill_action(arm, model=SlerpModel(), strength={"arm_r": 0.0}, tolerance=(1.0, 5.0))
    after = curves_co(arm)
    for key in before:
        if key[0].split('"')[1] in bones_of("arm_r"):
            np.testing.assert_array_equal(after[key], before[key])


def test_blender_interpolation_of_the_kept_keys_only(arm):
    """Keys inside a gap that the fill replaces do not shape the 0 % part: Blender's
    interpolation is of the keys kept (here 1 and 61 of 1, 31, 61)."""
    cbag = channelbag(arm)
    ref = arm.animation_data.action.copy()  # the reference: Blender's own remove() of key 31
    fill.fill_action(arm, model=SlerpModel(), keyframes="MARKERS", markers=[1, 61],
                     strength={"arm_l": 0.0})
    co = curves_co(arm)['pose.bones["Hand_L"].rotation_euler', 0]
    assert 31 in co[:, 0]  # dense keys, none of them the old key at 31
    arm.animation_data.action = ref
    fc = channelbag(arm).fcurves.find('pose.bones["Hand_L"].rotation_euler', index=0)
    fc.keyframe_points.remove(fc.keyframe_points[1])
    fc.update()
    for f in range(2, 61):
        assert co[f - 1, 1] == pytest.approx(fc.evaluate(f), abs=1e-6)


@pytest.mark.parametrize("text, message", [
    ("legs=100,arms=50", None), ("hands=5", "unknown part 'hands'"), ("legs=x", "give a percentage"),
    ("legs=150", "0 to 100"),
])
def test_parse(text, message):
    if message is None:
        assert strength.parse(text) == {"leg_l": 1.0, "leg_r": 1.0, "arm_l": 0.5, "arm_r": 0.5}
        return
    with pytest.raises(FillError, match=message):
        strength.parse(text)


def test_batch_strength_zero_is_blenders_default(path, tmp_path, capsys):
    from sar_addon import batch
    from sar_addon.core.bvh import read_bvh
    outs = {}
    for name, extra in (("zero", ["--method", "slerp", "--strength", "all=0"]),
                        ("bezier", ["--method", "bezier"]), ("slerp", ["--method", "slerp"]),
                        ("arms", ["--method", "slerp", "--strength", "legs=100,arms=0"])):
        outs[name] = tmp_path / f"{name}.bvh"
        assert batch.main([str(path), "--key-every", "30", *extra, "--output", str(outs[name])]) == 0
    got = {k: read_bvh(v) for k, v in outs.items()}
    np.testing.assert_allclose(got["zero"].values, got["bezier"].values, atol=2e-4)
    assert np.abs(got["slerp"].values - got["bezier"].values).max() > 0.1
    arms = [got["arms"].names.index(j) for j in bones_of("arm_l", "arm_r")]
    legs = [got["arms"].names.index(j) for j in bones_of("leg_l", "leg_r")]
    angle = lambda a, b, j: rot.quat_angle(got[a].rotations[:, j], got[b].rotations[:, j]).max()
    assert angle("arms", "bezier", arms) < 1e-5 and angle("arms", "slerp", legs) < 1e-5
    assert batch.main([str(path), "--strength", "feet=3", "--output", str(tmp_path / "x.bvh")]) == 1
    assert "unknown part 'feet'" in capsys.readouterr().err and not (tmp_path / "x.bvh").exists()
