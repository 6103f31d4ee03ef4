"""The dataset: folder and zip sources, several libraries, the sharded memory-mapped cache, the
file split and windows."""
import json
import zipfile

import numpy as np
import pytest

from model.train import data
from sar_addon.core.bvh import BVH, format_bvh
from sar_addon.core.rotations import aa_to_quat, quat_angle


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
    cached = data.load_motion(source)  # the first load wrote the cache; this one maps it
    assert len(list(data.CACHE_DIR.iterdir())) == 1  # the source's one cache folder
    assert all(isinstance(a, np.memmap) for a in cached.quats.arrays + cached.root.arrays)
    assert cached.names == motion.names and np.array_equal(cached.quats, motion.quats)
    assert np.array_equal(cached.starts, motion.starts) and np.array_equal(cached.root, motion.root)
    assert cached.skeleton.names == motion.skeleton.names
    assert np.array_equal(cached.skeleton.offsets, motion.skeleton.offsets)


def test_other_frame_rates_are_resampled_and_other_skeletons_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(data, "CACHE_DIR", tmp_path / "cache")
    (tmp_path / "a.bvh").write_text(format_bvh(small_clip(10, 0)))
    (tmp_path / "b.bvh").write_text(format_bvh(small_clip(10, 1, frame_time=1 / 24)))
    motion = data.load_motion(tmp_path, use_cache=False)
    assert list(np.diff(motion.starts)) == [10, 12]  # 0.375 s at 24 fps: 12 frames at 30
    q, r = motion.clip(1)
    clip = small_clip(10, 1)
    assert quat_angle(q[[0, 5, 10]], clip.rotations[[0, 4, 8]]).max() < 1e-4  # 0, 1/6, 1/3 s
    assert np.abs(r[5] - clip.positions[4, 1] * 0.01).max() < 1e-6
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
    assert len(every) == len(set(every))  # with other libraries' clips when cached with them
    assert len([n for n in every if n.startswith("dataset-")]) == 2760
    for k in ("train", "val", "test"):
        assert all(data.split_of(n) == k for n in written[k])


def test_several_libraries_make_one_dataset_of_mapped_shards(source, tmp_path, monkeypatch):
    monkeypatch.setattr(data, "SHARD_FRAMES", 50)  # a shard per clip or two: 40+25 > 50
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(other, "w") as z:
        z.writestr("x/d.bvh", format_bvh(small_clip(30, 3)))
        z.writestr("x/e.bvh", format_bvh(small_clip(20, 4)))
    both = data.load_motion([source, other])
    alone = [data.load_motion(s, use_cache=False) for s in (source, other)]
    assert both.names == alone[0].names + ["x/d.bvh", "x/e.bvh"]  # each library's own names
    assert list(np.diff(both.starts)) == [40, 25, 33, 30, 20]
    shards = sorted(sorted(p.name for p in folder.glob("quats-*.npy"))
                    for folder in data.CACHE_DIR.iterdir())  # whole clips each: other's, source's
    assert shards == [["quats-000.npy"], ["quats-000.npy", "quats-001.npy", "quats-002.npy"]]
    assert [len(a) for a in both.quats.arrays] == [40, 25, 33, 50]  # 30 + 20 fit in one
    assert np.array_equal(both.quats, np.concatenate([m.quats for m in alone]))
    assert np.array_equal(both.root, np.concatenate([m.root for m in alone]))

    sub = both.subset(["x/e.bvh", "part-1/data/b.bvh", "c.bvh"])  # across shards and libraries
    assert all(a is b for a, b in zip(sub.quats.arrays, both.quats.arrays))  # nothing copied
    assert list(np.diff(sub.starts)) == [20, 25, 33]
    for i, (m, c) in enumerate([(alone[1], 1), (alone[0], 1), (alone[0], 2)]):
        assert np.array_equal(sub.clip(i)[0], m.clip(c)[0]) and np.array_equal(sub.clip(i)[1], m.clip(c)[1])
    w = np.array([[0, 3], [1, 0], [2, 2], [1, 5]])
    q, r = data.gather_windows(sub, w, 20)
    flat = [np.concatenate([m.clip(c)[k] for m, c in [(alone[1], 1), (alone[0], 1), (alone[0], 2)]])
            for k in (0, 1)]
    idx = sub.starts[w[:, 0]][:, None] + w[:, 1:] + np.arange(20)
    assert np.array_equal(q, flat[0][idx]) and np.array_equal(r, flat[1][idx])
    with pytest.raises(IndexError):
        sub.quats[np.array([78])]


def test_the_cache_key_hashes_the_sources(source):
    first = data.load_motion(source)
    (source / "c.bvh").write_text(format_bvh(small_clip(12, 9)))
    again = data.load_motion(source)
    assert len(list(data.CACHE_DIR.iterdir())) == 2  # a cache folder of its own
    assert list(np.diff(again.starts)) == [40, 25, 12] and len(first.quats) == 98


def test_libraries_must_agree_on_skeleton_and_names(source, tmp_path):
    twin = tmp_path / "twin"
    (twin / "part-1").mkdir(parents=True)
    (twin / "c.bvh").write_text(format_bvh(small_clip(10, 5)))
    with pytest.raises(ValueError, match=r"clip c\.bvh is in both .*bvh and .*twin; rename one"):
        data.load_motion([source, twin])
    other = small_clip(10, 6)
    other.names[2] = "Chest"
    (twin / "c.bvh").unlink()
    (twin / "f.bvh").write_text(format_bvh(other))
    with pytest.raises(ValueError, match=r"f\.bvh: its joints differ from the first library's, "
                                         r"which is not on the canonical skeleton"):
        data.load_motion([source, twin])
    assert sorted(p.name for p in data.CACHE_DIR.iterdir() if ".tmp-" in p.name) == []


def test_bandai_loads_as_the_split_file_says(bandai_dir):
    motion = data.load_motion(bandai_dir)
    written = json.loads(data.SPLIT_FILE.read_text())
    split = data.split_names(motion.names)
    mine = set(motion.names)  # the file lists every library the cache was last given
    assert all(sorted(split[k]) == [n for n in written[k] if n in mine] for k in ("train", "val", "test"))
    assert len(motion.quats) == 370775 and len(motion.quats.arrays) == 2
