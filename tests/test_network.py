"""The SAR network and fill: FDAM causality through every layer, one-pass equals step-by-step,
TorchScript parity, canonical-frame equivariance, and the interface's errors."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from model.net import graph as G
from model.eval.baselines import slerp
from model.net.export import script
from model.net.network import SARConfig
from model.net.inbetween import config_of
from model.net.rotations import aa_to_quat as t_aa_to_quat
from model.net.rotations import matrix_to_6d, quat_mul, quat_to_aa, quat_to_matrix
from model.net.build import make_model
from sar_addon.core.rotations import aa_to_quat, quat_angle
from sar_addon.core.skeleton import Skeleton, mirror

NAMES = ("Root", "Hips", "Spine", "UpperLeg_L", "LowerLeg_L", "UpperLeg_R", "LowerLeg_R")
PARENTS = np.array([-1, 0, 1, 1, 3, 1, 5])
OFFSETS = np.array([[0, 0, 0], [0, 0.9, 0], [0, 0.2, 0], [0.1, -0.05, 0], [0, -0.4, 0],
                    [-0.1, -0.05, 0], [0, -0.4, 0]], dtype=float)
CFG = SARConfig(n_joints=7, joint_dim=8, spatial_layers=1, spatial_heads=2, width=32, layers=3,
                heads=4, max_frames=64)


def random_model(seed=0):
    torch.manual_seed(seed)
    model = make_model(CFG, Skeleton(NAMES, PARENTS, OFFSETS, 1)).eval()
    torch.nn.init.normal_(model.net.decoder[2].weight, std=0.3)  # trained models are not zero
    return model


def motion(batch, n, seed=0):
    """Smooth random motion: axis-angle (B, N, J, 3), root (B, N, 3)."""
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 1, n)[None, :, None, None]
    a, b = torch.randn(2, batch, 1, 7, 3, generator=g) * 0.6
    rot = a + (b - a) * t + 0.2 * torch.sin(6 * t + a)
    rot[:, :, 0] = 0.0
    root = torch.randn(batch, 1, 3, generator=g) + torch.randn(batch, 1, 3, generator=g) * t[..., 0]
    return rot.float(), root.float()


def _quats(rot):
    return t_aa_to_quat(rot)


@pytest.mark.parametrize("kind", ["pipeline", "pairs", "binary", "ar"])
def test_no_prediction_sees_its_own_frame_or_later_frames(kind):
    """Gradients through every layer: the row predicting frame t ignores t and all frames after t
    (and, two frames a step, the frame made beside it)."""
    model = random_model()
    n = 21
    known = torch.zeros(1, n, dtype=torch.bool)
    known[0, [0, n - 1]] = True
    rot, root = motion(1, n)
    q = _quats(rot)
    qc, rc, _, _ = model.canonical(q, root, known)
    x6d = matrix_to_6d(quat_to_matrix(qc)).requires_grad_(True)
    xr = rc.clone().requires_grad_(True)
    order, deps, _ = G.build_graph(known[0].tolist(), kind, 5, None, 4)
    lag = G.lag(kind)
    mask, target = G.fdam(order, deps, lag)
    d6, dr = model.net(x6d, xr, known, target[None], 0, mask[None])
    place = {f: i for i, f in enumerate(order)}
    for i in range(2, n):  # rows that predict generated frames
        row, t = order[i - lag], order[i]
        g6, gr = torch.autograd.grad(d6[0, row].sum() + dr[0, row].sum(), [x6d, xr],
                                     retain_graph=True)
        influence = g6[0].abs().sum((-1, -2)) + gr[0].abs().sum(-1)  # (N,)
        later = [f for f in range(n) if place[f] >= i]
        if lag == 2 and i % 2 and i > 2:
            later.append(order[i - 1])  # made in the same step
        assert torch.all(influence[later] == 0), f"frame {t} sees frames at or after it"
        assert influence[order[:i]].sum() > 0


def test_perturbing_a_frame_changes_no_earlier_prediction():
    model = random_model(1)
    n = 25
    known = torch.zeros(1, n, dtype=torch.bool)
    known[0, [0, 12, n - 1]] = True
    rot, root = motion(1, n, seed=3)
    qc, rc, _, _ = model.canonical(_quats(rot), root, known)
    x6d = matrix_to_6d(quat_to_matrix(qc))
    order, deps, _ = G.build_graph(known[0].tolist(), "pipeline", 4, None, 4)
    mask, target = G.fdam(order, deps)
    base = model.net(x6d, rc, known, target[None], 0, mask[None])[0]
    for i in range(3, n):
        t = order[i]
        bumped = x6d.clone()
        bumped[0, t] += 0.5
        out = model.net(bumped, rc, known, target[None], 0, mask[None])[0]
        rows_before = [order[k - 1] for k in range(1, i + 1)]  # predictions of order[1..i]
        assert torch.equal(out[0, rows_before], base[0, rows_before])
        assert not torch.equal(out[0], base[0])


@pytest.mark.parametrize("context", [1, 6])
@pytest.mark.parametrize("kind", ["pipeline", "pairs", "binary", "ar"])
def test_one_parallel_pass_equals_step_by_step_generation(kind, context):
    """The cached one-frame-at-a-time generation (after its prefill of the known rows) equals one
    masked pass over its own result."""
    model = random_model(2)
    b, n = 3, 30
    known = torch.zeros(b, n, dtype=torch.bool)
    known[:, [0, n - 1]] = True
    known[:, :context] = True
    known[1, 10] = True
    known[2, :context + 2] = True  # windows with unequal context: the prefill is the shortest's
    rot, root = motion(b, n, seed=5)
    with torch.no_grad():
        rot6d, rc, base6d, base_root, _, _ = model.prepare(_quats(rot), root, known)
        order, mask, target = model.graphs(known, kind, 8)
        lag = G.lag(kind)
        gen6d, gen_root, _ = model.generate(rot6d, rc, base6d, base_root, known, order, mask,
                                               target, lag)
        d6, dr = model.net(gen6d, gen_root, known, target, 0, mask)
    for k in range(b):
        for i in range(lag, n):
            row, t = order[k, i - lag], order[k, i]
            if known[k, t]:
                continue
            assert torch.allclose(base6d[k, t] + d6[k, row], gen6d[k, t], atol=1e-5)
            assert torch.allclose(base_root[k, t] + dr[k, row], gen_root[k, t], atol=1e-5)
    assert not torch.allclose(gen6d, rot6d, atol=1e-3)  # the random model really generated


@pytest.mark.parametrize("partly", [False, True])
def test_generation_hands_the_smoothing_every_frames_final_encoding(partly):
    """The encoded poses `generate` returns are those the smoothing pass would compute again
    from the generated window, so reading them leaves its output as it was."""
    model = random_model(4)
    b, n = 2, 24
    known = torch.zeros(b, n, CFG.n_joints + 1, dtype=torch.bool)
    known[:, [0, 1, n - 1]] = True
    if partly:
        known[0, 9, :3] = True  # a partly known frame is generated around its known joints
    rot, root = motion(b, n, seed=6)
    with torch.no_grad():
        rot6d, rc, base6d, base_root, _, _ = model.prepare(_quats(rot), root, known)
        order, mask, target = model.graphs(known, "pipeline", 8)
        gen6d, gen_root, poses = model.generate(rot6d, rc, base6d, base_root, known, order, mask,
                                                target)
        again = model.net.encoder(gen6d, gen_root, known)
        read = model.smooth(gen6d, gen_root, base6d, base_root, known, poses)
        encoded = model.smooth(gen6d, gen_root, base6d, base_root, known)
    assert torch.allclose(poses, again, atol=1e-5)
    assert torch.allclose(read[0], encoded[0], atol=1e-5)
    assert torch.allclose(read[1], encoded[1], atol=1e-5)
    assert not torch.allclose(read[0], gen6d, atol=1e-3)  # the smoothing really changed frames


@pytest.mark.parametrize("base", ["slerp", "spline"])
def test_scripted_matches_eager_for_every_graph(base):
    model = random_model(3)
    model.base_kind = base
    scripted = script(model)
    rot, root = motion(2, 33, seed=7)
    known = torch.zeros(2, 33, dtype=torch.bool)
    known[:, [0, 32]] = True
    known[0, :5] = True
    for kind in ["pipeline", "pipeline_nosmooth", "pairs", "binary", "ar", "parallel"]:
        a, b = model.fill(rot, root, known, kind), scripted.fill(rot, root, known, kind)
        assert (a[0] - b[0]).abs().max() < 1e-5 and (a[1] - b[1]).abs().max() < 1e-5
    assert scripted.joint_names == list(NAMES) and scripted.fps == 30.0
    assert config_of(scripted) == replace(CFG, base=base)  # what a fine-tune (--init) reads back


def test_known_frames_come_back_bit_for_bit_and_untrained_model_is_slerp():
    model = make_model(CFG, Skeleton(NAMES, PARENTS, OFFSETS, 1)).eval()  # decoder starts at zero
    rot, root = motion(2, 20, seed=9)
    known = torch.zeros(2, 20, dtype=torch.bool)
    known[:, [0, 7, 19]] = True
    out_rot, out_root = model.fill(rot, root, known, "pipeline")
    assert torch.equal(out_rot[known], rot[known]) and torch.equal(out_root[known], root[known])
    ref_q, ref_root = slerp(aa_to_quat(rot.double().numpy()), root.double().numpy(), known.numpy())
    assert quat_angle(aa_to_quat(out_rot.double().numpy()), ref_q).max() < 1e-4
    assert np.abs(out_root.numpy() - ref_root).max() < 1e-5


def rotate(q, v):
    """Vectors v (..., 3) turned by unit quaternions q (..., 4)."""
    return (quat_to_matrix(q) @ v[..., None])[..., 0]


def test_fill_is_equivariant_to_where_the_character_stands_and_faces():
    model = random_model(4)
    rot, root = motion(1, 24, seed=11)
    known = torch.zeros(1, 24, dtype=torch.bool)
    known[0, [0, 23]] = True
    yaw = 1.1
    qy = torch.tensor([np.cos(yaw / 2), 0.0, np.sin(yaw / 2), 0.0], dtype=torch.float32)
    moved_q = _quats(rot).clone()
    moved_q[:, :, 1] = quat_mul(qy.expand(1, 24, 4), moved_q[:, :, 1])
    moved_root = rotate(qy.expand(1, 24, 4), root) + torch.tensor([3.0, 0.0, -2.0])
    out_rot, out_root = model.fill(rot, root, known, "pipeline")
    mv_rot, mv_root = model.fill(quat_to_aa(moved_q), moved_root, known, "pipeline")
    expect_q = _quats(out_rot)
    expect_q[:, :, 1] = quat_mul(qy.expand(1, 24, 4), expect_q[:, :, 1])
    expect_root = rotate(qy.expand(1, 24, 4), out_root) + torch.tensor([3.0, 0.0, -2.0])
    assert quat_angle(_quats(mv_rot).double().numpy(), expect_q.double().numpy()).max() < 1e-3
    assert (mv_root - expect_root).abs().max() < 1e-4


def test_fill_is_mirror_symmetric_and_mirrors_as_the_numpy_code_does():
    """The fill averages the poses' fill with their mirror image's, so a mirrored input gets
    exactly the mirrored fill, which a single pass of a trained model does not give."""
    model = random_model(7)
    sk = Skeleton(NAMES, PARENTS, OFFSETS, 1)
    rot, root = motion(2, 24, seed=12)
    q = _quats(rot)
    mq, mr = model.mirror(q, root)
    ref_q, ref_r = mirror(q.double().numpy(), root.double().numpy(), sk)
    assert quat_angle(mq.double().numpy(), ref_q).max() < 1e-4
    assert np.abs(mr.double().numpy() - ref_r).max() < 1e-6
    known = torch.zeros(2, 24, dtype=torch.bool)
    known[:, [0, 9, 23]] = True
    out_rot, out_root = model.fill(rot, root, known, "pipeline")
    m_rot, m_root = model.fill(quat_to_aa(mq), mr, known, "pipeline")
    expect_q, expect_r = model.mirror(_quats(out_rot), out_root)
    assert quat_angle(_quats(m_rot).double().numpy(), expect_q.double().numpy()).max() < 1e-3
    assert (m_root - expect_r).abs().max() < 1e-5
    with torch.no_grad():  # one pass alone is not symmetric
        one_q, _ = model.fill_quats(q, root, known, "pipeline")
        one_m, _ = model.fill_quats(mq, mr, known, "pipeline")
    assert quat_angle(model.mirror(one_q, root)[0].double().numpy(), one_m.double().numpy()).max() > 1e-2


def test_the_mirror_averages_two_halves_run_apart_give_the_fill():
    """fill_side 0 and 1, joined, are `fill` (mirrored) up to float rounding, per-joint keys and
    the scripted file included; a window longer than max_frames is refused."""
    model = random_model(5)
    scripted = script(model)
    rot, root = motion(2, 30, seed=4)
    known = torch.zeros(2, 30, 8, dtype=torch.bool)
    known[:, [0, 29]] = True
    known[1, 12, :3] = True  # part of a pose
    for m in (model, scripted):
        for kind in ("pairs", "pipeline"):
            want = m.fill(rot, root, known, kind)
            halves = [m.fill_side(rot, root, known, kind, 8, k) for k in (0, 1)]
            got = m.join_sides(rot, root, known, *halves[0], *halves[1])
            assert (got[0] - want[0]).abs().max() < 1e-5 and (got[1] - want[1]).abs().max() < 1e-5
            assert torch.equal(got[0][known[..., :-1]], rot[known[..., :-1]])
        assert (halves[0][0] - halves[1][0]).abs().max() > 1e-3  # the halves differ
    long_rot, long_root = motion(1, 70)
    long_known = torch.zeros(1, 70, dtype=torch.bool)
    long_known[0, [0, 69]] = True
    with pytest.raises(Exception, match="at most max_frames"):
        scripted.fill_side(long_rot, long_root, long_known, "pairs", 8, 0)


@pytest.mark.parametrize("bad, message", [
    (lambda r, t, k: (r[..., :2], t, k), "axis-angle"),
    (lambda r, t, k: (r, t[:, :-1], k), "root must be"),
    (lambda r, t, k: (r, t, k.logical_and(torch.arange(k.shape[1]) > 0)), "first and last"),
])
def test_fill_rejects_bad_input_with_a_clear_message(bad, message):
    model = random_model()
    rot, root = motion(1, 10)
    known = torch.zeros(1, 10, dtype=torch.bool)
    known[0, [0, 9]] = True
    with pytest.raises(Exception, match=message):
        model.fill(*bad(rot, root, known))
    with pytest.raises(Exception, match="graph must be one of"):
        model.fill(rot, root, known, "spiral")


def test_long_sequence_is_cut_at_keys_into_windows():
    model = random_model(5)
    model.max_frames = 40
    keys = [0, 30, 60, 90, 120, 149]  # 150 frames, every gap fits one window
    rot, root = motion(1, 150, seed=13)
    known = torch.zeros(1, 150, dtype=torch.bool)
    known[0, keys] = True
    out_rot, _ = model.fill(rot, root, known, "pipeline")
    assert torch.equal(out_rot[known], rot[known])
    alone, _ = model.fill(rot[:, 30:61], root[:, 30:61], known[:, 30:61], "pipeline")
    assert torch.allclose(alone, out_rot[:, 30:61], atol=1e-5)


def test_gaps_longer_than_the_window_get_a_coarse_keyframe_level():
    """Up to 4 x max_frames: a 159-frame gap with max_frames 40, scripted and eager alike."""
    model = random_model(6)
    model.max_frames = 40
    scripted = script(model)
    rot, root = motion(2, 160, seed=17)
    known = torch.zeros(2, 160, dtype=torch.bool)
    known[:, [0, 159]] = True
    known[1, 40] = True
    out_rot, out_root = model.fill(rot, root, known, "pipeline")
    assert torch.equal(out_rot[known], rot[known]) and torch.isfinite(out_rot).all()
    s_rot, s_root = scripted.fill(rot, root, known, "pipeline")
    assert (s_rot - out_rot).abs().max() < 1e-5 and (s_root - out_root).abs().max() < 1e-5
    first = model.fill(rot[:1], root[:1], known[:1], "pipeline")[0]
    assert torch.equal(first, out_rot[:1])  # sequences are filled independently


def test_only_the_smoothing_kind_reads_the_unknown_frames_it_is_given():
    """Every graph fills from the known frames alone, but "smoothing" (the key windows' pass in
    sar_addon.core.sequence) refines the frames it is given."""
    model = random_model(8)
    rot, root = motion(1, 20, seed=14)
    known = torch.zeros(1, 20, dtype=torch.bool)
    known[0, [0, 10, 19]] = True
    other = rot.clone()
    other[:, 3:7] += 0.3
    for kind, reads in (("pipeline", False), ("parallel", False), ("smoothing", True)):
        a, _ = model.fill(rot, root, known, kind)
        b, _ = model.fill(other, root, known, kind)
        assert torch.equal(a[known], rot[known]) and torch.equal(b[known], other[known])
        assert ((a - b).abs().max() > 1e-3) == reads, kind


def test_torch_slerp_is_the_numpy_reference_ties_included():
    from model.net.rotations import quat_slerp as t_slerp
    from sar_addon.core.rotations import quat_slerp
    rng = np.random.default_rng(7)
    a, b = rng.normal(size=(2, 200, 4))
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    t = rng.random(200)
    tie_a = np.array([[0.0, 0, 0, 1]] * 2)  # half turns about z and y: a tie, either sign of b
    tie_b = np.array([[0.0, 0, 1, 0], [0.0, 0, -1, 0]])
    a, b, t = np.concatenate([a, tie_a]), np.concatenate([b, tie_b]), np.r_[t, 0.5, 0.5]
    got = t_slerp(*(torch.from_numpy(x) for x in (a, b, t))).numpy()
    np.testing.assert_allclose(got, quat_slerp(a, b, t), atol=1e-12)
    np.testing.assert_allclose(got[-1], got[-2], atol=1e-12)  # b's sign does not matter


def _bases(rot, root, known):
    """(SLERP, spline) bases of one motion: quaternions (B, N, J, 4) and root (B, N, 3)."""
    sk = Skeleton(NAMES, PARENTS, OFFSETS, 1)
    return [make_model(replace(CFG, base=b), sk).base(_quats(rot), root, known)
            for b in ("slerp", "spline")]


def test_spline_base_goes_through_the_keys_without_corners_or_overshoot():
    n = 61
    t = torch.arange(n, dtype=torch.float32)
    angle = 0.8 * torch.sin(t / 6.0)  # one axis per joint: the angle is a channel to check
    axis = torch.nn.functional.normalize(torch.randn(7, 3, generator=torch.Generator().manual_seed(2)), dim=-1)
    rot = (angle[:, None, None] * axis)[None]  # (1, N, J, 3)
    root = torch.stack([0.002 * t * t, 0.9 + 0.05 * torch.sin(t / 4.0), 0.03 * t], -1)[None]
    known = torch.zeros(1, n, dtype=torch.bool)
    keys = [0, 9, 17, 30, 41, 52, 60]  # uneven gaps, with the sine's extremes between keys
    known[0, keys] = True
    (sq, sr), (cq, cr) = _bases(rot, root, known)
    assert torch.equal(cq[known], _quats(rot)[known]) and torch.equal(cr[known], root[known])
    got = (quat_to_aa(cq) * axis).sum(-1)[0]  # (N, J): the spline's angle about each axis
    assert (quat_to_aa(cq) - got[None, ..., None] * axis).abs().max() < 1e-5  # stays on the axis
    for a, b in zip(keys, keys[1:]):  # a clamped cubic: within its keys' range in every gap
        lo, hi = torch.minimum(angle[a], angle[b]), torch.maximum(angle[a], angle[b])
        assert ((got[a:b + 1] >= lo - 1e-5) & (got[a:b + 1] <= hi + 1e-5)).all(), (a, b)
    # a parabola's slopes are the quadratic's own: the forward (monotone) root comes back exactly
    # on the inner gaps, which have a key on either side
    assert (cr[0, 9:53, 0] - root[0, 9:53, 0]).abs().max() < 1e-4
    assert (cr[0, 9:53, 2] - root[0, 9:53, 2]).abs().max() < 1e-5
    # no corner at the inner keys: the one-frame change of velocity there is a fraction of SLERP's
    def corner(x):
        return torch.stack([(x[k + 1] - 2 * x[k] + x[k - 1]).abs().max() for k in keys[1:-1]])
    assert (corner(cr[0]) < 0.2 * corner(sr[0])).all()
    assert (corner(got) < 0.3 * corner((quat_to_aa(sq) * axis).sum(-1)[0])).all()
    # with no key beyond a gap's ends it is the SLERP, as in the two-key validation windows
    two = torch.zeros(1, n, dtype=torch.bool)
    two[0, [0, n - 1]] = True
    (sq, sr), (cq, cr) = _bases(rot, root, two)
    assert (sq - cq).abs().max() < 1e-5 and (sr - cr).abs().max() < 1e-5


def test_an_untrained_model_is_its_base():
    model = make_model(replace(CFG, base="spline"), Skeleton(NAMES, PARENTS, OFFSETS, 1)).eval()
    rot, root = motion(1, 40, seed=5)
    known = torch.zeros(1, 40, dtype=torch.bool)
    known[0, [0, 1, 2, 13, 26, 39]] = True
    out_rot, out_root = model.fill(rot, root, known, "pipeline")
    _, (bq, br) = _bases(rot, root, known)
    assert quat_angle(aa_to_quat(out_rot.double().numpy()), bq.double().numpy()).max() < 1e-3
    assert (out_root - br).abs().max() < 1e-5
    with pytest.raises(ValueError, match="base must be slerp or spline"):
        make_model(replace(CFG, base="bezier"), Skeleton(NAMES, PARENTS, OFFSETS, 1))


def test_a_variation_code_moves_the_generated_frames_alone_and_zero_is_the_one_fill():
    """z = 0 (and no z) is the one fill bit for bit; another z moves the generated frames and
    keeps the known ones; the scripted file fills each z as the eager model does; a model
    without a latent refuses a z, in one line."""
    torch.manual_seed(3)
    model = make_model(replace(CFG, latent=4), Skeleton(NAMES, PARENTS, OFFSETS, 1)).eval()
    torch.nn.init.normal_(model.net.decoder[2].weight, std=0.3)
    rot, root = motion(2, 25)
    known = torch.zeros(2, 25, dtype=torch.bool)
    known[:, [0, 12, 24]] = True
    one = model.fill(rot, root, known, "pairs")
    zero = model.fill(rot, root, known, "pairs", z=torch.zeros(2, 4))
    assert all(torch.equal(a, b) for a, b in zip(one, zero))
    z = torch.randn(2, 4, generator=torch.Generator().manual_seed(1))
    other = model.fill(rot, root, known, "pairs", z=z)
    moved = (other[0] - one[0]).abs().amax((-1, -2))  # (B, N)
    assert (moved[:, ~known[0]] > 1e-4).all() and torch.equal(other[0][known], rot[known])
    scripted = script(model)
    for code in (None, z):
        a, b = model.fill(rot, root, known, "pairs", z=code), scripted.fill(rot, root, known, "pairs", 8, True, code)
        assert (a[0] - b[0]).abs().max() < 1e-5
    assert scripted.latent == 4 and config_of(scripted).latent == 4
    with pytest.raises(ValueError, match=r"z must be \(B, 4\)"):
        model.fill(rot, root, known, "pairs", z=torch.zeros(2, 3))
    with pytest.raises(ValueError, match="this model has none"):
        random_model().fill(rot, root, known, "pairs", z=torch.zeros(2, 4))
