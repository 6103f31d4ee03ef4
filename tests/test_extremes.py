"""Keys at the motion's extremes: where they fall, that a training run's processes keep one
stream of draws, that a run trains on them, and the eval section that scores them."""
import json

import numpy as np
import pytest

from model.eval import report as R
from model.eval.extremes import placement
from model.train import data, tasks
from model.train import trainer as T
from model.tools.canonical import skeleton
from sar_addon.core.rotations import aa_to_quat
from test_train import TINY, clips  # noqa: F401  (the fixture)


def swinging(n, period, windows=1):
    """Windows (W, n, J, 4), (W, n, 3) of a body standing still but for both arms swinging
    back and forth, `period` frames a swing: they turn (stop) every period / 2 frames."""
    sk = skeleton()
    t = np.arange(n)
    a = np.zeros((windows, n, len(sk.names), 3))
    for arm in ("UpperArm_L", "UpperArm_R"):
        a[:, :, sk.names.index(arm), 1] = 0.8 * np.sin(2 * np.pi * t / period)
    r = np.zeros((windows, n, 3))
    r[..., 1] = 0.9
    return aa_to_quat(a), r, sk


def test_keys_fall_where_the_limbs_turn_and_the_gaps_stay_within_half_and_one_and_half_k():
    q, r, sk = swinging(121, 40)
    speed = tasks.motion_speed(q, r, sk)[0]
    assert np.isinf(speed[[0, -1]]).all()
    turns = 10 + 20 * np.arange(6)  # sin's extremes: frames 10, 30, ..., 110
    assert set(turns) <= set(np.flatnonzero(speed[1:-1] < 1e-3 + speed[1:-1].min()) + 1)
    keys = tasks.extremes(speed, 20)
    assert keys[0] == 0 and keys[-1] == 120
    assert set(keys[1:-1]) <= set(turns)  # every key between the ends at a turn
    gaps = np.diff(keys)
    assert gaps[:-1].min() >= 10 and gaps.max() <= 30 and gaps[-1] >= 10
    wide = tasks.extremes(speed, 40)
    assert set(wide[1:-1]) <= set(turns) and np.diff(wide).min() >= 20
    assert np.diff(wide).max() <= 60 and len(wide) < len(keys)


def test_each_process_keys_its_windows_as_the_whole_batch_does():
    q, r, sk = swinging(60, 24, windows=4)
    q[1:, :, :, :] = np.roll(q[1:], 5, axis=1)  # the windows turn at other frames
    whole = tasks.extreme_keys(np.random.default_rng(7), q, r, sk, 4, slice(None), 8, 30)
    halves = [tasks.extreme_keys(np.random.default_rng(7), q[p], r[p], sk, 4, p, 8, 30)
              for p in (slice(0, 2), slice(2, 4))]
    assert np.array_equal(np.concatenate(halves), whole)
    assert whole[:, [0, -1]].all() and (whole.sum(1) > 2).all()
    assert len({tuple(np.flatnonzero(k)) for k in whole}) > 1  # keys of each window's own


def test_a_run_trains_on_keys_at_each_windows_extremes(clips):  # noqa: F811
    T.main(["--data", str(clips), "--name", "tiny", *TINY, "--steps", "3", "--extreme-share", "1"])
    log = [json.loads(line) for line in (T.RUNS / "tiny" / "log.jsonl").read_text().splitlines()]
    assert len(log) == 3 and all(np.isfinite(x["tf"]) for x in log)
    assert all(24 <= x["n"] <= 96 for x in log)  # windows of 3 min_gap to max_frames


def test_the_eval_keys_each_clip_at_its_extremes_and_says_where_bezier_is_ahead():
    q, r, sk = swinging(121, 40)
    motion = data.MotionSet(["a.bvh"], np.array([0, 121]), q[0], r[0], sk)
    keys = placement(motion)(0, 20)
    assert keys[0] == 0 and keys[-1] == 120 and set(keys[1:-1]) <= set(10 + 20 * np.arange(6))
    assert placement(motion)(0, 121) is None  # shorter than one gap
    rows = {m: {k: 0.1 for k in ("mpjpe", "jerk_ratio", "pop_rate", "key_hitch", "foot_skating",
                                  "skating_own", "foot_skating_gt", "skating_own_gt")}
            for m in (R.BEZIER, "SAR (ours)", "SAR + foot lock")}
    rows["SAR (ours)"]["mpjpe"] = 0.12
    page = "\n".join(R.render_extremes({"30": {"clips": 1, "frames": 121, "gaps": [15, 31.0, 45],
                                                "results": rows}}))
    assert "gaps 15 to 45, median 31" in page and "NPSS" not in page.split("### ")[1]
    assert "SAR is not ahead of Blender's default here: its MPJPE is 1.20 x Bezier's" in page
