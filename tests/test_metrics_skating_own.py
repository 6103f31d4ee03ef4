"""foot_skating_own: one rule for any motion; a foot sliding while down counts, a foot at another
phase of the step does not."""
import numpy as np
import pytest

from model.eval import metrics as M


def walk(n=60, phase=0.0, slide=0.0):
    """One toe stepping at 1 Hz: down (y = 0) half the cycle, up to 10 cm in the other; it moves
    1.2 m/s while up and `slide` m/s while down."""
    t = np.arange(n) / 30.0
    cycle = (t + phase) % 1.0
    y = np.where(cycle >= 0.5, 0.1 * np.sin(np.pi * (cycle - 0.5) / 0.5), 0.0)
    vx = np.where(y > 1e-9, 1.2, slide)
    x = np.cumsum(vx) / 30.0
    return np.stack([x, y, 0 * x], -1)[None, :, None]  # (1, N, 1, 3)


def known(n=60):
    k = np.zeros((1, n), dtype=bool)
    k[0, [0, n - 1]] = True
    return k


def test_planted_foot_scores_zero_and_a_slide_its_speed():
    assert M.foot_skating_own(walk(), known(), [0]) < 0.05  # only the lift-off frames weigh in
    sliding = M.foot_skating_own(walk(slide=0.3), known(), [0])
    assert sliding == pytest.approx(0.3, abs=0.06)


def test_another_phase_is_no_skating():
    """The same step half a cycle later: against the capture's own contacts (foot_skating) it
    looks like a skate; on its own contacts it is as planted as the capture."""
    gt, other = walk(), walk(phase=0.5)
    pos_gt, pos = np.concatenate([gt, gt], 2), np.concatenate([other, other], 2)
    assert M.foot_skating(pos, pos_gt, known(), [0]).pred > 0.5
    assert M.foot_skating_own(other, known(), [0]) == pytest.approx(
        M.foot_skating_own(gt, known(), [0]), abs=0.05)


def test_weight_and_padding():
    pos = walk(slide=0.3)
    pad = np.concatenate([pos, np.full((1, 10, 1, 3), np.nan)], axis=1)
    k = np.concatenate([known(), np.ones((1, 10), bool)], axis=1)
    assert M.foot_skating_own(pad, k, [0]) == pytest.approx(M.foot_skating_own(pos, known(), [0]))
    higher = pos + np.array([0.0, 0.3, 0.0])  # judged by its own floor, wherever that is
    assert M.foot_skating_own(higher, known(), [0]) == pytest.approx(M.foot_skating_own(pos, known(), [0]))
    up = walk() + np.array([0.0, 0.3, 0.0]) * (np.arange(60) >= 1)[None, :, None, None]
    assert np.isnan(M.foot_skating_own(up, known(), [0]))  # never down on a generated frame
    with pytest.raises(ValueError, match="at least one foot"):
        M.foot_skating_own(pos, known(), [])
