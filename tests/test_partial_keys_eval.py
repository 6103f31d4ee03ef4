"""The eval's "keys on some bones only" section (model/eval/partial_keys.py): each setting's
knowledge is what it claims, the per-joint SLERP row is each joint between its own keys, pin
error measures the miss, Blender's curves take keys per bone, and the section runs end to end."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_libraries import CANON, canonical_bvh, canonical_clip  # noqa: E402

from model.eval import evaluate as E  # noqa: E402
from model.eval import partial_keys as P  # noqa: E402
from model.train import data  # noqa: E402
from sar_addon.core import models, pipeline, rotations as rot  # noqa: E402
from sar_addon.core.bvh import format_bvh  # noqa: E402
from sar_addon.core.mapping import CANONICAL, PARTS  # noqa: E402
from sar_addon.core.pins import LIMBS  # noqa: E402
from sar_addon.core.skeleton import forward_kinematics  # noqa: E402

NAMES = list(CANONICAL)
J = len(NAMES)
KEYS = np.arange(0, 3001, 30)  # 100 gaps: every part and limb is drawn


def columns(part):
    return {NAMES.index(j) for j in PARTS[part]} | ({J} if part == "root" else set())


def gaps_of(frames, keys):
    """The gap (index of the key before) of each frame; asserts each is strictly inside one,
    MARGIN frames from its keys."""
    g = np.searchsorted(keys, frames) - 1
    assert (frames - keys[g] >= P.MARGIN).all() and (keys[g + 1] - frames >= P.MARGIN).all()
    return g


def test_staggered_keys_are_one_part_on_1_to_3_frames_of_each_gap():
    case = P.staggered(KEYS, NAMES, None, np.random.default_rng(0))
    mask = case.mask(KEYS[-1] + 1)
    assert mask[KEYS].all() and not np.isin(case.frames, KEYS).any()
    per_gap = np.bincount(gaps_of(case.frames, KEYS), minlength=len(KEYS) - 1)
    assert per_gap.min() >= 1 and per_gap.max() <= 3
    parts = set()
    for f, row in zip(case.frames, case.known):
        [part] = [p for p in PARTS if set(np.flatnonzero(row)) == columns(p)]
        parts.add(part)
        assert (mask[f] == row).all()
    assert parts == set(PARTS) and not case.pins
    other = np.setdiff1d(np.arange(len(mask)), np.union1d(KEYS, case.frames))
    assert not mask[other].any()  # nothing else known


def test_a_pin_is_one_limb_on_one_frame_of_each_gap_aimed_where_the_capture_is():
    pos = np.random.default_rng(1).normal(size=(KEYS[-1] + 1, J, 3))
    case = P.pinned(KEYS, NAMES, pos, np.random.default_rng(0))
    assert np.array_equal(gaps_of(case.frames, KEYS), np.arange(len(KEYS) - 1))
    assert len(case.pins) == len(case.frames)
    for (f, end, target), frame, row in zip(case.pins, case.frames, case.known):
        assert f == frame and set(np.flatnonzero(row)) == {NAMES.index(j) for j in LIMBS[end]}
        assert np.array_equal(target, pos[f, NAMES.index(end)])
    assert {end for _, end, _ in case.pins} == set(LIMBS)
    assert P.pin_errors(pos, case, NAMES) == [0.0] * len(case.pins)


def test_the_upper_body_is_known_on_every_frame_and_the_root_is_not():
    case = P.upper_body(KEYS[:4], NAMES, None, None)
    mask = case.mask(KEYS[3] + 1)
    upper = columns("spine") | columns("arm_l") | columns("arm_r")
    assert mask[:, sorted(upper)].all()
    assert mask[KEYS[:4]].all()
    inner = np.setdiff1d(np.arange(len(mask)), KEYS)
    rest = sorted(set(range(J + 1)) - upper)  # legs, hips, joint_Root, the root's position
    assert not mask[np.ix_(inner, rest)].any() and J in rest and NAMES.index("Hips") in rest


def test_a_staggered_arm_or_leg_is_a_pin_to_the_addon_aimed_where_the_poses_shown_put_it():
    pytest.importorskip("bpy")
    q, r = canonical_clip(KEYS[-1] + 1, 8)
    case = P.staggered(KEYS, NAMES, None, np.random.default_rng(4))
    pins = P.addon_pins(CANON, case, q, r)
    pos = forward_kinematics(q, r, CANON)[1]
    limbs = {f: end for f, row in zip(case.frames, case.known) for end, chain in LIMBS.items()
             if row[[NAMES.index(j) for j in chain]].all() and not row[J]}
    assert [(f, end) for f, end, _ in pins] == sorted(limbs.items()) and len(pins) > 20
    for f, end, target in pins:
        np.testing.assert_allclose(target, pos[f, NAMES.index(end)], atol=1e-12)


def slerp_by_hand(a, b, t):
    """Unit quaternions a to b at t, the short way, from the textbook formula."""
    b = b if np.dot(a, b) >= 0 else -b
    theta = np.arccos(np.clip(np.dot(a, b), -1, 1))
    if theta < 1e-9:
        return a
    return (np.sin((1 - t) * theta) * a + np.sin(t * theta) * b) / np.sin(theta)


def test_the_slerp_row_is_each_joint_between_its_own_keys():
    q, r = canonical_clip(91, 3)
    case = P.staggered(KEYS[:4], NAMES, None, np.random.default_rng(5))
    mask = case.mask(91)
    noise = (np.tile([0.5, 0.5, 0.5, 0.5], (91, J, 1)), np.full((91, 3), 7.0))  # never read
    seen = P.shown(q, r, noise, mask)
    [(fq, fr)] = pipeline.generate(models.SlerpModel(), P.clips_of([seen], [case], "per joint"),
                                   fps=30, graph="pipeline")
    for j in range(J + 1):
        own = np.flatnonzero(mask[:, j])
        for k0, k1 in zip(own[:-1], own[1:]):
            for f in range(k0, k1 + 1):
                t = (f - k0) / (k1 - k0)
                if j == J:
                    np.testing.assert_allclose(fr[f], r[k0] + t * (r[k1] - r[k0]), atol=1e-5)
                else:
                    want = slerp_by_hand(q[k0, j], q[k1, j], t)
                    miss = min(np.abs(fq[f, j] - want).max(), np.abs(fq[f, j] + want).max())
                    assert miss < 1e-4  # through float32 axis-angle


class SkeletonSlerp(models.SlerpModel):
    """SLERP with the canonical skeleton, so that it is finished as the model is (pins, holds)."""
    offsets = CANON.offsets


def test_a_fill_finished_as_the_addon_meets_its_pins_and_the_scores_see_only_generated_joints():
    q, r = canonical_clip(91, 4)
    _, pos = forward_kinematics(q, r, CANON)
    case = P.pinned(KEYS[:4], NAMES, pos, np.random.default_rng(2))
    mask = case.mask(91)
    seen = P.shown(q, r, (q[::-1], r[::-1]), mask)  # the body where the capture is not
    model = SkeletonSlerp()
    [clip] = P.clips_of([seen], [case], "per joint")
    [(fq, fr)] = pipeline.generate(model, [clip], fps=30, graph="pipeline")
    plain = forward_kinematics(fq, fr, CANON)[1]
    assert min(P.pin_errors(plain, case, NAMES)) > 0.01  # SLERP alone misses
    met = pipeline.finish(model, clip, fq, fr, fps=30)
    assert max(P.pin_errors(forward_kinematics(*met, CANON)[1], case, NAMES)) < 1e-6
    # a fill wrong only on known joints has no error on the generated ones
    wrong = pos + 0.5 * mask[:, :J, None]
    total, count = P.mpjpe_generated(wrong, pos, mask, CANON.body)
    assert total == 0.0 and count == (~mask[:, CANON.body]).sum()


def test_finished_keeps_the_partly_known_frames_as_fill_action_does():
    q, r = canonical_clip(91, 6)
    rng = np.random.default_rng(3)
    case = P.staggered(KEYS[:4], NAMES, None, rng)
    noisy = rot.quat_mul(q, rot.aa_to_quat(rng.normal(scale=0.3, size=(91, J, 3))))
    noisy[case.keys] = q[case.keys[0]]  # one pose keyed throughout: every gap a hold
    r = r.copy()
    r[case.keys] = r[case.keys[0]]
    k, f = case.keys, case.frames
    alone = pipeline.Clip(k, noisy[k], r[k])
    partly = pipeline.Clip(k, noisy[k], r[k], pipeline.Partial(f, noisy[f], r[f], case.known))
    plain = pipeline.finish(SkeletonSlerp(), alone, noisy, r, fps=30, foot_lock=True)
    kept = pipeline.finish(SkeletonSlerp(), partly, noisy, r, fps=30, foot_lock=True)
    mine = case.known[:, :J]  # the joints keyed on each partly known frame
    assert rot.quat_angle(plain[0][f], noisy[f]).max() > 0.1  # held in
    assert rot.quat_angle(kept[0][f][mine], noisy[f][mine]).max() < 1e-9


@pytest.fixture
def clips(tmp_path, monkeypatch):
    monkeypatch.setattr(data, "CACHE_DIR", tmp_path / "cache")
    for i in range(2):
        clip = canonical_bvh(*canonical_clip(95 + 10 * i, i))
        (tmp_path / f"walk_{i}.bvh").write_text(format_bvh(clip))
    return tmp_path, data.load_motion(tmp_path)


def test_blender_keys_each_bone_on_its_own_frames(clips):
    pytest.importorskip("bpy")
    from model.eval.blender_baseline import blender_default_fill
    folder, motion = clips
    path = str(folder / "walk_0.bvh")
    case = P.staggered(KEYS[:4], NAMES, None, np.random.default_rng(7))
    mask = case.mask(91)
    q, r = blender_default_fill(path, [(0, mask)])
    for j in (NAMES.index("Hand_L"), NAMES.index("Foot_R"), J):
        alone = blender_default_fill(path, [(0, mask[:, j])])  # every bone keyed where j is
        got, want = (r[0], alone[1][0]) if j == J else (q[0, :, j], alone[0][0, :, j])
        np.testing.assert_allclose(got, want, atol=1e-6)
    with pytest.raises(ValueError, match="pass 23"):
        blender_default_fill(path, [(0, mask[:, :5])])
    lacking = mask.copy()
    lacking[:, J] = False
    with pytest.raises(ValueError, match="no known frame for Hips's position"):
        blender_default_fill(path, [(0, lacking)])


def test_the_section_runs_on_synthetic_clips_and_the_slerp_row_scores_as_recomputed(clips):
    pytest.importorskip("bpy")
    folder, motion = clips
    rows = {k: v for k, v in P.ROWS.items() if v is None or v[0] == "slerp"}
    report = P.evaluate_partial(motion, E.clip_sources(folder), {}, motion.skeleton,
                                log=lambda *a, **k: None, rows=rows)
    assert report["clips"] == 2 and list(report["settings"]) == list(P.SETTINGS)
    for s, make in P.SETTINGS.items():
        total = count = 0
        for c, name in enumerate(motion.names):
            q, r = (x[:91] for x in motion.clip(c))
            pos = forward_kinematics(q, r, CANON)[1]
            case = make(KEYS[:4], NAMES, pos, P.rng_for(name, s))
            [(fq, fr)] = pipeline.generate(models.SlerpModel(), P.clips_of([(q, r)], [case],
                                                                          "per joint"),
                                           fps=30, graph="pipeline")
            t, n = P.mpjpe_generated(forward_kinematics(fq, fr, CANON)[1], pos,
                                     case.mask(91), CANON.body)
            total, count = total + t, count + n
        got = report["settings"][s]["results"]["SLERP (each part's own keys)"]
        assert got["mpjpe"] == pytest.approx(total / count, rel=1e-6)
        assert count == report["settings"][s]["generated"]
    text = "\n".join(P.render_partial(report))
    assert text.count("| SLERP (each part's own keys) |") == 3 and "SAR's rows are missing" in text


@pytest.mark.skipif(not E.DEFAULT_DATA.exists(), reason="needs ../shared/data/bandai-namco")
def test_the_section_runs_end_to_end_on_two_bandai_clips(tmp_path):
    pytest.importorskip("bpy")
    E.main(["--section", "partial", "--limit", "2", "--out", str(tmp_path)])
    report = json.loads((tmp_path / "results.json").read_text())["partial"]
    text = (tmp_path / "RESULTS.md").read_text()
    assert "## Keys on some bones only" in text and report["clips"] == 2
    for s, v in report["settings"].items():  # pins not met: only where there are pins
        assert list(v["results"]) == [r for r, how in P.ROWS.items()
                                      if s != "upper body" or how is None or how[3] != "no pins"]
        assert all(np.isfinite(r["mpjpe"]) and r["mpjpe"] > 0 for r in v["results"].values())
    pin = report["settings"]["pin"]["results"]
    assert pin["SAR, per-joint keys + foot lock"]["pin_max"] < 0.01  # meet_pins, as the add-on
    assert pin["SLERP (each part's own keys)"]["pin_max"] > 0.01
    assert pin["SAR, per-joint keys, pins not met"]["pin_max"] > 0.01


def test_clips_too_short_for_two_keys_are_reported_as_skipped(clips):
    folder, motion = clips
    short = data.MotionSet(motion.names[:1], np.array([0, 20]), motion.quats[:20],
                           motion.root[:20], motion.skeleton)
    report = P.evaluate_partial(short, {}, {}, motion.skeleton, log=lambda *a, **k: None)
    assert report["clips"] == 0 and not report["settings"]
    assert P.render_partial(report)[-1] == "Skipped: no clip of the split has two keys 30 frames apart."
