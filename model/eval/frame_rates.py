"""Other frame rates: a 60 fps scene, filled as the add-on fills it (sar_addon.core.pipeline with
fps=60: the model on its own 30 fps grid, its frames resampled to the scene's by
sequence.resample), scored against the 60 fps capture beside the same clips at 30 fps, keys at
the same times (every 0.5 and 1 s). The CMU dance clips are captured at 120 fps and carried to
each rate as training carries them to 30; the Bandai clips are captured at 30, so their 60 fps
capture is the 30 fps one through sequence.resample's cubic, the curve the fill is resampled by:
on Bandai the 60 fps rows test the pipeline at another rate, and only the dance rows test what
the cubic misses between model frames. Part of `build.py eval` (`--section fps60`).
"""
import contextlib
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from model.eval import long_sequences as L
from model.eval.other_libraries import DANCE, LIBRARIES, ROWS, blender_carried, library_clips
from model.train.data import FPS, MotionSet
from model.train.libraries import carry
from sar_addon.core import sequence
from sar_addon.core.bvh import parse_bvh
from sar_addon.core.rotations import quat_to_aa

RATES = (int(FPS), 60)
KEY_SECONDS = (0.5, 1.0)
JERK_RANGE = (0.8, 1.3)  # the jerk ratio a 60 fps fill should keep (issue 38)


def keys_at(fps):
    """Frames between keys at `fps`, for each of KEY_SECONDS."""
    return tuple(round(s * fps) for s in KEY_SECONDS)


def motion_set(names, clips, skeleton):
    """A MotionSet of clips [(quats, root)]."""
    starts = np.concatenate([[0], np.cumsum([len(r) for _, r in clips])])
    return MotionSet(list(names), starts, np.concatenate([q for q, _ in clips]),
                     np.concatenate([r for _, r in clips]), skeleton)


def upsampled(test, fps):
    """`test` (a MotionSet at FPS) at `fps` through sequence.resample: its own frames, exactly,
    on every fps / FPS-th one (not through resample's axis-angle), the cubic between them."""
    clips = []
    for c in range(len(test.names)):
        q, r = (np.asarray(x, dtype=np.float64) for x in test.clip(c))
        u = np.arange(round((len(r) - 1) * fps / FPS) + 1) * FPS / fps
        uq, ur = sequence.resample(quat_to_aa(q), r, u)
        own = u == np.round(u)
        uq[own], ur[own] = q[u[own].astype(int)], r[u[own].astype(int)]
        clips.append((uq, ur))
    return motion_set(test.names, clips, test.skeleton)


def repeated(text, factor):
    """A BVH file's text at `factor` times its rate, each frame's line repeated: frame factor * k
    is the file's frame k, and a default fill keyed there reads nothing else."""
    lines = text.splitlines()
    head = next(i for i, line in enumerate(lines) if line.strip().upper() == "MOTION")
    at = next(i for i in range(head, len(lines)) if lines[i].strip().lower().startswith("frame time"))
    frame_time = float(lines[at].split(":")[1])
    rows = [row for row in lines[at + 1:] if row.strip()]
    rows = [row for row in rows for _ in range(factor)][:len(rows) * factor - factor + 1]
    return "\n".join(lines[:head + 1] + [f"Frames: {len(rows)}",
                                         f"Frame Time: {frame_time / factor:.9g}"] + rows) + "\n"


def read_member(path, member):
    """A clip's text: a zip's member, or the file at `path` where member is None."""
    if member is None:
        return Path(path).read_text()
    with zipfile.ZipFile(path) as z:
        return z.read(member).decode()


@contextlib.contextmanager
def file_at(path, member, factor):
    """A clip's file (a zip member or a path) at `factor` times its rate, as a temporary file."""
    text = read_member(path, member)
    fd, out = tempfile.mkstemp(suffix=".bvh")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(repeated(text, factor))
        yield out
    finally:
        os.remove(out)


def blender_at(test, sources, fps, key_every, root_joint):
    """Blender's default fill of each clip of `test` (its files at FPS, `test` at `fps`) from its
    file at `fps`, as a user who imports the clip into a 60 fps scene gets it:
    {K: {clip: (quats, root)}}."""
    from model.eval.blender_baseline import blender_default_fill
    lengths = np.diff(test.starts)
    out = {every: {} for every in key_every}
    for c, name in enumerate(test.names):
        keys = {e: k for e in key_every if (k := L.clip_keys(lengths[c], e)) is not None}
        if not keys:
            continue
        masks = [np.isin(np.arange(lengths[c]), k) for k in keys.values()]
        with file_at(*sources[name], round(fps / FPS)) as f:
            q, r = blender_default_fill(f, [(0, m) for m in masks], root_joint)
        for i, (e, k) in enumerate(keys.items()):
            out[e][c] = (q[i, :k[-1] + 1], r[i, :k[-1] + 1])
    return out


def carried_at(test, sources, fps):
    """`test`'s clips (another library, carried at FPS) carried from their files at `fps`."""
    clips = []
    for name in test.names:
        path, member = sources[name]
        text = read_member(path, member)
        clips.append(carry(parse_bvh(text, source=name), test.skeleton, fps, name)[:2])
    return motion_set(test.names, clips, test.skeleton)


def evaluate_rates(test, label, sources, canonical_source, clip_sources, models, feet, limit=None,
                   log=print):
    """{library: {"source", "split", "skipped" or fps: {K: {"clips", "frames", "results"}}}} for
    `test` (Bandai, `label`; `sources` its files) and the CMU dance test split, at each of RATES."""
    methods = {m: L.METHODS[m] for m in ROWS}
    sk = test.skeleton
    dance, split, _ = LIBRARIES[DANCE]
    out = {label: {"source": label, "split": "test"}, DANCE: {"source": str(dance), "split": split}}
    if not Path(dance).exists():
        out[DANCE]["skipped"] = f"{dance} is absent"
    else:
        dance_test = library_clips(canonical_source, dance, split, limit)
    for fps in RATES:
        every = keys_at(fps)
        clips = test if fps == FPS else upsampled(test, fps)
        log(f"evaluate: {label} at {fps} fps", flush=True)
        blender = blender_at(clips, sources, fps, every, sk.names[sk.root])
        report, _ = L.evaluate_long(clips, None, models, sk, feet, None, log=log, key_every=every,
                                    methods=methods, blender=blender, fps=fps)
        out[label][str(fps)] = {str(k): v for k, v in report.items()}
        if "skipped" in out[DANCE]:
            continue
        log(f"evaluate: {DANCE} at {fps} fps", flush=True)
        files = clip_sources(dance)
        clips = dance_test if fps == FPS else carried_at(dance_test, files, fps)
        blender = blender_carried(clips, files, every, fps)
        report, _ = L.evaluate_long(clips, None, models, sk, feet, None, log=log, key_every=every,
                                    methods=methods, blender=blender, fps=fps)
        out[DANCE][str(fps)] = {str(k): v for k, v in report.items()}
    return out
