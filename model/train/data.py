"""The motion dataset: BVH clips parsed once into a memory-mapped array cache, split by file.

Features are stored in world space as the files give them: local joint rotations as quaternions
(F, J, 4) and the root (hip) translation in metres (F, 3), Y up. The canonical frame (root at the
origin on the ground plane, facing +Z at the first known frame) is applied by the network itself, so
that callers and baselines never need it; see docs/MODEL.md.

Any number of BVH folders and zips make one dataset (`--data` once per library, `PATH@W` to
weigh its draws); each is cached in its own folder of shards, read where a batch needs them
(docs/MODEL.md, "Large libraries"). The first library sets the canonical skeleton; clips of a later
one on another skeleton are carried onto it as the add-on carries a user's rig
(model/train/libraries.py). `python3 build.py cache [--data DIR ...]` builds the cache and prints
its time and size.
"""
import argparse
import hashlib
import json
import os
import re
import shutil
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.train import libraries
from sar_addon.core.bvh import parse_bvh
from sar_addon.core.skeleton import Skeleton

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "bandai-namco"
CACHE_DIR = ROOT / "cache"
SPLIT_FILE = ROOT / "docs" / "split.json"
FPS = 30.0
SPLITS = {"train": 0.7, "val": 0.1, "test": 0.2}
SPLIT_SEED = "sar-inbetween-split-v1"
SHARD_FRAMES = 1 << 18  # frames per cache shard: 92 MiB of quaternions, 2.4 hours at 30 fps
RETARGET_VERSION = 2    # in the cache key of retargeted libraries: bump when their clips change
# CMU's salsa clips come in partner pairs, salsa_NN and salsa_(NN+15): one take, one split
PARTNERS = (re.compile(r"^(?P<head>(?:.*/)?salsa_)(?P<n>\d+)(?P<tail>\.bvh)$"), 15)
# HDM05's clips are repetitions of one take, HDM_<subject>_<action>_<nnn>: split by subject and action
REPETITION = re.compile(r"^(?P<take>(?:.*/)?HDM_[a-z]+_[A-Za-z0-9]+)_\d+\.bvh$")


class Frames:
    """Rows of several arrays (the memory-mapped cache shards) seen as one array and read only
    where indexed, so that a library larger than memory is never loaded whole. `spans` (P, 3)
    lists the pieces in order: (array, first row, end row); by default every array whole."""

    def __init__(self, arrays, spans=None):
        self.arrays = list(arrays)
        if spans is None:
            spans = [(i, 0, len(x)) for i, x in enumerate(self.arrays)]
        self.spans = np.asarray(spans, dtype=np.int64).reshape(-1, 3)
        self.ends = np.cumsum(self.spans[:, 2] - self.spans[:, 1])
        self.shape = (int(self.ends[-1]) if len(self.ends) else 0,) + self.arrays[0].shape[1:]
        self.dtype = self.arrays[0].dtype

    def __len__(self):
        return self.shape[0]

    def _locate(self, idx):
        """(piece, array, row) of each index (any shape) of this array's rows."""
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise IndexError(f"frame index out of range for {len(self)} frames")
        piece = np.searchsorted(self.ends, idx, side="right")
        first = self.ends[piece] - (self.spans[piece, 2] - self.spans[piece, 1])
        return piece, self.spans[piece, 0], idx - first + self.spans[piece, 1]

    def __getitem__(self, idx):
        if isinstance(idx, slice):
            idx = np.arange(*idx.indices(len(self)))
        idx = np.asarray(idx)
        _, array, row = self._locate(idx)
        out = np.empty(idx.shape + self.shape[1:], self.dtype)
        for a in np.unique(array):
            sel = array == a
            out[sel] = self.arrays[a][row[sel]]
        return out

    def __array__(self, dtype=None, copy=None):
        return self[:] if dtype is None else self[:].astype(dtype)

    def take(self, first, end):
        """The rows of the ranges [first[i], end[i]) in turn, as Frames over the same arrays;
        each range lies within one piece (clips never cross shards)."""
        first, end = np.asarray(first, np.int64), np.asarray(end, np.int64)
        piece, array, row = self._locate(first)
        if (end > self.ends[piece]).any():
            raise ValueError("a frame range crosses two pieces")
        return Frames(self.arrays, np.stack([array, row, row + end - first], 1))


def as_frames(x):
    return x if isinstance(x, Frames) else Frames([x])


@dataclass
class MotionSet:
    names: list           # clip names, e.g. "dataset-1/data/dataset-1_walk_normal_001.bvh"
    starts: np.ndarray    # (C + 1,) offsets of each clip's first frame in the arrays below
    quats: np.ndarray     # (F, J, 4) float32 local rotations (an array or Frames)
    root: np.ndarray      # (F, 3) float32 hip translation, metres (an array or Frames)
    skeleton: Skeleton
    library: np.ndarray = None  # (C,) int: the index of each clip's source in load_motion's list
    weight: np.ndarray = None   # (C,) float: how often a clip is drawn per frame (its --data @W)

    def __post_init__(self):
        if self.library is None:
            self.library = np.zeros(len(self.names), dtype=np.int64)
        if self.weight is None:
            self.weight = np.ones(len(self.names))

    def clip(self, i):
        s, e = self.starts[i], self.starts[i + 1]
        return self.quats[s:e], self.root[s:e]

    def subset(self, names):
        """The clips of `names` (e.g. one split), in that order; nothing is copied."""
        index = {n: i for i, n in enumerate(self.names)}
        missing = [n for n in names if n not in index]
        if missing:
            raise KeyError(f"{len(missing)} clips not in this dataset, e.g. {missing[0]}")
        idx = np.array([index[n] for n in names], dtype=np.int64)
        first, end = self.starts[idx], self.starts[idx + 1]
        starts = np.concatenate([[0], np.cumsum(end - first)])
        return MotionSet(list(names), starts, as_frames(self.quats).take(first, end),
                         as_frames(self.root).take(first, end), self.skeleton, self.library[idx],
                         self.weight[idx])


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


def _clips(source, canonical=None):
    """(name, quats (F, J, 4), root (F, 3), skeleton) of every clip of `source` at FPS, one at a
    time. Clips on the hierarchy of `canonical` (the first library's Skeleton), or all of the
    first library's, are read as they are; a later library's clips on another skeleton are
    retargeted onto `canonical`, which they then share."""
    skeleton, first, found = None, None, False
    for name, text in iter_bvh(source):
        bvh, found = parse_bvh(text, source=name), True
        if canonical is not None and not _same_hierarchy(bvh, canonical):
            q, r, _ = libraries.carry(bvh, canonical, FPS, name)
            yield name, q.astype(np.float32), r.astype(np.float32), canonical
            continue
        if skeleton is None:
            skeleton, first = Skeleton.from_bvh(bvh), name
        elif not _same_hierarchy(bvh, skeleton):
            raise ValueError(f"{name}: hierarchy differs from the canonical skeleton of "
                             f"{first}; every clip must use the same {len(skeleton.names)} joints")
        q, r = libraries.to_rate(bvh.rotations, bvh.positions[:, skeleton.root] * 0.01,
                                 bvh.frame_time, FPS)
        yield name, q.astype(np.float32), r.astype(np.float32), skeleton
    if not found:
        raise FileNotFoundError(f"no .bvh files found in {source}")


def _same_hierarchy(bvh, skeleton):
    return tuple(bvh.names) == tuple(skeleton.names) and np.array_equal(bvh.parents,
                                                                        skeleton.parents)


def _parse_all(source, canonical=None):
    names, quats, roots, skeleton = [], [], [], None
    for name, q, r, skeleton in _clips(source, canonical):
        names.append(name)
        quats.append(q)
        roots.append(r)
    starts = np.concatenate([[0], np.cumsum([len(q) for q in quats])])
    return MotionSet(names, starts, np.concatenate(quats), np.concatenate(roots), skeleton)


def _cache_path(source, cache_dir=None, canonical=None):
    """The cache folder of one source, named by a hash of its files' paths, sizes and times, and
    for a library after the first, of the canonical skeleton its clips may be retargeted onto."""
    source = Path(source).resolve()
    files = sorted(p for p in ([source] if source.is_file() else source.rglob("*"))
                   if p.suffix.lower() in (".zip", ".bvh"))
    text = "\n".join(f"{p}:{p.stat().st_size}:{p.stat().st_mtime_ns}" for p in files)
    if canonical is not None:
        text += f"\nretarget {RETARGET_VERSION} {FPS} " + ",".join(canonical.names) + \
                np.asarray(canonical.offsets, dtype=np.float64).tobytes().hex()
    key = hashlib.sha1(text.encode()).hexdigest()[:12]
    return Path(cache_dir or CACHE_DIR) / f"motion-{key}"


def _write_cache(source, path, canonical=None):
    """Parse `source` into `path`: shards of at most SHARD_FRAMES frames (quats-NNN.npy,
    root-NNN.npy, whole clips each) and index.npz, holding one shard's clips at a time. The
    folder appears complete or not at all."""
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    names, lengths, shards, quats, roots = [], [], [0], [], []

    def flush():
        i = len(shards) - 1
        np.save(tmp / f"quats-{i:03d}.npy", np.concatenate(quats))
        np.save(tmp / f"root-{i:03d}.npy", np.concatenate(roots))
        quats.clear()
        roots.clear()
        shards.append(len(names))

    try:
        held = 0  # frames of the shard being gathered
        for name, q, r, skeleton in _clips(source, canonical):
            if quats and held + len(q) > SHARD_FRAMES:
                flush()
                held = 0
            names.append(name)
            lengths.append(len(q))
            quats.append(q)
            roots.append(r)
            held += len(q)
        flush()
        np.savez(tmp / "index.npz", names=np.array(names), shards=np.array(shards),
                 starts=np.concatenate([[0], np.cumsum(lengths)]), joint_names=np.array(skeleton.names),
                 parents=skeleton.parents, offsets=skeleton.offsets, root_joint=skeleton.root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    shutil.rmtree(path, ignore_errors=True)
    os.replace(tmp, path)


def _read_cache(path):
    """The MotionSet of a cache folder, its frames memory-mapped."""
    z = np.load(path / "index.npz", allow_pickle=False)
    skeleton = Skeleton(tuple(str(n) for n in z["joint_names"]), z["parents"], z["offsets"],
                        int(z["root_joint"]))
    n = len(z["shards"]) - 1
    quats = Frames([np.load(path / f"quats-{i:03d}.npy", mmap_mode="r") for i in range(n)])
    root = Frames([np.load(path / f"root-{i:03d}.npy", mmap_mode="r") for i in range(n)])
    return MotionSet([str(x) for x in z["names"]], z["starts"], quats, root, skeleton)


def _joined(sets, sources):
    """One MotionSet of the MotionSets of several sources (same skeleton, distinct clip names)."""
    if len(sets) == 1:
        return sets[0]
    first, seen = sets[0].skeleton, {}
    for m, src in zip(sets, sources):
        if m.skeleton.names != first.names or not np.array_equal(m.skeleton.parents, first.parents):
            raise ValueError(f"{src}: hierarchy differs from the skeleton of {sources[0]}; every "
                             f"library must use the same {len(first.names)} joints")
        for n in m.names:
            if seen.setdefault(n, src) != src:
                raise ValueError(f"clip {n} is in both {seen[n]} and {src}; rename one of them "
                                 f"(names decide the train/val/test split)")
    quats = [as_frames(m.quats) for m in sets]
    roots = [as_frames(m.root) for m in sets]

    def chain(parts):
        arrays, spans = [], []
        for f in parts:
            spans.append(f.spans + [len(arrays), 0, 0])
            arrays.extend(f.arrays)
        return Frames(arrays, np.concatenate(spans))

    offsets = np.cumsum([0] + [m.starts[-1] for m in sets])
    starts = np.concatenate([m.starts[:-1] + o for m, o in zip(sets, offsets)] + [offsets[-1:]])
    library = np.concatenate([np.full(len(m.names), i, dtype=np.int64) for i, m in enumerate(sets)])
    return MotionSet([n for m in sets for n in m.names], starts, chain(quats), chain(roots), first,
                     library)


def load_motion(source=DEFAULT_DATA, use_cache=True, verbose=False, cache_dir=None, fresh=False):
    """Every clip of `source`: a BVH folder or zip, or a list of them, the sources in turn (each
    clip's `library` is its source's index); through the memory-mapped cache (one folder per
    source) when allowed. The first source's skeleton is the canonical one the others' clips on
    other skeletons are retargeted onto. `fresh` rebuilds each source's cache."""
    sources = [source] if isinstance(source, (str, os.PathLike)) else list(source)
    sets = []
    for src in sources:
        canonical = sets[0].skeleton if sets else None
        if not use_cache:
            sets.append(_parse_all(src, canonical))
            continue
        path = _cache_path(src, cache_dir, canonical)
        if fresh:
            shutil.rmtree(path, ignore_errors=True)
        if not (path / "index.npz").exists():
            t0 = time.perf_counter()
            _write_cache(src, path, canonical)
            if verbose:
                size = sum(f.stat().st_size for f in path.iterdir())
                shards = len(list(path.glob("quats-*")))
                print(f"cache: parsed {src} into {path} ({shards} shard{'s' * (shards > 1)}, "
                      f"{size / 2**20:.1f} MiB) in {time.perf_counter() - t0:.1f} s")
        sets.append(_read_cache(path))
    return _joined(sets, sources)


def take_of(name):
    """The name of the take a clip belongs to: its own, but for a salsa partner (PARTNERS) the
    name of the first dancer's clip, and for an HDM05 repetition (REPETITION) its subject and
    action."""
    rep = REPETITION.match(name)
    if rep:
        return rep.group("take")
    pattern, apart = PARTNERS
    m = pattern.match(name)
    if m and int(m.group("n")) > apart:
        return f"{m.group('head')}{int(m.group('n')) - apart:0{len(m.group('n'))}d}{m.group('tail')}"
    return name


def split_of(name):
    """Train, val or test by a seeded hash of the file name (of its take: partners stay
    together): stable when clips are added."""
    h = int(hashlib.sha256(f"{SPLIT_SEED}:{take_of(name)}".encode()).hexdigest()[:8], 16) / 2**32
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


DATA_HELP = ("BVH folder or zip, once per library (default: the Bandai data); PATH@W weighs the "
             "library's draws by W (default 1: clips drawn by their frames, W times as often). "
             "The first library sets the canonical skeleton; a later one on another skeleton "
             "(e.g. ../shared/data/cmu-dance/cmu-dance.zip) is retargeted onto it")


def parse_sources(given):
    """([paths], weights (L,)) of --data arguments PATH or PATH@W (None: the Bandai data)."""
    paths, weights = [], []
    for arg in given or [str(DEFAULT_DATA)]:
        path, at, w = str(arg).rpartition("@")
        try:
            weight = float(w) if at else 1.0
        except ValueError:
            path, weight = str(arg), 1.0  # an @ that is part of the path
        if not (weight > 0 and np.isfinite(weight)):
            raise SystemExit(f"--data {arg}: the weight after @ must be a positive number")
        paths.append(path or str(arg))
        weights.append(weight)
    return paths, np.array(weights)


def library_shares(motion, weights, names=None):
    """The share of drawn windows each library gets: its frames (among `names`) times its
    weight, as trainer.sample_batch draws them."""
    lengths = np.diff(motion.starts)
    keep = np.ones(len(lengths), bool) if names is None else np.isin(motion.names, names)
    frames = np.bincount(motion.library[keep], lengths[keep], minlength=len(weights))
    return frames * weights / (frames * weights).sum()


def main(argv=None):
    p = argparse.ArgumentParser(description="Build the motion array cache and the split list.")
    p.add_argument("--data", action="append", metavar="DIR_OR_ZIP[@W]", help=DATA_HELP)
    p.add_argument("--cache", default=None, help="folder of the cache (default cache/)")
    args = p.parse_args(argv)
    sources, weights = parse_sources(args.data)
    motion = load_motion(sources, verbose=True, cache_dir=args.cache, fresh=True)
    split = write_split(motion.names)
    frames = dict(zip(motion.names, np.diff(motion.starts)))
    for i, src in enumerate(sources):
        mine = set(np.array(motion.names)[motion.library == i])
        counts = {k: (len(v), int(sum(frames[n] for n in v))) for k, v in split.items()
                  for v in [[n for n in v if n in mine]]}
        print(f"{src}: split (clips, frames) {counts}")
    shares = library_shares(motion, weights, split["train"])
    print("training draws per library:", ", ".join(f"{s:.1%}" for s in shares),
          f"-> {SPLIT_FILE.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
