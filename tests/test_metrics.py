import math

import numpy as np
import pytest

from model.eval import metrics as M
from sar_addon.core.rotations import aa_to_quat, quat_identity


def rot(axis, angle):
    return aa_to_quat(np.asarray(axis, dtype=float) * angle)


KNOWN3 = np.array([[True, False, False]])


# ---- MPJAE / MPJPE -----------------------------------------------------------------------

def angle_case():
    gt = quat_identity((1, 3, 2))
    pred = gt.copy()
    pred[0, 0, 0] = rot([1, 0, 0], 1.0)  # known frame: must not count
    pred[0, 1, 0] = rot([0, 0, 1], 0.2)
    pred[0, 2, 1] = rot([1, 0, 0], 0.6)
    return pred, gt


def test_mpjae_hand_case():
    pred, gt = angle_case()
    assert M.mpjae(pred, gt, KNOWN3) == pytest.approx((0.2 + 0 + 0 + 0.6) / 4)  # 0.2 rad
    assert M.mpjae(pred, gt, KNOWN3, joints=[1]) == pytest.approx(0.3)
    assert M.mpjae(gt, gt, KNOWN3) == 0.0
    assert M.mpjae(-pred, gt, KNOWN3) == pytest.approx(0.2)  # q and -q are one rotation


def test_mpjae_ignores_known_frames():
    pred, gt = angle_case()
    other = pred.copy()
    other[0, 0] = rot([0, 1, 0], 2.5)
    assert M.mpjae(other, gt, KNOWN3) == M.mpjae(pred, gt, KNOWN3)


def test_mpjpe_hand_case():
    gt = np.zeros((1, 3, 2, 3))
    pred = gt.copy()
    pred[0, 0, 0] = 5.0  # known frame
    pred[0, 1, 0] = [0.03, 0.04, 0.0]  # 5 cm
    pred[0, 2, 1] = [0.0, 0.0, 0.1]  # 10 cm
    assert M.mpjpe(pred, gt, KNOWN3) == pytest.approx(0.0375)
    assert M.mpjpe(pred, gt, KNOWN3, joints=[0]) == pytest.approx(0.025)
    assert M.mpjpe(gt, gt, KNOWN3) == 0.0
    pred[0, 0, 1] = -7.0
    assert M.mpjpe(pred, gt, KNOWN3) == pytest.approx(0.0375)


# ---- Neighbour L2 ------------------------------------------------------------------------

KNOWN4 = np.array([[True, True, False, True]])


def neighbour_gt():
    pos = np.zeros((1, 4, 2, 3))
    pos[0, :, 0, 0] = [0, 1, 3, 6]
    pos[0, :, 1, 1] = [0, 0, 0, 4]
    return pos


def test_neighbour_l2_raw_hand_case():
    # pair (0, 1) is all known and skipped; (1, 2) steps 2; (2, 3) steps |(3, 4)| = 5 (not 3 + 4)
    assert M.neighbour_l2_raw(neighbour_gt(), KNOWN4) == pytest.approx(3.5)


def test_neighbour_l2_is_pred_minus_gt():
    gt = neighbour_gt()
    pred = gt.copy()
    pred[0, 2] = gt[0, 1]  # hold: steps 0 and |(5, 4)| = sqrt(41)
    assert M.neighbour_l2(pred, gt, KNOWN4) == pytest.approx(math.sqrt(41) / 2 - 3.5)  # -0.2984
    assert M.neighbour_l2(gt, gt, KNOWN4) == 0.0


def test_neighbour_l2_ignores_known_frames():
    gt = neighbour_gt()
    pred = gt.copy()
    pred[0, 2] = gt[0, 1]
    moved = pred.copy()
    moved[0, [0, 1, 3]] += 10.0  # even the keys next to the generated frame
    assert M.neighbour_l2(moved, gt, KNOWN4) == M.neighbour_l2(pred, gt, KNOWN4)


# ---- NPSS --------------------------------------------------------------------------------

def test_npss_zero_for_identical_and_positive_otherwise():
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(3, 12, 5))
    assert M.npss(gt, gt) == 0.0
    assert M.npss(gt + rng.normal(size=gt.shape), gt) > 0.0


def test_npss_hand_case_weighting():
    # feature 0: gt [1, 0] -> Re FFT [1, 1], power [1, 1], cdf [.5, 1], total 2
    #            pred [1, 1] -> Re FFT [2, 0], power [4, 0], cdf [1, 1]; EMD = .5
    # feature 1: identical [2, 0], total power 8, EMD 0.  Weighted: (.5*2 + 0*8) / 10 = 0.1
    gt = np.array([[[1.0, 2.0], [0.0, 0.0]]])
    pred = np.array([[[1.0, 2.0], [1.0, 0.0]]])
    assert M.npss(pred, gt) == pytest.approx(0.1)


def test_npss_uses_real_part_of_fft():
    # gt [0, 1, 0]: Re FFT [1, -.5, -.5], power [1, .25, .25] -> cdf [2/3, 5/6, 1]
    # pred [1, 0, 0]: Re FFT [1, 1, 1] -> cdf [1/3, 2/3, 1]; EMD = 1/3 + 1/6 = 0.5
    # (|FFT|^2 would give both a flat spectrum and NPSS 0)
    gt = np.array([0.0, 1.0, 0.0]).reshape(1, 3, 1)
    pred = np.array([1.0, 0.0, 0.0]).reshape(1, 3, 1)
    assert M.npss(pred, gt) == pytest.approx(0.5)


def test_npss_zero_power_features_and_errors():
    gt = np.array([[[1.0, 0.0], [0.0, 0.0]]])
    pred = np.array([[[1.0, 3.0], [1.0, 0.0]]])
    assert M.npss(pred, gt) == pytest.approx(0.5)  # feature 1 has no gt power, so no weight
    with pytest.raises(ValueError, match="zero power"):
        M.npss(pred, np.zeros_like(gt))
    with pytest.raises(ValueError, match=r"\(B, T, D\)"):
        M.npss(pred[0], gt[0])


def test_generated_frames():
    x = np.arange(8).reshape(2, 4)
    known = np.array([[True, False, False, True], [False, True, True, False]])
    np.testing.assert_array_equal(M.generated_frames(x, known), [[1, 2], [4, 7]])
    with pytest.raises(ValueError, match="generated frames"):
        M.generated_frames(x, np.array([[True, False, False, True], [True, True, False, True]]))


# ---- foot skating ------------------------------------------------------------------------

KNOWN5 = np.array([[True, False, False, True, False]])


def feet_gt():
    pos = np.zeros((1, 5, 1, 3))
    pos[0, :, 0, 0] = [0.0, 0.005, 0.010, 0.5, 0.5]
    pos[0, :, 0, 1] = [1.0, 1.01, 1.0, 1.0, 1.3]  # floor at 1 m: heights are relative
    return pos


def feet_pred():
    pred = feet_gt()
    pred[0, 1, 0] = [0.02, 1.0, 0.0]
    pred[0, 2, 0] = [0.02, 1.3, 0.01]  # vertical motion is not skating
    pred[0, 4, 0] = [9.0, 1.3, 0.0]  # slow but 30 cm up in gt: not a contact
    return pred


def test_foot_skating_hand_case():
    # gt speeds (frames 1..4): .15, .15, 14.7, 0 m/s; contacts on generated frames: 1 and 2
    # pred speeds there: from the gt key at frame 0, .02 m -> .6 m/s; then .01 m -> .3 m/s
    res = M.foot_skating(feet_pred(), feet_gt(), KNOWN5, feet=[0])
    assert res.count == 2
    assert res.pred == pytest.approx(0.45)
    assert res.gt == pytest.approx(0.15)


def test_foot_skating_identical_and_known_frames():
    gt = feet_gt()
    same = M.foot_skating(gt, gt, KNOWN5, feet=[0])
    assert same.pred == same.gt == pytest.approx(0.15)
    moved = feet_pred()
    moved[0, [0, 3]] += 1.0
    assert M.foot_skating(moved, gt, KNOWN5, feet=[0]) == M.foot_skating(feet_pred(), gt, KNOWN5, feet=[0])


def test_foot_skating_no_contacts_and_thresholds():
    res = M.foot_skating(feet_pred(), feet_gt(), KNOWN5, feet=[0], speed=0.1)
    assert res.count == 0 and math.isnan(res.pred) and math.isnan(res.gt)
    assert M.foot_skating(feet_pred(), feet_gt(), KNOWN5, feet=[0], height=0.5).count == 3
    with pytest.raises(ValueError, match="foot joint"):
        M.foot_skating(feet_pred(), feet_gt(), KNOWN5, feet=[])


# ---- L2Q / L2P ---------------------------------------------------------------------------

def test_l2q_hand_case():
    gt = quat_identity((1, 2, 2))
    gt[0, 1, 0] = -rot([1, 0, 0], 1.0)  # (-cos .5, -sin .5, 0, 0): sign jump over time
    pred = quat_identity((1, 2, 2))
    pred[0, 0, 0] = [0.0, 0.0, 1.0, 0.0]  # known frame
    pred[0, 1, 1] = [0.0, 1.0, 0.0, 0.0]
    # joint 0: |(1, 0) - (cos .5, sin .5)|^2 = 2 - 2 cos .5 = 0.244835; joint 1: |(0,1) - (1,0)|^2 = 2
    expected = math.sqrt(2 - 2 * math.cos(0.5) + 2)  # 1.498277
    known = np.array([[True, False]])
    assert M.l2q(pred, gt, known) == pytest.approx(expected)
    assert M.l2q(-pred, gt, known) == pytest.approx(expected)
    assert M.l2q(gt, gt, known) == 0.0
    assert M.l2q(-gt, gt, known) == 0.0


def test_align_quats_continuity():
    gt = np.stack([rot([0, 0, 1], a) for a in (0.0, 0.5, 1.0)])[None, :, None]  # (1, 3, 1, 4)
    flipped = gt * np.array([1, -1, 1])[None, :, None, None]
    pred, fixed = M.align_quats(-flipped, flipped)
    np.testing.assert_allclose(fixed, gt)
    np.testing.assert_allclose(pred, gt)


def test_position_stats_and_l2p_hand_case():
    mean, std = M.position_stats(np.array([[[0.0, 0.0, 0.0]], [[2.0, 4.0, 0.0]]]))
    np.testing.assert_allclose(mean, [1.0, 2.0, 0.0])
    np.testing.assert_allclose(std, [1.0, 2.0, 1e-6])

    mean, std = np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.0, 0.5])
    gt = np.tile([1.0, 2.0, 3.0], (1, 3, 1, 1))  # (1, 3, 1, 3)
    pred = gt.copy()
    pred[0, 0, 0] = 100.0  # known frame
    pred[0, 1, 0] = [2.0, 2.0, 3.5]  # z-score difference (1, 0, 1)
    assert M.l2p(pred, gt, KNOWN3, mean, std) == pytest.approx(math.sqrt(2) / 2)  # 0.70711
    assert M.l2p(gt, gt, KNOWN3, mean, std) == 0.0
    with pytest.raises(ValueError, match="J\\*3 = 3"):
        M.l2p(pred, gt, KNOWN3, mean[:2], std[:2])


# ---- input checks ------------------------------------------------------------------------

def test_bad_inputs_raise_clear_errors():
    pos = np.zeros((1, 3, 2, 3))
    with pytest.raises(ValueError, match="differs from gt shape"):
        M.mpjpe(pos, pos[:, :2], KNOWN3)
    with pytest.raises(ValueError, match="known must be a bool array"):
        M.mpjpe(pos, pos, KNOWN3.astype(int))
    with pytest.raises(ValueError, match="no generated frames"):
        M.mpjpe(pos, pos, np.ones((1, 3), dtype=bool))
    with pytest.raises(ValueError, match=r"\(B, N, J, 4\)"):
        M.mpjae(pos, pos, KNOWN3)


def test_vectorised_over_many_windows():
    rng = np.random.default_rng(1)
    gt = rng.normal(size=(4000, 8, 3, 3))
    known = np.zeros((4000, 8), dtype=bool)
    known[:, [0, -1]] = True
    pred = gt + 0.01
    assert M.mpjpe(pred, gt, known) == pytest.approx(0.01 * math.sqrt(3))


# ---- smoothness ----------------------------------------------------------------------------

def _line(n, speed=0.01, j=2):
    """(1, n, j, 3) joints moving along X at `speed` m per frame: zero acceleration and jerk."""
    out = np.zeros((1, n, j, 3))
    out[..., 0] = np.arange(n)[:, None] * speed
    return out


def test_jerk_ratio_hand_case_and_known_frames():
    n = 12
    known = np.zeros((1, n), bool)
    known[0, [0, n - 1]] = True
    t = np.arange(n, dtype=np.float64)
    gt = np.zeros((1, n, 1, 3))
    gt[0, :, 0, 0] = t ** 3 / 6  # third difference is exactly 1 everywhere
    assert M.jerk_ratio(gt, gt, known) == pytest.approx(1.0)
    pred = gt.copy()
    pred[0, 5, 0, 1] += 0.5  # one pop: third differences at 2..5 see +-0.5, +-1.5 in Y
    j = np.linalg.norm(np.diff(pred, 3, axis=1), axis=-1)[0, :, 0]
    assert M.jerk_ratio(pred, gt, known) == pytest.approx(j.mean() / 1.0)
    moved = pred.copy()
    moved[0, [0, n - 1]] += 10.0  # known frames are taken from the ground truth
    assert M.jerk_ratio(moved, gt, known) == M.jerk_ratio(pred, gt, known)


def test_pop_rate_counts_frames_over_the_capture_threshold():
    n = 40
    known = np.zeros((2, n), bool)
    known[:, [0, n - 1]] = True
    rng = np.random.default_rng(0)
    gt = np.cumsum(np.cumsum(rng.normal(0, 1e-3, (2, n, 3, 3)), axis=1), axis=1)
    thr = M.pop_threshold(gt, known)
    j = M.frame_jerk(gt)
    assert np.isnan(j[:, :2]).all() and np.isnan(j[:, -1]).all()
    assert np.isclose(thr, np.percentile(j[~known & np.isfinite(j)], 99))
    assert M.pop_rate(gt, gt, known, thr) <= 0.02
    pred = gt.copy()
    pred[0, 20, 1] += 0.05  # a 5 cm one-frame jump: 20 and its neighbours jerk
    rate = M.pop_rate(pred, gt, known, thr)
    ok = ~known & np.isfinite(j)
    expected = (M.frame_jerk(pred)[ok] > thr).mean()
    assert rate == pytest.approx(expected) and rate >= 3 / ok.sum()


def test_key_hitch_sees_a_break_in_speed_at_a_key():
    n = 21
    known = np.zeros((1, n), bool)
    known[0, [0, 10, 20]] = True
    gt = _line(n)
    gt[0, :, :, 1] = 0.001 * np.arange(n)[:, None] ** 2  # constant acceleration 0.002 in Y
    assert M.key_hitch(gt, gt, known) == pytest.approx(1.0)
    pred = gt.copy()
    pred[0, 11:20, :, 0] -= 0.005 * np.arange(1, 10)[:, None]  # slower after the key at 10
    acc_pred = np.linalg.norm(pred[0, 11] - 2 * pred[0, 10] + pred[0, 9], axis=-1).mean()
    assert M.key_hitch(pred, gt, known) == pytest.approx(acc_pred / 0.002)
    assert M.key_hitch(pred, gt, known) > 2
    two = np.zeros((1, n), bool)
    two[0, [0, n - 1]] = True
    assert math.isnan(M.key_hitch(pred, gt, two))  # no interior key


def test_smoothness_metrics_skip_nan_padding():
    """Clips of unequal length are scored as one batch padded with NaN, marked known."""
    rng = np.random.default_rng(1)
    gt = np.cumsum(np.cumsum(rng.normal(0, 1e-3, (2, 30, 3, 3)), axis=1), axis=1)
    pred = gt + rng.normal(0, 1e-3, gt.shape)
    known = np.zeros((2, 30), bool)
    known[:, [0, 10, 20, 29]] = True
    short_gt, short_pred = gt.copy(), pred.copy()
    short_gt[1, 21:] = short_pred[1, 21:] = np.nan
    short = known.copy()
    short[1, 21:] = True
    assert np.isfinite(M.jerk_ratio(short_pred, short_gt, short))
    assert np.isfinite(M.key_hitch(short_pred, short_gt, short))
    # the padded clip scores as its first 21 frames alone
    alone = lambda f: f(pred[1:, :21], gt[1:, :21], known[1:, :21])
    one = lambda f: f(short_pred[1:], short_gt[1:], short[1:])
    assert one(M.jerk_ratio) == pytest.approx(alone(M.jerk_ratio))
    assert one(M.key_hitch) == pytest.approx(alone(M.key_hitch))
    assert one(M.mpjpe) == pytest.approx(alone(M.mpjpe))
