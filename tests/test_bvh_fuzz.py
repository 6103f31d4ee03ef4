"""Random mutations of a valid BVH: the reader returns a clean BVH or raises BVHError with one line
naming the file and line; never another exception, never NaN."""
import re

import numpy as np
from hypothesis import given, settings, strategies as st

from sar_addon.core.bvh import BVHError, parse_bvh
from test_bvh import SMALL

NASTY = ["nan", "inf", "-inf", "1e39", "-", "", "{", "}", "JOINT", "ROOT", "End", "Site", "OFFSET",
         "CHANNELS", "MOTION", "HIERARCHY", "Frames:", "Frame Time:", "0", "-1", "3", "6", "1e308",
         "\u00b3", "\u0663", "\x00", "\t", "\r", "\n", "Xrotation", "Wposition", "1_0", "0x1f"]

word = st.one_of(st.sampled_from(NASTY), st.floats().map(repr), st.integers(-3, 30).map(str),
                 st.integers(-3, 30).map(str))
edit = st.tuples(st.sampled_from(["replace", "replace", "insert", "delete", "dup_line", "drop_line",
                                  "chars"]), st.integers(0, 10_000), word, st.text(max_size=3))


def mutate(text, edits):
    for kind, at, new, chars in edits:
        if kind in ("replace", "insert", "delete"):
            parts = re.split(r"(\s+)", text)  # words at even indices, whitespace at odd ones
            i = 2 * (at % ((len(parts) + 1) // 2))
            parts[i:i + (kind != "insert")] = [] if kind == "delete" else [new] + [" "] * (kind == "insert")
            text = "".join(parts)
        elif kind in ("dup_line", "drop_line"):
            lines = text.split("\n")
            i = at % len(lines)
            lines[i:i + 1] = [lines[i]] * 2 if kind == "dup_line" else []
            text = "\n".join(lines)
        else:
            i = at % (len(text) + 1)
            text = text[:i] + chars + text[i + 1:]
    return text


@settings(max_examples=600, deadline=None, derandomize=True)
@given(st.lists(edit, min_size=1, max_size=3))
def test_mutated_bvh_gives_a_clean_result_or_one_line(edits):
    text = mutate(SMALL, edits)
    try:
        b = parse_bvh(text, source="m.bvh")
    except BVHError as e:
        msg = str(e)
        assert re.fullmatch(r"m\.bvh:\d+: [^\n\r]+", msg), msg
        line = int(msg.split(":")[1])
        assert 1 <= line <= max(1, len(re.findall(r"\r\n|\r|\n", text)) + 1), msg
        return
    J, F = len(b.names), len(b.rotations)
    assert b.parents.shape == (J,) and b.offsets.shape == (J, 3) and len(b.channels) == J
    assert b.rotations.shape == (F, J, 4) and b.positions.shape == (F, J, 3)
    assert b.values.shape == (F, sum(len(c) for c in b.channels))
    for a in (b.offsets, b.rotations, b.positions, b.values):
        assert np.isfinite(a).all()
    np.testing.assert_allclose(np.linalg.norm(b.rotations, axis=-1), 1, atol=1e-9)
    assert b.frame_time > 0 and len(set(b.names)) == J
    assert all(0 <= p < j for j, p in enumerate(b.parents) if j)
