"""Other libraries and rigs: the long-sequence setting (a key every 15 and 30 frames: 0.5 and 1 s)
on clips that are not Bandai's, carried to the canonical skeleton as training carries them
(model/train/libraries.py): the dance set's test split and CMU 131_02 and 131_03
(tests/fixtures/cmu, a third rig); HDM05's test split, a section of its own. Blender's default interpolates each file's own rig, as Blender
does for a user who imports the file, and its fill is carried the same way as the capture (the
same retarget, rate and floor), so every row is scored on the canonical skeleton in metres.
Part of `build.py eval`.
"""
import contextlib
import dataclasses
from pathlib import Path

import numpy as np

from model.eval import long_sequences as L
from model.train.data import FPS, ROOT, load_motion, split_names
from model.train.libraries import Retarget, carry
from sar_addon.core.bvh import parse_bvh

KEY_EVERY = (15, 30)
SHARED = ROOT.parent / "shared" / "data"
# label -> (BVH folder or zip, split scored, words in the file names of the clips whose steps
# are counted)
LIBRARIES = {
    "CMU dance, test split": (SHARED / "cmu-dance" / "cmu-dance.zip", "test", ()),
    "CMU 131_02 (walk) and 131_03 (hop)": (ROOT / "tests" / "fixtures" / "cmu", "all",
                                           ("131_02",)),
}
DANCE = "CMU dance, test split"
# HDM05's actions on CMU-style names, split by subject and action (data.take_of); the steps of
# its hops, jogs and sneaks are counted
HDM05 = {"HDM05, test split": (SHARED / "hdm05" / "hdm05.zip", "test", ("hop", "jog", "sneak"))}
ROWS = ("Blender default (auto-clamped Bezier)", "SLERP", "BERT-like (full attention)",
        "SAR (ours)", "SAR + foot lock")


def library_clips(canonical_source, source, split, limit=None):
    """The MotionSet of `source`'s clips of `split` ("all" or a split name), carried onto the
    skeleton of `canonical_source` (through the cache, one folder per library)."""
    motion = load_motion([canonical_source, source])
    mine = [n for n, lib in zip(motion.names, motion.library) if lib == 1]
    names = mine if split == "all" else [n for n in split_names(mine)[split]]
    return motion.subset(names[:limit] if limit else names)


def blender_carried(test, sources, key_every=KEY_EVERY, fps=FPS):
    """Blender's default fill of each clip's own file for every K ({K: {clip: (quats, root)}}),
    keyed on the file frames of the canonical keys (`test` at `fps`) and carried as the capture
    is."""
    from model.eval.blender_baseline import blender_default_fill, extracted
    sk = test.skeleton
    lengths = np.diff(test.starts)
    out = {every: {} for every in key_every}
    for c, name in enumerate(test.names):
        path, member = sources[name]
        with extracted(path, member) if member else contextlib.nullcontext(str(path)) as f:
            bvh = parse_bvh(Path(f).read_text(), source=name)
            _, _, lift = carry(bvh, sk, fps, name)
            lead, step = Retarget(bvh, sk, name).lead_in, fps * bvh.frame_time
            keys = {e: L.clip_keys(lengths[c], e) for e in key_every}
            keys = {e: k for e, k in keys.items() if k is not None}
            masks = []
            for k in keys.values():
                masks.append(np.zeros(len(bvh.rotations), dtype=bool))
                masks[-1][lead + np.round(k / step).astype(int)] = True
            if not masks:
                continue
            q, r = blender_default_fill(f, [(0, m) for m in masks], bvh.names[0])
        for i, (e, k) in enumerate(keys.items()):
            positions = bvh.positions.copy()
            positions[:, 0] = r[i] * 100.0  # blender_default_fill's metres: the file's units
            filled = dataclasses.replace(bvh, rotations=q[i], positions=positions)
            cq, cr, _ = carry(filled, sk, fps, name, lift)
            out[e][c] = (cq[:k[-1] + 1], cr[:k[-1] + 1])
    return out


def walk_names(words):
    """Whether a clip's steps are counted: a word of `words` in its file name."""
    return lambda name: any(w in Path(name).name for w in words)


def evaluate_other(canonical_source, clip_sources, models, feet, limit=None, log=print,
                   libraries=LIBRARIES, key_every=KEY_EVERY):
    """{label: {"source", "split", "skipped" or K: {"clips", "frames", "results"}}} for each of
    `libraries`; `clip_sources(source)` names each clip's file (evaluate.clip_sources)."""
    methods = {m: L.METHODS[m] for m in ROWS}
    out = {}
    for label, (source, split, walks) in libraries.items():
        entry = {"source": str(source), "split": split}
        out[label] = entry
        if not Path(source).exists():
            entry["skipped"] = f"{source} is absent"
            log(f"evaluate: {label}: skipped, {entry['skipped']}", flush=True)
            continue
        test = library_clips(canonical_source, source, split, limit)
        log(f"evaluate: {label}: {len(test.names)} clips", flush=True)
        blender = blender_carried(test, clip_sources(source), key_every)
        report, _ = L.evaluate_long(test, None, models, test.skeleton, feet, None, log=log,
                                    key_every=key_every, methods=methods, blender=blender,
                                    walks=walk_names(walks), by_clip=True)
        entry.update({str(k): v for k, v in report.items()})
    return out
