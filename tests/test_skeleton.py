import zipfile

import numpy as np
import pytest

from sar_addon.core import rotations as rot
from sar_addon.core.bvh import parse_bvh
from sar_addon.core.skeleton import Skeleton, forward_kinematics, mirror


def _chain():
    return Skeleton(names=("a", "b", "c"), parents=np.array([-1, 0, 1]),
                    offsets=np.array([[9.0, 9, 9], [1, 0, 0], [0, 1, 0]]), root=0)


def test_fk_three_joint_chain_by_hand():
    h = np.sqrt(0.5)
    quats = np.array([[h, 0, 0, h], [h, h, 0, 0], [1, 0, 0, 0]])  # Rz(90), Rx(90), identity
    root = np.array([1.0, 2, 3])
    g, p = forward_kinematics(np.broadcast_to(quats, (2, 5, 3, 4)), root, _chain())
    assert g.shape == (2, 5, 3, 4) and p.shape == (2, 5, 3, 3)
    # b = root + Rz90 (1,0,0); c = b + Rz90 Rx90 (0,1,0) = b + Rz90 (0,0,1)
    np.testing.assert_allclose(p[1, 4], [[1, 2, 3], [1, 3, 3], [1, 3, 4]], atol=1e-12)
    np.testing.assert_allclose(rot.quat_to_matrix(g[0, 0, 2]),
                               rot.euler_to_matrix(np.radians([90, 90, 0]), "ZXY"), atol=1e-12)


def test_parents_must_come_first():
    with pytest.raises(ValueError, match="comes before its parent"):
        Skeleton(names=("a", "b"), parents=np.array([1, -1]), offsets=np.zeros((2, 3)), root=1)


def test_mirror_pairs_by_name():
    names = ("Hips", "Spine", "LeftArm", "RightArm", "hand.L", "hand.R", "lShoulder",
             "rShoulder", "Foot_L", "Foot_R", "L_Toe", "R_Toe", "Radius")
    s = Skeleton(names=names, parents=np.array([-1] + [0] * 12), offsets=np.zeros((13, 3)), root=0)
    assert s.mirror_pairs.tolist() == [0, 1, 3, 2, 5, 4, 7, 6, 9, 8, 11, 10, 12]


def _symmetric(right_frames_flipped):
    """Hips with a spine and two legs; the right leg's frame is either the mirrored left one
    (bone axis -y on both) or Bandai-like with its bone axis flipped."""
    foot_r = [0, 0.5, 0] if right_frames_flipped else [0, -0.5, 0]
    return Skeleton(
        names=("Hips", "Spine", "Leg_L", "Foot_L", "Leg_R", "Foot_R"),
        parents=np.array([-1, 0, 0, 2, 0, 4]),
        offsets=np.array([[0, 1, 0], [0, 0.3, 0.02], [0.1, 0, 0], [0, -0.5, 0],
                          [-0.1, 0, 0], foot_r]), root=0)


@pytest.mark.parametrize("flipped", [False, True])
def test_mirror_reflects_world_positions_and_is_an_involution(flipped):
    s = _symmetric(flipped)
    assert s.body.tolist() == [0, 1, 2, 3, 4, 5]
    assert s.lateral_axis == (1 if flipped else 0)  # the flipped feet outvote the legs
    rng = np.random.default_rng(1)
    quats = rot.normalize(rng.normal(size=(7, 6, 4)))
    root = rng.normal(size=(7, 3))
    mq, mr = mirror(quats, root, s, axis=0)
    _, p = forward_kinematics(quats, root, s)
    _, mp = forward_kinematics(mq, mr, s)
    reflect = np.array([-1.0, 1, 1])
    np.testing.assert_allclose(mp, (p * reflect)[:, s.mirror_pairs], atol=1e-12)
    qq, rr = mirror(mq, mr, s, axis=0)
    assert np.array_equal(qq, quats) and np.array_equal(rr, root)


def test_mirror_refuses_an_asymmetric_skeleton():
    s = _symmetric(False)
    offsets = s.offsets.copy()
    offsets[5] = [0, -0.6, 0]
    lopsided = Skeleton(names=s.names, parents=s.parents, offsets=offsets, root=0)
    with pytest.raises(ValueError, match="not left/right symmetric.*'Leg_L'.*0.1000 m"):
        mirror(rot.quat_identity((6,)), np.zeros(3), lopsided)


@pytest.fixture(scope="module")
def bandai_clip(bandai_dir):
    with zipfile.ZipFile(bandai_dir / "dataset-1" / "data.zip") as z:
        name = next(n for n in z.namelist() if n.endswith(".bvh"))
        return parse_bvh(z.read(name).decode(), source=name)


def test_skeleton_from_bandai(bandai_clip):
    s = Skeleton.from_bvh(bandai_clip)
    assert len(s.names) == 22 and s.names[s.root] == "Hips"
    assert len(s.body) == 21 and 0 not in s.body
    np.testing.assert_allclose(s.offsets, bandai_clip.offsets * 0.01)
    assert 0.3 < np.linalg.norm(s.offsets[s.names.index("LowerLeg_L")]) < 0.5  # a shin, in metres
    pairs = s.mirror_pairs
    assert s.names[pairs[s.names.index("Hand_L")]] == "Hand_R"
    assert pairs[s.names.index("Head")] == s.names.index("Head")


def test_mirror_bandai_clip(bandai_clip):
    s = Skeleton.from_bvh(bandai_clip)
    quats, root = bandai_clip.rotations, bandai_clip.positions[:, s.root] * 0.01
    mq, mr = mirror(quats, root, s)
    _, p = forward_kinematics(quats, root, s)
    _, mp = forward_kinematics(mq, mr, s)
    assert s.lateral_axis == 0
    sides = np.abs(p[:, [s.names.index("Hand_L"), s.names.index("UpperLeg_L")]]
                   - p[:, [s.names.index("Hand_R"), s.names.index("UpperLeg_R")]]).mean(axis=(0, 1))
    assert np.argmax(sides) == 0  # world x really is the lateral axis
    reflect = np.array([-1.0, 1, 1])
    # Bandai's right leg offsets differ from the mirrored left ones by 0.4 mm (LowerLeg_R has
    # z = -0.04 cm), which is all the error there is
    err = np.linalg.norm(mp - (p * reflect)[:, s.mirror_pairs], axis=-1)
    assert err.max() < 1e-3
    qq, rr = mirror(mq, mr, s)
    assert np.array_equal(qq, quats) and np.array_equal(rr, root)
