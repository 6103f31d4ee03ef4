"""Libraries on other skeletons: carried to the canonical skeleton through the add-on's mapping and
retargeting, resampled, cached, split by take and drawn by weight (model/train/libraries.py)."""
import zipfile
from pathlib import Path

import numpy as np
import pytest

from model.train import data, libraries
from model.train.tasks import sample_batch
from sar_addon.core import mapping, retarget, rotations as rot
from sar_addon.core.bvh import BVH, format_bvh, parse_bvh
from sar_addon.core.sequence import resample_quats
from sar_addon.core.skeleton import Skeleton, forward_kinematics

DANCE = Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu-dance" / "cmu-dance.zip"
# The Bandai skeleton's offsets (metres), rounded: a canonical library without ../shared
OFFSETS = np.array([
    [0, 0, 0], [0.008, 0.94, -0.045], [0.157, 0, 0], [0.09, -0.004, 0], [0.164, 0, 0],
    [0.065, 0, 0], [0.13, -0.002, 0.05], [0.053, 0, 0], [0.243, 0, 0], [0.223, 0, 0],
    [0.13, -0.002, -0.05], [-0.053, 0, 0], [-0.243, 0, 0], [-0.223, 0, 0], [-0.022, -0.065, 0],
    [0.391, 0, 0], [0.41, 0, 0], [0.118, 0, 0], [-0.022, 0.065, 0], [-0.391, 0, 0], [-0.41, 0, 0],
    [-0.118, 0, 0]])
CANON = Skeleton(mapping.CANONICAL, np.array(mapping.CANONICAL_PARENTS), OFFSETS, 1)
# canonical joint -> a Daz-style name (joint_Root has none: the hip is the file's root)
DAZ = {"Hips": "hip", "Spine": "abdomen", "Chest": "chest", "Neck": "neck", "Head": "head",
       **{f"{j}_{s}": f"{s.lower()}{d}" for s in "LR" for j, d in (
           ("Shoulder", "Collar"), ("UpperArm", "Shldr"), ("LowerArm", "ForeArm"),
           ("Hand", "Hand"), ("UpperLeg", "Thigh"), ("LowerLeg", "Shin"), ("Foot", "Foot"),
           ("Toes", "Toe"))}}


def canonical_clip(frames, seed):
    """A walk-like canonical motion: the standing pose with smooth turns, moving forward."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None] / 30.0
    wobble = 0.25 * np.sin(2 * np.pi * (0.7 * t + rng.random((1, 22, 3))))
    q = rot.quat_mul(retarget.STANDING[None], rot.aa_to_quat(wobble))
    q[:, 0] = [1, 0, 0, 0]
    r = np.stack([0.1 * np.sin(t[:, 0, 0]), 0.93 + 0.02 * np.sin(5 * t[:, 0, 0]),
                  1.2 * t[:, 0, 0]], axis=1)
    return q, libraries.on_floor(q, r, CANON)


def canonical_bvh(q, r):
    chans = [("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")] * 22
    pos = np.broadcast_to(OFFSETS * 100, (len(q), 22, 3)).copy()
    pos[:, 1] = r * 100
    return BVH(list(mapping.CANONICAL), np.array(mapping.CANONICAL_PARENTS), OFFSETS * 100, chans,
               {j: OFFSETS[j] * 50 for j in (5, 9, 13, 17, 21)}, 1 / 30, q, pos)


def other_rig(q, r, fps=60, size=1.1):
    """The canonical motion (q, r) at 30 fps as a Daz-style file: renamed, without joint_Root, at
    `fps`, `size` times as big, in centimetres, resting in a pose of its own (arms raised, legs
    apart: every rotation zero there), with End Sites after the head, hands and toes."""
    u = np.arange(0, len(q) - 1 + 1e-9, 30 / fps)
    q, r = resample_quats(q, r, u)
    rest = retarget.STANDING.copy()
    for side, sign in (("L", 1), ("R", -1)):
        k = mapping.CANONICAL.index(f"UpperArm_{side}")
        rest[k] = rot.quat_mul(rest[k], rot.aa_to_quat(np.array([0, 0, sign * 1.1])))
        k = mapping.CANONICAL.index(f"UpperLeg_{side}")
        rest[k] = rot.quat_mul(rest[k], rot.aa_to_quat(np.array([0, 0, 0.2])))  # a swing: a
        # twist at rest (about the bone) would show in no bone's direction, only in rotations
    g_rest, p_rest = forward_kinematics(rest, np.zeros(3), CANON)
    g, p = forward_kinematics(q, r, CANON)
    world = rot.quat_mul(g, rot.quat_conj(g_rest))[:, 1:]  # away from the rig's rest, per joint
    parents = np.array(mapping.CANONICAL_PARENTS[1:]) - 1
    local = world.copy()
    local[:, 1:] = rot.quat_mul(rot.quat_conj(world[:, parents[1:]]), world[:, 1:])
    cm = 100 * size
    offsets = np.concatenate([[[0, 0, 0]], (p_rest[2:] - p_rest[parents[1:] + 1]) * cm])
    ends = {j - 1: rot.quat_rotate(g_rest[j], OFFSETS[j] * 0.5) * cm for j in (5, 9, 13, 17, 21)}
    pos = np.broadcast_to(offsets, (len(q), 21, 3)).copy()
    pos[:, 0] = p[:, 1] * cm
    chans = [("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")] + \
            [("Zrotation", "Xrotation", "Yrotation")] * 20
    return BVH([DAZ[n] for n in mapping.CANONICAL[1:]], parents, offsets, chans, ends, 1 / fps,
               local, pos)


@pytest.fixture
def libs(tmp_path, monkeypatch):
    """A canonical library and a Daz-style one of the same motions (60 fps, another rest)."""
    monkeypatch.setattr(data, "CACHE_DIR", tmp_path / "cache")
    clips = {f"walk_{i}.bvh": canonical_clip(60 + 7 * i, i) for i in range(2)}
    (tmp_path / "canon").mkdir()
    for name, (q, r) in clips.items():
        (tmp_path / "canon" / name).write_text(format_bvh(canonical_bvh(q, r)))
    with zipfile.ZipFile(tmp_path / "daz.zip", "w") as z:
        for name, (q, r) in clips.items():
            z.writestr(f"data/daz_{name}", format_bvh(other_rig(q, r)))
    return tmp_path / "canon", tmp_path / "daz.zip", clips


def test_another_rig_comes_back_through_the_cache_as_the_canonical_motion(libs):
    canon, daz, clips = libs
    motion = data.load_motion([canon, daz])
    assert motion.names[2:] == ["data/daz_walk_0.bvh", "data/daz_walk_1.bvh"]
    assert list(motion.library) == [0, 0, 1, 1]
    assert len(list(data.CACHE_DIR.iterdir())) == 2  # one cache folder per library
    for c, (q, r) in enumerate(clips.values()):
        # the file at 60 fps loses its first 0.05 s (3 frames): the clip from frame 1.5 on
        u = np.arange(1.5, len(q) - 1 + 1e-9, 1.0)
        want_q, want_r = resample_quats(q, r, u)
        want_r = libraries.on_floor(want_q, want_r, CANON)
        got_q, got_r = (np.asarray(x, dtype=np.float64) for x in motion.clip(2 + c))
        assert len(got_q) == len(u)
        _, want = forward_kinematics(want_q, want_r, motion.skeleton)
        _, got = forward_kinematics(got_q, got_r, motion.skeleton)
        assert np.abs(got - want).max() < 2e-4  # metres, every joint and frame
        assert rot.quat_angle(got_q[:, 1:], want_q[:, 1:]).max() < 2e-3  # radians


def test_the_file_rigs_bones_are_mapped_as_blender_would_build_them(libs):
    _, daz, clips = libs
    with zipfile.ZipFile(daz) as z:
        bvh = parse_bvh(z.read("data/daz_walk_0.bvh").decode())
    found = libraries.Retarget(bvh, CANON).mapping
    assert found == DAZ
    heads = libraries.rest_heads(bvh)
    assert np.allclose(heads[bvh.names.index("lHand")], [b[2] for b in libraries.bones(bvh)
                                                         if b[0] == "lHand"][0])
    tail = {b[0]: b[3] for b in libraries.bones(bvh)}
    assert np.allclose(tail["hip"], heads[[bvh.names.index(n) for n in ("abdomen", "lThigh",
                                                                          "rThigh")]].mean(0))
    assert np.allclose(tail["lToe"], heads[bvh.names.index("lToe")] + bvh.end_sites[
        bvh.names.index("lToe")])


def test_a_first_library_on_another_skeleton_is_refused_with_the_fix(libs):
    canon, daz, _ = libs
    with pytest.raises(ValueError, match=r"^walk_0\.bvh: its joints differ from the first "
                                         r"library's, which is not on the canonical skeleton"):
        data.load_motion([daz, canon], use_cache=False)


def test_hdm05_repetitions_share_their_subject_and_action_and_a_split():
    assert data.take_of("HDM_bd_kickLFront1Reps_003.bvh") == "HDM_bd_kickLFront1Reps"
    assert data.take_of("x/HDM_tr_squat1Reps_012.bvh") == "x/HDM_tr_squat1Reps"
    takes = [f"HDM_{s}_{a}" for s in ("bd", "bk", "dg", "mm", "tr")
             for a in ("squat1Reps", "grabHighR", "hopBothLegs1hops", "throwBasketball")]
    for t in takes:
        assert len({data.split_of(f"{t}_{i:03d}.bvh") for i in range(1, 13)}) == 1
    assert len({data.split_of(f"{t}_001.bvh") for t in takes}) > 1  # takes go to both sides


def test_salsa_partners_share_a_take_and_a_split():
    assert data.take_of("data/salsa_18.bvh") == "data/salsa_03.bvh"
    assert data.take_of("data/salsa_03.bvh") == "data/salsa_03.bvh"
    assert data.take_of("data/indian_18.bvh") == "data/indian_18.bvh"
    assert data.take_of("dataset-2/data/dataset-2_walk_salsa_018.bvh") == \
        "dataset-2/data/dataset-2_walk_salsa_018.bvh"
    split = {n: data.split_of(f"data/salsa_{n:02d}.bvh") for n in range(1, 31)}
    assert all(split[n] == split[n + 15] for n in range(1, 16))
    assert len(set(split.values())) > 1  # pairs are split, not all on one side
    first = [data.split_of(f"data/salsa_{n:02d}.bvh") for n in range(1, 16)]
    lone = [data.split_of(f"data/indian_{n:02d}.bvh") for n in range(1, 16)]
    assert first != lone  # the hash is of the take's name


def test_parse_sources_reads_weights_after_an_at():
    paths, w = data.parse_sources(["a/b", "c/d.zip@2.5", "e@f/g"])
    assert paths == ["a/b", "c/d.zip", "e@f/g"] and list(w) == [1.0, 2.5, 1.0]
    with pytest.raises(SystemExit, match=r"--data c@0: the weight after @ must be a positive number"):
        data.parse_sources(["c@0"])


def test_weights_change_the_draw_frequencies():
    """Two libraries of equal frames, the second weighed 3: it gives 3 of 4 windows."""
    F, C = 50, 4
    q = np.tile(retarget.STANDING, (C * F, 1, 1))
    r = np.zeros((C * F, 3))
    r[2 * F:, 1] = 1.0  # the second library's clips stand a metre up
    starts = np.arange(0, C * F + 1, F)
    motion = data.MotionSet([f"c{i}" for i in range(C)], starts, q, r, CANON,
                            np.array([0, 0, 1, 1]))
    rng = np.random.default_rng(0)
    lengths = np.diff(starts)
    share = {}
    for w in (1.0, 3.0):
        motion.weight = np.array([1.0, 1.0, w, w])
        _, rr = sample_batch(rng, motion, lengths, 20, 4000, CANON)
        share[w] = float((rr[:, 0, 1] > 0.5).float().mean())
    assert abs(share[1.0] - 0.5) < 0.03 and abs(share[3.0] - 0.75) < 0.03
    assert np.allclose(data.library_shares(motion, np.array([1.0, 3.0])), [0.25, 0.75])


@pytest.mark.skipif(not DANCE.is_file(), reason="../shared/data/cmu-dance is absent")
def test_the_cmu_dance_clips_stand_on_the_floor_with_their_bones_kept():
    with zipfile.ZipFile(DANCE) as z:
        names = sorted(n for n in z.namelist() if n.endswith(".bvh"))
        assert len(names) == 40
        for name in ("data/salsa_01.bvh", "data/martial_08.bvh"):
            bvh = parse_bvh(z.read(name).decode(), source=name)
            move = libraries.Retarget(bvh, CANON, name)
            assert set(move.mapping) == set(mapping.CANONICAL[1:])  # all but joint_Root
            assert move.mapping["Toes_L"] == "lFoot.end"
            q, r = move(bvh)
            _, p = forward_kinematics(q, r, CANON)
            end = libraries.with_end_sites(bvh)
            _, pf = forward_kinematics(end.rotations[move.lead_in:],
                                       end.positions[move.lead_in:, 0], move.file_skeleton)
            for a, b in (("UpperLeg_L", "LowerLeg_L"), ("Foot_R", "Toes_R"),
                         ("LowerArm_L", "Hand_L"), ("Spine", "Neck")):
                i, k = (mapping.CANONICAL.index(j) for j in (a, b))
                fi, fk = (end.names.index(move.mapping[j]) for j in (a, b))
                d, e = p[:, k] - p[:, i], pf[:, fk] - pf[:, fi]
                cos = (d * e).sum(-1) / np.linalg.norm(d, axis=-1) / np.linalg.norm(e, axis=-1)
                assert cos.min() > 0.9999  # every bone points as the file's, every frame
            q, r = libraries.to_rate(q, r, bvh.frame_time, 30.0)
            r = libraries.on_floor(q, r, CANON)
            assert len(q) == (len(bvh.rotations) - move.lead_in - 1) // 4 + 1
            _, p = forward_kinematics(q, r, CANON)
            toe = p[:, [17, 21], 1].min(axis=1)
            assert abs(np.percentile(toe, 5) - libraries.TOE_FLOOR) < 1e-6
            assert toe.min() > -0.01  # no toe 1 cm below the floor: the lead-in (-25 cm) is gone
            assert 0.6 < np.median(p[:, 1, 1]) < 0.95 and 1.0 < np.median(p[:, 5, 1]) < 1.45
    split = {n: data.split_of(n) for n in names}
    assert all(split[n] == split[data.take_of(n)] for n in names)
