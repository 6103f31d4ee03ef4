"""The dataset: folder and zip sources, the array cache, the file split and windows."""
import json
import zipfile

import numpy as np
import pytest

from model.train import data
from sar_addon.motion.bvh import BVH, format_bvh
from sar_addon.motion.rotations import aa_to_quat, quat_angle


def small_clip(frames, seed, frame_time=1 / 30):
    """A 4-joint clip with a root joint at the origin and a moving hip, like the Bandai files."""
    rng = np.random.default_rng(seed)
    parents = np.array([-1, 0, 1, 2])
    offsets = np.array([[0, 0, 0], [0, 90, 0], [0, 20, 0], [0, 20, 0]], float)
    chans = [("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")] * 4
    rot = aa_to_quat(rng.normal(size=(frames, 4, 3)) * 0.3)
    rot[:, 0] = [1, 0, 0, 0]
    pos = np.broadcast_to(offsets, (frames, 4, 3)).copy()
    pos[:, 1] = offsets[1] + np.cumsum(rng.normal(size=(frames, 3)), axis=0)
    return BVH(["joint_Root", "Hips", "Spine", "Head"], parents, offsets, chans, {3: np.zeros(3)},
               frame_time, rot, pos)


@pytest.fixture
def source(tmp_path, monkeypatch):
    """Two clips in a zip (as the dataset ships) and one loose file, with an isolated cache."""
    monkeypatch.setattr(data, "CACHE_DIR", tmp_path / "cache")
    root = tmp_path / "bvh"
    (root / "part-1").mkdir(parents=True)
    with zipfile.ZipFile(root / "part-1" / "data.zip", "w") as z:
        z.writestr("data/a.bvh", format_bvh(small_clip(40, 0)))
        z.writestr("data/b.bvh", format_bvh(small_clip(25, 1)))
    (root / "c.bvh").write_text(format_bvh(small_clip(33, 2)))
    return root


def test_folder_and_zip_clips_are_all_read_and_cached(source):
    motion = data.load_motion(source)
    assert motion.names == ["part-1/data/a.bvh", "part-1/data/b.bvh", "c.bvh"]
    assert list(np.diff(motion.starts)) == [40, 25, 33]
    assert motion.skeleton.names[motion.skeleton.root] == "Hips"
    q, r = motion.clip(1)
    clip = small_clip(25, 1)
    assert quat_angle(q, clip.rotations).max() < 1e-4
    assert np.abs(r - clip.positions[:, 1] * 0.01).max() < 1e-6  # centimetres -> metres
    cached = data.load_motion(source)  # second load comes from the npz
    assert list(data.CACHE_DIR.glob("motion-*.npz"))
    assert cached.names == motion.names and np.array_equal(cached.quats, motion.quats)
    assert cached.skeleton.names == motion.skeleton.names
    assert np.array_equal(cached.skeleton.offsets, motion.skeleton.offsets)


def test_other_frame_rates_and_skeletons_are_refused_with_the_file_named(tmp_path, monkeypatch):
    monkeypatch.setattr(data, "CACHE_DIR", tmp_path / "cache")
    (tmp_path / "a.bvh").write_text(format_bvh(small_clip(10, 0)))
    (tmp_path / "b.bvh").write_text(format_bvh(small_clip(10, 1, frame_time=1 / 24)))
    with pytest.raises(ValueError, match=r"b\.bvh: frame time 0\.04167 s is not 1/30 s"):
        data.load_motion(tmp_path, use_cache=False)
    other = small_clip(10, 2)
    other.names[2] = "Chest"
    (tmp_path / "b.bvh").write_text(format_bvh(other))
    with pytest.raises(ValueError, match=r"b\.bvh: hierarchy differs"):
        data.load_motion(tmp_path, use_cache=False)
    with pytest.raises(FileNotFoundError, match="pass --data"):
        data.load_motion(tmp_path / "missing")


def test_windows_never_cross_clips(source):
    motion = data.load_motion(source)
    w = data.window_starts(motion, 31, 5)
    assert [tuple(x) for x in w] == [(0, 0), (0, 5), (2, 0)]
    q, r = data.gather_windows(motion, w, 31)
    assert q.shape == (3, 31, 4, 4) and r.shape == (3, 31, 3)
    assert np.array_equal(q[1], motion.quats[5:36]) and np.array_equal(r[2], motion.root[65:96])


def test_split_is_by_file_deterministic_and_roughly_70_10_20():
    names = [f"dataset-2/data/clip_{i:04d}.bvh" for i in range(3000)]
    split = data.split_names(names)
    sets = {k: set(v) for k, v in split.items()}
    assert not (sets["train"] & sets["val"] or sets["train"] & sets["test"]
                or sets["val"] & sets["test"])
    assert sum(len(v) for v in sets.values()) == len(names)
    for k, frac in data.SPLITS.items():
        assert abs(len(sets[k]) / len(names) - frac) < 0.03
    assert data.split_names(names[::-1])["test"] == split["test"][::-1]  # per file, not by order
    assert data.split_names(names[:100])["val"] == [n for n in split["val"] if n in names[:100]]


def test_written_split_matches_the_hash_and_has_no_file_twice(bandai_dir):
    written = json.loads(data.SPLIT_FILE.read_text())
    every = written["train"] + written["val"] + written["test"]
    assert len(every) == len(set(every)) == 2760
    for k in ("train", "val", "test"):
        assert all(data.split_of(n) == k for n in written[k])
