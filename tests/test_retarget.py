import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from model.tools.canonical import OFFSETS
from sar_addon.core import mapping, retarget, rotations as rot

NAMES, PARENTS = mapping.CANONICAL, mapping.CANONICAL_PARENTS


def rest_heads(offsets):
    p = np.zeros((len(PARENTS), 3))
    for j, par in enumerate(PARENTS):
        if par >= 0:
            p[j] = p[par] + offsets[j]
    return p


def random_rotation(rng):
    return rot.quat_to_matrix(rot.normalize(rng.normal(size=4)))


@pytest.mark.parametrize("seed", range(5))
def test_swing_is_the_smallest_turn(seed):
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(2, 3))
    R = retarget.swing(a, b)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R @ (a / np.linalg.norm(a)), b / np.linalg.norm(b), atol=1e-12)
    angle = np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))
    assert abs(rot.quat_angle(rot.matrix_to_quat(R), rot.quat_identity()) - angle) < 1e-9
    np.testing.assert_allclose(R @ np.cross(a, b), np.cross(a, b), atol=1e-12)  # about a x b


def test_swing_of_opposite_directions_is_a_half_turn():
    R = retarget.swing(np.array([0, 0, 1.0]), np.array([0, 0, -2.0]))
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_mapped_children_step_over_unmapped_joints():
    mapped = np.ones(len(NAMES), dtype=bool)
    mapped[[NAMES.index("Chest"), NAMES.index("Shoulder_L")]] = False
    kids = retarget.mapped_children(PARENTS, mapped)
    spine = NAMES.index("Spine")
    got = {NAMES[k]: [NAMES[i] for i in path] for k, path in kids[spine]}
    assert got == {"Neck": ["Chest", "Neck"], "UpperArm_L": ["Chest", "Shoulder_L", "UpperArm_L"],
                   "Shoulder_R": ["Chest", "Shoulder_R"]}
    assert retarget.mapped_parent(PARENTS, mapped, NAMES.index("UpperArm_L")) == spine


def test_canonical_rest_aligns_to_identity():
    A = retarget.alignments(NAMES, PARENTS, OFFSETS, np.ones(len(NAMES), bool), rest_heads(OFFSETS) * 3.0)
    np.testing.assert_allclose(A, np.broadcast_to(np.eye(3), A.shape), atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_a_turned_rig_aligns_to_the_turn(seed):
    """A rig that is the canonical skeleton turned by R (and scaled) is aligned by R at every joint,
    even with joints left unmapped."""
    rng = np.random.default_rng(seed)
    R = random_rotation(rng)
    mapped = np.ones(len(NAMES), bool)
    mapped[[NAMES.index("joint_Root"), NAMES.index("Shoulder_R"), NAMES.index("Toes_L")]] = False
    A = retarget.alignments(NAMES, PARENTS, OFFSETS, mapped, 0.5 * rest_heads(OFFSETS) @ R.T)
    for j in np.flatnonzero(mapped):
        np.testing.assert_allclose(A[j], R, atol=1e-9, err_msg=NAMES[j])


def test_a_lowered_arm_is_swung_down_and_its_hand_follows():
    """Lower the left forearm's end (an A-pose): the upper arm's alignment turns the canonical arm
    onto the rig's, the forearm and hand inherit that turn, and nothing else changes."""
    heads = rest_heads(OFFSETS)
    ua, la, hand = (NAMES.index(n) for n in ("UpperArm_L", "LowerArm_L", "Hand_L"))
    arm = heads[la] - heads[ua]
    turn = retarget.swing(arm, arm + np.array([0, -0.5 * np.linalg.norm(arm), 0]))
    moved = heads.copy()
    moved[la] = heads[ua] + turn @ arm
    moved[hand] = moved[la] + turn @ (heads[hand] - heads[la])
    A = retarget.alignments(NAMES, PARENTS, OFFSETS, np.ones(len(NAMES), bool), moved)
    np.testing.assert_allclose(A[ua], turn, atol=1e-12)
    np.testing.assert_allclose(A[la], turn, atol=1e-12)
    np.testing.assert_allclose(A[hand], turn, atol=1e-12)
    others = [j for j in range(len(NAMES)) if j not in (ua, la, hand)]
    np.testing.assert_allclose(A[others], np.broadcast_to(np.eye(3), (len(others), 3, 3)), atol=1e-12)


def test_global_rotations_compose_along_the_tree():
    rng = np.random.default_rng(0)
    local = np.stack([random_rotation(rng) for _ in NAMES])
    G = retarget.global_rotations(local, PARENTS)
    hand = NAMES.index("Hand_R")
    chain, j = [], hand
    while j >= 0:
        chain.append(j)
        j = PARENTS[j]
    want = np.eye(3)
    for j in reversed(chain):
        want = want @ local[j]
    np.testing.assert_allclose(G[hand], want, atol=1e-12)


def assert_rotations(A):
    assert np.isfinite(A).all()
    np.testing.assert_allclose(A @ np.swapaxes(A, -1, -2), np.broadcast_to(np.eye(3), A.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(A), 1.0, atol=1e-9)


def unit(v):
    return v / np.linalg.norm(v)


def collapse(heads, joint):
    """Move `joint` onto its parent's head and its subtree with it: a zero-length parent bone."""
    out = heads.copy()
    j = NAMES.index(joint)
    shift = heads[PARENTS[j]] - heads[j]
    below = [k for k in range(len(NAMES)) if k == j or j in ancestors(k)]
    out[below] += shift
    return out


def ancestors(k):
    out = []
    while PARENTS[k] >= 0:
        k = PARENTS[k]
        out.append(k)
    return out


def test_zero_length_spine_lends_the_chests_direction():
    """The CMU hips: the spine starts on the hips' head, so the hips' central direction is taken
    from the chest; a turned rig is still aligned by its turn."""
    R = random_rotation(np.random.default_rng(3))
    heads = collapse(rest_heads(OFFSETS), "Spine") @ R.T
    A = retarget.alignments(NAMES, PARENTS, OFFSETS, np.ones(len(NAMES), bool), heads)
    assert_rotations(A)
    hips, chest = NAMES.index("Hips"), NAMES.index("Chest")
    c = rest_heads(OFFSETS)
    np.testing.assert_allclose(unit(A[hips] @ (c[chest] - c[hips])), unit(heads[chest] - heads[hips]),
                               atol=1e-9)
    np.testing.assert_allclose(A[chest], R, atol=1e-9)  # above the hips nothing changed


def test_collars_on_one_spot_and_hips_children_in_a_line():
    """CMU's collars start at one point, so left minus right is zero; a rig whose legs and spine
    start on one line through the hips gives one direction only. Neither gives NaN, and the one
    direction there is, is matched."""
    heads = collapse(collapse(rest_heads(OFFSETS), "Shoulder_L"), "Shoulder_R")
    hips, spine, legs = NAMES.index("Hips"), NAMES.index("Spine"), [NAMES.index("UpperLeg_L"), NAMES.index("UpperLeg_R")]
    lateral = heads[legs[0]] - heads[legs[1]]
    heads[spine] = heads[hips] + 0.1 * lateral  # spine, hips and both hip joints on one line
    heads[legs] = heads[hips] + np.array([0.5, -0.5])[:, None] * lateral
    A = retarget.alignments(NAMES, PARENTS, OFFSETS, np.ones(len(NAMES), bool), heads)
    assert_rotations(A)
    c = rest_heads(OFFSETS)
    got = A[hips] @ (c[spine] - c[hips])
    want = heads[spine] - heads[hips]
    assert got @ want / np.linalg.norm(got) / np.linalg.norm(want) > 1 - 1e-9
    chest, neck = NAMES.index("Chest"), NAMES.index("Neck")
    got = A[chest] @ (c[neck] - c[chest])
    want = heads[neck] - heads[chest]
    assert got @ want / np.linalg.norm(got) / np.linalg.norm(want) > 1 - 1e-9


def test_hips_with_every_child_on_their_head_are_refused():
    heads = np.zeros((len(NAMES), 3))
    with pytest.raises(ValueError, match=r"joint Hips: every mapped child \(Spine, UpperLeg_L, "
                                         r"UpperLeg_R\) sits on its head"):
        retarget.alignments(NAMES, PARENTS, OFFSETS, np.ones(len(NAMES), bool), heads)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sets(st.sampled_from(NAMES[2:]), max_size=8),
       st.floats(1e-3, 1e3), st.sets(st.sampled_from(NAMES[2:]), max_size=5))
def test_degenerate_rigs_never_give_nan(seed, collapsed, scale, unmapped):
    """Any turned, scaled rig with bones collapsed to zero length and joints left unmapped gets
    proper rotations, and every joint with one child direction turns it onto the rig's."""
    R = random_rotation(np.random.default_rng(seed))
    heads = rest_heads(OFFSETS)
    for name in sorted(collapsed, key=NAMES.index):
        heads = collapse(heads, name)
    heads = scale * heads @ R.T
    mapped = np.ones(len(NAMES), bool)
    mapped[[NAMES.index(n) for n in unmapped]] = False
    A = retarget.alignments(NAMES, PARENTS, OFFSETS, mapped, heads)
    assert_rotations(A)
    c = rest_heads(OFFSETS)
    for j, kids in retarget.mapped_children(PARENTS, mapped).items():
        if len(kids) == 1 and PARENTS[j] >= 0:
            k = kids[0][0]
            want = heads[k] - heads[j]
            if np.linalg.norm(want) > 1e-6 * scale:
                got = A[j] @ (c[k] - c[j])
                assert got @ want / np.linalg.norm(got) / np.linalg.norm(want) > 1 - 1e-9, NAMES[j]


def standing_heads(R=np.eye(3)):
    """Joint positions of the canonical skeleton in retarget.STANDING, turned by R."""
    G = retarget.global_rotations(rot.quat_to_matrix(retarget.STANDING), PARENTS)
    p = np.zeros((len(NAMES), 3))
    for j, par in enumerate(PARENTS):
        if par >= 0:
            p[j] = p[par] + G[par] @ OFFSETS[j]
    return p @ R.T, G


@pytest.mark.parametrize("seed", range(3))
def test_a_rig_resting_in_the_standing_pose_aligns_to_it(seed):
    """A rig whose rest is the standing pose (turned) gets that pose's world rotations: at its
    rest the model sees exactly STANDING, twists included, though no bone points along its rest."""
    R = random_rotation(np.random.default_rng(seed))
    heads, G = standing_heads(R)
    A = retarget.alignments(NAMES, PARENTS, OFFSETS, np.ones(len(NAMES), bool), heads)
    np.testing.assert_allclose(A[1:], R @ G[1:], atol=1e-9)
    local = np.einsum("jki,jkl->jil", A[list(PARENTS[2:])], A[2:])  # A_parent^T A_j below the hips
    np.testing.assert_allclose(local, rot.quat_to_matrix(retarget.STANDING[2:]), atol=1e-9)


def test_standing_pose_is_a_plausible_body():
    """STANDING has the spine up, the legs down and the toes forward in the data's axes (Y up,
    facing +Z), so rigs in a T- or A-pose are small turns away from it."""
    p, _ = standing_heads()
    i = NAMES.index
    up = lambda a, b: (p[i(b)] - p[i(a)])[1] / np.linalg.norm(p[i(b)] - p[i(a)])
    assert up("Hips", "Neck") > 0.95 and up("UpperLeg_L", "Foot_L") < -0.95 and up("UpperLeg_R", "Foot_R") < -0.95
    for s, x in (("L", 1), ("R", -1)):
        assert x * (p[i(f"UpperLeg_{s}")] - p[i("Hips")])[0] > 0  # left is +X
        assert (p[i(f"Toes_{s}")] - p[i(f"Foot_{s}")])[2] > 0  # toes forward
        assert up(f"UpperArm_{s}", f"Hand_{s}") < -0.5  # arms down
