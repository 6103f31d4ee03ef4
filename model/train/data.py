"""The motion dataset: BVH clips parsed once into a compressed array cache, split by file.

Features are stored in world space as the files give them: local joint rotations as quaternions
(F, J, 4) and the root (hip) translation in metres (F, 3), Y up. The canonical frame (root at the
origin on the ground plane, facing +Z at the first known frame) is applied by the network itself, so
that callers and baselines never need it; see docs/MODEL.md.

`python3 build.py cache [--data DIR]` builds the cache and prints its time and size.
"""
import argparse
import hashlib
import io
import json
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sar_addon.motion.bvh import parse_bvh
from sar_addon.motion.skeleton import Skeleton

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "bandai-namco"
CACHE_DIR = ROOT / "cache"
SPLIT_FILE = ROOT / "docs" / "split.json"
FPS = 30.0
SPLITS = {"train": 0.7, "val": 0.1, "test": 0.2}
SPLIT_SEED = "sar-inbetween-split-v1"


@dataclass
class MotionSet:
    names: list           # clip names, e.g. "dataset-1/data/dataset-1_walk_normal_001.bvh"
    starts: np.ndarray    # (C + 1,) offsets of each clip's first frame in the arrays below
    quats: np.ndarray     # (F, J, 4) float32 local rotations
    root: np.ndarray      # (F, 3) float32 hip translation, metres
    skeleton: Skeleton

    def clip(self, i):
        s, e = self.starts[i], self.starts[i + 1]
        return self.quats[s:e], self.root[s:e]

    def subset(self, names):
        """The clips of `names` (e.g. one split), in that order."""
        index = {n: i for i, n in enumerate(self.names)}
        missing = [n for n in names if n not in index]
        if missing:
            raise KeyError(f"{len(missing)} clips not in this dataset, e.g. {missing[0]}")
        idx = [index[n] for n in names]
        parts_q = [self.clip(i)[0] for i in idx]
        parts_r = [self.clip(i)[1] for i in idx]
        lengths = np.array([len(q) for q in parts_q])
        starts = np.concatenate([[0], np.cumsum(lengths)])
        return MotionSet(list(names), starts, np.concatenate(parts_q), np.concatenate(parts_r),
                         self.skeleton)


def iter_bvh(source):
    """Yield (name, text) for every .bvh below a folder, in zips below it, or in one zip."""
    source = Path(source)
    if not source.exists():
        raise FileNotFoundError(f"motion data not found at {source}: pass --data DIR")
    zips = [source] if source.suffix == ".zip" else sorted(source.rglob("*.zip"))
    base = source.parent if source.suffix == ".zip" else source
    for z in zips:
        prefix = z.parent.relative_to(base).as_posix()
        with zipfile.ZipFile(z) as zf:
            for member in sorted(m for m in zf.namelist() if m.lower().endswith(".bvh")):
                yield f"{prefix}/{member}".lstrip("./"), zf.read(member).decode("utf-8", "replace")
    if source.is_dir():
        for f in sorted(source.rglob("*.bvh")):
            yield f.relative_to(source).as_posix(), f.read_text(encoding="utf-8", errors="replace")


def _parse_all(source):
    names, quats, roots, skeleton = [], [], [], None
    for name, text in iter_bvh(source):
        bvh = parse_bvh(text, source=name)
        if abs(bvh.frame_time * FPS - 1.0) > 1e-3:
            raise ValueError(f"{name}: frame time {bvh.frame_time:.5f} s is not 1/{FPS:g} s; "
                             f"resample the clip to {FPS:g} fps")
        if skeleton is None:
            skeleton = Skeleton.from_bvh(bvh)
        elif tuple(bvh.names) != skeleton.names or not np.array_equal(bvh.parents,
                                                                     skeleton.parents):
            raise ValueError(f"{name}: hierarchy differs from the canonical skeleton of "
                             f"{names[0]}; every clip must use the same {len(skeleton.names)} joints")
        names.append(name)
        quats.append(bvh.rotations.astype(np.float32))
        roots.append((bvh.positions[:, skeleton.root] * 0.01).astype(np.float32))
    if not names:
        raise FileNotFoundError(f"no .bvh files found in {source}")
    starts = np.concatenate([[0], np.cumsum([len(q) for q in quats])])
    return MotionSet(names, starts, np.concatenate(quats), np.concatenate(roots), skeleton)


def _cache_path(source):
    source = Path(source).resolve()
    files = sorted(p for p in ([source] if source.is_file() else source.rglob("*"))
                   if p.suffix.lower() in (".zip", ".bvh"))
    key = hashlib.sha1("\n".join(f"{p}:{p.stat().st_size}:{p.stat().st_mtime_ns}"
                                 for p in files).encode()).hexdigest()[:12]
    return CACHE_DIR / f"motion-{key}.npz"


def load_motion(source=DEFAULT_DATA, use_cache=True, verbose=False):
    """Parse every clip of `source` (folder or zip), through the array cache when allowed."""
    path = _cache_path(source)
    if use_cache and path.exists():
        z = np.load(path, allow_pickle=False)
        skeleton = Skeleton(tuple(str(n) for n in z["joint_names"]), z["parents"], z["offsets"],
                            int(z["root_joint"]))
        return MotionSet([str(n) for n in z["names"]], z["starts"], z["quats"], z["root"],
                         skeleton)
    t0 = time.perf_counter()
    motion = _parse_all(source)
    parse_s = time.perf_counter() - t0
    if use_cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        sk = motion.skeleton
        np.savez_compressed(buf, names=np.array(motion.names), starts=motion.starts,
                            quats=motion.quats, root=motion.root,
                            joint_names=np.array(sk.names), parents=sk.parents,
                            offsets=sk.offsets, root_joint=sk.root)
        path.write_bytes(buf.getvalue())
        if verbose:
            print(f"cache: parsed {len(motion.names)} clips, {len(motion.quats)} frames in "
                  f"{parse_s:.1f} s; wrote {path.relative_to(ROOT)} "
                  f"({path.stat().st_size / 2**20:.1f} MiB) in "
                  f"{time.perf_counter() - t0 - parse_s:.1f} s")
    return motion


def split_of(name):
    """Train, val or test by a seeded hash of the file name: stable when clips are added."""
    h = int(hashlib.sha256(f"{SPLIT_SEED}:{name}".encode()).hexdigest()[:8], 16) / 2**32
    edge = 0.0
    for split, frac in SPLITS.items():
        edge += frac
        if h < edge:
            return split
    return "test"


def split_names(names):
    out = {s: [] for s in SPLITS}
    for n in names:
        out[split_of(n)].append(n)
    return out


def write_split(names, path=SPLIT_FILE):
    split = split_names(names)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"seed": SPLIT_SEED, "fractions": SPLITS,
                                **{k: sorted(v) for k, v in split.items()}}, indent=0) + "\n")
    return split


def window_starts(motion, length, stride):
    """(clip, start) of every window of `length` frames that fits inside one clip."""
    out = []
    for c in range(len(motion.names)):
        n = motion.starts[c + 1] - motion.starts[c]
        out.extend((c, s) for s in range(0, n - length + 1, stride))
    return np.array(out, dtype=np.int64).reshape(-1, 2)


def gather_windows(motion, windows, length):
    """Stack windows (W, 2) of (clip, start) into quats (W, N, J, 4) and root (W, N, 3)."""
    idx = motion.starts[windows[:, 0]][:, None] + windows[:, 1:2] + np.arange(length)[None]
    return motion.quats[idx], motion.root[idx]


def main(argv=None):
    p = argparse.ArgumentParser(description="Build the motion array cache and the split list.")
    p.add_argument("--data", default=str(DEFAULT_DATA))
    args = p.parse_args(argv)
    path = _cache_path(args.data)
    if path.exists():
        path.unlink()
    motion = load_motion(args.data, verbose=True)
    split = write_split(motion.names)
    frames = dict(zip(motion.names, np.diff(motion.starts)))
    counts = {k: (len(v), int(sum(frames[n] for n in v))) for k, v in split.items()}
    print("split (clips, frames):", counts, f"-> {SPLIT_FILE.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
