"""Feet against the floor the keys stand on, and the capture's steps: hand-computed references."""
import numpy as np
import pytest

from model.eval import metrics as M

N = 40


def toes(y, x=None):
    """One window, one toe joint: positions (1, N, 1, 3) at heights y (N,), x along the floor."""
    pos = np.zeros((1, len(y), 1, 3))
    pos[0, :, 0, 1] = y
    if x is not None:
        pos[0, :, 0, 0] = x
    return pos


def keys(every=10, n=N):
    known = np.zeros((1, n), dtype=bool)
    known[0, ::every] = True
    known[0, -1] = True
    return known


def test_the_floor_is_where_the_captures_toes_stand_on_the_keys():
    pos = np.zeros((2, 21, 2, 3))
    pos[0, :, 0, 1] = np.linspace(0.04, 0.24, 21)
    pos[0, :, 1, 1] = 1.0  # the other toe is higher: the lower one counts
    pos[1, :, :, 1] = 0.0425
    pos[1, 3, 1, 1] = 0.01  # a dip between the keys is not the floor
    pos[1, 15:] = np.nan  # padding (known, as the long setting marks it) is left out
    known = np.zeros((2, 21), dtype=bool)
    known[:, [2, 10, 20]] = True
    assert M.capture_floor(pos, known, [0, 1]) == pytest.approx([0.06, 0.0425])


def test_a_toe_dipping_3_cm_below_the_floor_once_is_counted_as_such():
    y = np.full(N, 0.04)
    y[13] = 0.01
    known = keys()
    low = M.below_floor(toes(y), known, [0], [0.04])
    generated = (~known).sum()
    assert low.depth == pytest.approx(0.03) and low.share == pytest.approx(1 / generated)
    assert M.below_floor(toes(np.full(N, 0.04)), known, [0], [0.04]) == (0.0, 0.0)
    y[13] = 0.035  # 5 mm below: in the depth, under the 1 cm margin of the share
    assert M.below_floor(toes(y), known, [0], [0.04]) == pytest.approx((0.005, 0.0))
    y[10] = -0.5  # a key is the animator's: never counted
    assert M.below_floor(toes(y), known, [0], [0.04]).depth == pytest.approx(0.005)


def test_a_sliding_toes_skating_is_its_speed_whatever_dips_elsewhere():
    x = 0.5 / M.FPS * np.arange(N)  # 0.5 m/s along the floor
    y = np.full(N, 0.04)
    known = keys()
    assert M.floor_skating(toes(y, x), known, [0], [0.04]) == pytest.approx(0.5)
    assert M.floor_skating(toes(y, np.zeros(N)), known, [0], [0.04]) == 0.0  # planted
    y[25] = 0.01  # one 3 cm dip: the contacts at the floor still count, in full
    assert M.floor_skating(toes(y, x), known, [0], [0.04]) == pytest.approx(0.5)
    assert np.isnan(M.foot_skating_own(toes(y, x), known, [0]))  # its own floor: no contact left
    up = np.full(N, 0.04 + 0.03)  # 3 cm up: in the air
    assert np.isnan(M.floor_skating(toes(up, x), known, [0], [0.04]))
    up[20:23] = 0.05  # down for frames 20-22: steps 20->21 and 21->22
    assert M.floor_skating(toes(up, x), known, [0], [0.04]) == pytest.approx(0.5)


def test_the_own_floor_rule_loses_the_contacts_a_dip_lifts_out():
    """What foot_skating_own missed: a fill sliding at the floor but for one 3 cm dip."""
    x = 0.5 / M.FPS * np.arange(N)
    y = np.full(N, 0.04)
    y[25:27] = 0.01  # two frames 3 cm down
    x[26:] = x[25]  # it slides until the dip, then stands
    known = np.zeros((1, N), dtype=bool)
    known[0, [0, N - 1]] = True
    fixed = M.floor_skating(toes(y, x), known, [0], [0.04])
    assert fixed == pytest.approx(0.5 * 25 / (N - 2))  # 25 sliding steps of the 38 down
    assert M.foot_skating_own(toes(y, x), known, [0]) == 0.0  # only the dip's step, standing


def bumps(peaks, n=N, height=0.1):
    """Toe heights over a floor at 0.04 with a 3-frame lift (height / 2, height, height / 2 above
    it) at each peak."""
    y = np.full(n, 0.04)
    for p in peaks:
        y[p - 1:p + 2] = 0.04 + height * np.array([0.5, 1.0, 0.5])
    return y


def test_steps_are_matched_within_the_window_once_each():
    known = np.zeros((1, N), dtype=bool)
    known[0, [0, N - 1]] = True
    gt = toes(bumps([8, 20, 31]))
    s = M.step_share(toes(bumps([12, 24, 36])), gt, known, [0], [0.04])
    assert (s.matched, s.count) == (2, 3) and s.share == pytest.approx(2 / 3)  # 4, 4, 5 frames
    assert M.step_share(gt, gt, known, [0], [0.04]) == (1.0, 3, 3)
    flat = M.step_share(toes(np.full(N, 0.04)), gt, known, [0], [0.04])
    assert flat == (0.0, 0, 3)
    held = toes(np.full(N, 0.2))  # a toe never down lifts once: it takes no more than one step
    assert M.step_share(held, gt, known, [0], [0.04]).matched <= 1
    low = M.step_share(toes(bumps([8, 20, 31], height=0.035)), gt, known, [0], [0.04])
    assert low.matched == 3  # a 3.5 cm lift (its top frame alone above 3 cm) is a step
    tiny = M.step_share(toes(bumps([8, 20, 31], height=0.025)), gt, known, [0], [0.04])
    assert tiny.matched == 0  # 2.5 cm is not
    waver = bumps([8, 20, 31])
    waver[21:24] = 0.04 + np.array([0.029, 0.031, 0.029])  # about 3 cm after the second lift
    assert M.step_share(gt, toes(waver), known, [0], [0.04]).count == 3  # still one lift
    known[0, 20] = True  # a lift whose highest frame is a key is the animator's, not counted
    assert M.step_share(gt, gt, known, [0], [0.04]).count == 2
