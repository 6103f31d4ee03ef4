"""The eval's holds and other-library sections: holds built and measured, Blender's fill of another
rig carried as its capture is, and the report's plain sentences."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_libraries import CANON, canonical_bvh, canonical_clip  # noqa: E402

from model.eval import evaluate as E  # noqa: E402
from model.eval import report as R  # noqa: E402
from model.eval import holds as H  # noqa: E402
from model.eval.baselines import slerp  # noqa: E402
from model.eval.metrics import mpjpe  # noqa: E402
from model.train import data  # noqa: E402
from sar_addon.core.bvh import format_bvh  # noqa: E402
from sar_addon.core.skeleton import forward_kinematics  # noqa: E402

FIXTURES = Path(__file__).parent / "fixtures" / "cmu"


def test_a_hold_repeats_the_middle_key_and_the_clip_goes_on_after_it():
    q, r = canonical_clip(90, 0)  # keys 0, 30, 60: the hold at the middle one
    hq, hr, keys, first = H.with_hold(q, r)
    assert first == 30 and list(keys) == [0, 30, 60, 90] and len(hr) == 120
    assert np.array_equal(hq[30:61], np.repeat(q[30:31], 31, axis=0))  # keys 30 and 60 alike
    assert np.array_equal(hq[61:], q[31:]) and np.array_equal(hr[:31], r[:31])
    assert H.with_hold(q[:60], r[:60]) is None  # keys 0 and 30: no gap beside a hold


def test_drift_is_the_largest_joint_distance_from_the_held_pose_in_mm():
    pos = np.zeros((70, 3, 3))
    pos[45, 2] = [0.003, 0.0, 0.004]  # 5 mm once, inside the hold
    pos[61, 1] = 1.0  # after the second key: not the hold's
    assert H.drift_mm(pos, 30) == pytest.approx(5.0)


@pytest.fixture
def held_motion(tmp_path, monkeypatch):
    monkeypatch.setattr(data, "CACHE_DIR", tmp_path / "cache")
    for i in range(2):
        (tmp_path / f"walk_{i}.bvh").write_text(format_bvh(canonical_bvh(*canonical_clip(95 + 10 * i, i))))
    return data.load_motion(tmp_path)


def test_bezier_and_slerp_hold_exactly_and_slerp_scores_as_recomputed(held_motion):
    pytest.importorskip("bpy")
    report = H.evaluate_holds(held_motion, {}, held_motion.skeleton, log=lambda *a, **k: None)
    rows = report["results"]
    assert report["clips"] == 2 and list(rows) == [H.ROWS[0], "SLERP"]
    for r in rows.values():
        assert r["drift_max_mm"] < 1e-3 and r["over_limit"] == 0.0
    errs, counts = [], []
    for c in range(2):
        q, r, keys, first = H.with_hold(*held_motion.clip(c))
        q, r = q[:keys[-1] + 1], r[:keys[-1] + 1]  # filled up to the last key
        known = np.isin(np.arange(len(r)), keys)[None]
        _, truth = forward_kinematics(q[None], r[None], CANON)
        _, pred = forward_kinematics(*slerp(q[None], r[None], known), CANON)
        known[0, first:first + H.HOLD_EVERY] = True
        errs.append(mpjpe(pred, truth, known, CANON.body))
        counts.append((~known).sum())
    assert rows["SLERP"]["mpjpe"] == pytest.approx(np.average(errs, weights=counts), rel=1e-6)


def test_blender_fills_another_rig_on_its_own_channels_and_carries_it_as_the_capture(tmp_path,
                                                                                     monkeypatch):
    pytest.importorskip("bpy")
    from model.eval.other_libraries import blender_carried, library_clips
    monkeypatch.setattr(data, "CACHE_DIR", tmp_path / "cache")
    (tmp_path / "canon").mkdir()
    (tmp_path / "canon" / "walk.bvh").write_text(format_bvh(canonical_bvh(*canonical_clip(40, 0))))
    test = library_clips(tmp_path / "canon", FIXTURES, "all")
    test = test.subset(["131_03.bvh"])
    fills = blender_carried(test, E.clip_sources(FIXTURES), key_every=(30,))
    q, r = fills[30][0]
    cq, cr = (np.asarray(x, dtype=np.float64) for x in test.clip(0))
    keys = np.arange(0, len(cr), 30)
    assert len(q) == keys[-1] + 1
    _, got = forward_kinematics(q, r, test.skeleton)
    _, want = forward_kinematics(cq[:len(q)], cr[:len(q)], test.skeleton)
    err = np.linalg.norm(got - want, axis=-1).max(axis=-1)  # (F,) metres
    assert err[keys].max() < 1e-3  # on the keys, Blender's fill is the capture
    assert err.max() > 0.02  # between them it is Blender's own curve


def test_the_report_says_plainly_where_sar_is_not_ahead_of_bezier():
    rows = {R.BEZIER: {"mpjpe": 0.10}, "BERT-like (full attention)": {"mpjpe": 0.09},
            "SAR (ours)": {"mpjpe": 0.11}, "SAR + foot lock": {"mpjpe": 0.105}}
    assert R.plainly(rows) == ("SAR is not ahead of Blender's default here: its MPJPE is 1.10 x "
                                "Bezier's and 1.22 x the BERT-like baseline's; with foot lock 1.05 x.")
    rows["SAR (ours)"]["mpjpe"] = 0.075
    assert R.plainly(rows).startswith("SAR is ahead of Blender's default here: its MPJPE is 0.75 x")


def test_each_clip_gets_its_own_ratio_to_bezier():
    clips = {R.BEZIER: {"a/131_02.bvh": 0.10, "131_03.bvh": 0.20},
             "SAR (ours)": {"a/131_02.bvh": 0.106, "131_03.bvh": 0.10}}
    assert R.by_clip({"mpjpe_by_clip": clips}) == [
        "", "Per clip, MPJPE over Bezier's: SAR (ours) 131_02 1.06, 131_03 0.50."]
    assert R.by_clip({}) == []  # a run that did not measure them
