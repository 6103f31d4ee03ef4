"""Keys far apart: a key every 120 and every 240 frames (4 and 8 s), on the Bandai test clips long
enough for two keys 240 frames apart and on the CMU dance test split, filled as in the
long-sequence setting (the add-on's pipeline) by the five methods of the other-library tables.
A model whose windows are shorter than such a gap fills it as the add-on does. Part of
`build.py eval` (`--section sparse`); docs/METRICS.md.
"""
import numpy as np

from model.eval import long_sequences as L
from model.eval.other_libraries import DANCE, LIBRARIES, ROWS, evaluate_other

SPARSE_EVERY = (120, 240)


def long_clips(test, limit=None):
    """The names of the clips of `test` (a MotionSet) with two keys SPARSE_EVERY[-1] frames
    apart, the first `limit` of them: one set of clips for every K."""
    lengths = np.diff(test.starts)
    names = [n for n, m in zip(test.names, lengths) if m > max(SPARSE_EVERY)]
    return names[:limit] if limit else names


def evaluate_sparse(test, label, sources, canonical_source, clip_sources, models, feet,
                    limit=None, log=print):
    """{library: {"source", "split", K: {"clips", "frames", "results"}}}: `test`'s long
    clips (named `label`; `sources` their files, evaluate.clip_sources) and the CMU dance test
    split carried as `other_libraries` carries it (skipped where absent)."""
    names = long_clips(test, limit)
    log(f"evaluate: keys far apart, {label}: {len(names)} clips over {max(SPARSE_EVERY)} frames",
        flush=True)
    sk = test.skeleton
    out = {label: {"source": label, "split": "test"}}
    if names:
        report, _ = L.evaluate_long(test.subset(names), sources, models, sk, feet,
                                    sk.names[sk.root], log=log,
                                    key_every=SPARSE_EVERY, methods={m: L.METHODS[m] for m in ROWS})
        out[label].update({str(k): v for k, v in report.items()})
    else:
        out[label]["skipped"] = f"no clip of the split has over {max(SPARSE_EVERY)} frames"
    out.update(evaluate_other(canonical_source, clip_sources, models, feet, limit, log,
                              {DANCE: LIBRARIES[DANCE]}, SPARSE_EVERY))
    return out
