"""Step precision and floating toes, against the capture's floor: hand-computed references."""
import numpy as np
import pytest

from model.eval import metrics as M
from test_metrics_floor import N, bumps, toes

FLOOR = [0.04]


def ends():
    known = np.zeros((1, N), dtype=bool)
    known[0, [0, N - 1]] = True
    return known


def test_a_fill_that_invents_lifts_pays_in_precision_not_in_recall():
    gt = toes(bumps([8, 20, 31]))
    fill = toes(bumps([8, 14, 20, 26, 31]))  # the capture's three steps and two of its own
    assert M.step_share(fill, gt, ends(), [0], FLOOR) == (1.0, 3, 3)
    p = M.step_precision(fill, gt, ends(), [0], FLOOR)
    assert (p.matched, p.count) == (3, 5) and p.share == pytest.approx(0.6)
    assert M.step_precision(gt, gt, ends(), [0], FLOOR) == (1.0, 3, 3)


def test_precision_matches_within_the_window_and_skips_the_keys():
    gt = toes(bumps([8, 20, 31]))
    late = M.step_precision(toes(bumps([12, 25, 31])), gt, ends(), [0], FLOOR)
    assert (late.matched, late.count) == (2, 3)  # 4 frames late is a step, 5 is not
    glide = M.step_precision(toes(np.full(N, 0.04)), gt, ends(), [0], FLOOR)
    assert glide.count == 0 and np.isnan(glide.share)  # no lift: recall says it glides
    known = ends()
    known[0, 14] = True  # a lift whose top is a key is the animator's: neither side counts it
    gt = toes(bumps([8, 14, 20, 31]))
    fill = toes(bumps([8, 14, 20, 26, 31]))
    assert M.step_share(fill, gt, known, [0], FLOOR) == (1.0, 3, 3)
    assert M.step_precision(fill, gt, known, [0], FLOOR) == (0.75, 3, 4)


def test_a_toe_hovering_where_the_capture_stands_floats():
    gt = toes(np.full(N, 0.04))  # the capture stands on the floor throughout
    y = np.full(N, 0.04)
    y[10:20] = 0.04 + 0.03  # the fill holds it 3 cm up for 10 frames
    f = M.floating_toes(toes(y), gt, ends(), [0], FLOOR)
    assert f.count == N - 2 and f.share == pytest.approx(10 / 38)
    assert f.height == pytest.approx(10 * 0.03 / 38)
    y[10:20] = 0.04 + 0.02  # 2 cm: still down by the 2.5 cm rule, but it shows in the height
    f = M.floating_toes(toes(y), gt, ends(), [0], FLOOR)
    assert f.share == 0.0 and f.height == pytest.approx(10 * 0.02 / 38)
    y[10:20] = 0.0  # below the floor is not floating: it counts 0 (below_floor's fault)
    assert M.floating_toes(toes(y), gt, ends(), [0], FLOOR) == (0.0, 0.0, 38)
    assert M.floating_toes(gt, gt, ends(), [0], FLOOR) == (0.0, 0.0, 38)


def test_floating_is_counted_only_where_the_capture_stands_on_its_fixed_floor():
    swing = bumps([20], height=0.1)  # the capture lifts its toe over frames 19-21
    y = swing.copy()
    y[19:22] = 0.2  # the fill lifts it higher there: not floating, the capture is up too
    f = M.floating_toes(toes(y), toes(swing), ends(), [0], FLOOR)
    assert f.count == N - 2 - 3 and f.share == 0.0
    raised = toes(np.full(N, 0.04 + 0.05))  # a fill whose whole body floats 5 cm
    known = ends()
    f = M.floating_toes(raised, toes(np.full(N, 0.04)), known, [0], FLOOR)
    assert f.share == 1.0 and f.height == pytest.approx(0.05)  # the floor is the capture's keys'
    none = M.floating_toes(raised, toes(np.full(N, 0.2)), known, [0], FLOOR)
    assert none.count == 0 and np.isnan(none.share)  # the capture never stands
