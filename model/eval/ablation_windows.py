"""Windowings of a sequence fill that lost to the add-on's (sar_addon.core.sequence: a window per
gap, then each gap again between the first fill's frames) and that `build.py eval` still reports
as rows of docs/RESULTS.md: each key between two gaps getting a window of both (`overlap`), where
the graph's last pass, the one that sees every frame, runs again over the gaps' fills (KEY_PASS:
SAR's smoothing stage) and is faded in near the key; the frames just before a gap (the previous
gap's fill) as known context, the gaps then running left to right (`context`); or a window
holding the gaps on either side of its own (`span`). None of them has a second pass.
"""
import numpy as np

from sar_addon.core import rotations as rot
from sar_addon.core.errors import FillError
from sar_addon.core.models import DEFAULT_GRAPH, KINDS
from sar_addon.core.sequence import trimmed, batches, call

FADE = 7.0     # model frames from the key over which the key's window fades out
# A graph's pass over a key's window: SAR's smoothing stage over the gaps' fills, or the
# BERT-like model's one pass; the other graphs have no pass that sees the whole window.
KEY_PASS = {"pipeline": "smoothing", "pairs": "smoothing", "parallel": "parallel"}
# The key pass runs once, not also on its mirror image (the gaps' windows do both): on a long
# fill the mirror image's second pass cost more than the 2-second target allowed.
KEY_MIRRORED = False


def _window(at, g, context, span, max_frames):
    """The window that fills gap g of a chain with keys `at`: (first frame, known rows from it,
    the gap's key rows). It holds the `span` gaps centred on g (fewer at the chain's ends or
    where they would exceed max_frames), or gap g after `context` known frames."""
    if context > 1:
        s = max(0, at[g] - (context - 1))
        return s, tuple(range(at[g] - s + 1)) + (at[g + 1] - s,), (at[g] - s, at[g + 1] - s)
    lo, hi = trimmed(max(0, g - span // 2), min(len(at) - 1, g + 1 + span // 2), g, g + 1,
                      lambda lo, hi: at[hi] - at[lo] >= max_frames)
    s = at[lo]
    return s, tuple(int(a - s) for a in at[lo:hi + 1]), (at[g] - s, at[g + 1] - s)


def _fade_in(out, s, rows, rotations, root, fade):
    """Fade a key's window (first frame s, known rows (0, key, end)) into the chain's fill `out`:
    its own at the key, cos^2 down to the fill `fade` frames from the key, or half the gap where
    that is shorter. A fade in frames, not in shares of the gap, is as gentle on short gaps."""
    f = np.arange(1, rows[2])
    f = f[f != rows[1]]
    reach = np.minimum(np.where(f < rows[1], rows[1], rows[2] - rows[1]) / 2, fade)
    w = np.cos(0.5 * np.pi * np.minimum(np.abs(f - rows[1]) / reach, 1.0)) ** 2
    f, w = f[w > 0], w[w > 0]
    q = rot.quat_slerp(rot.aa_to_quat(out[0][s + f]), rot.aa_to_quat(rotations[f]), w[:, None])
    out[0][s + f] = rot.quat_to_aa(q)
    out[1][s + f] = (1 - w[:, None]) * out[1][s + f] + w[:, None] * root[f]


def fill_ablation(model, chains, *, graph=DEFAULT_GRAPH, spacing=8, context=1, span=1,
                  overlap=False):
    """Each chain's gaps filled as sequence.fill_chains takes them, (rotations (K, J, 3), root
    (K, 3), at (K,)), but in the windows of `span` gaps centred on each (odd; only the gap
    itself is kept), or, with `context` > 1, each gap alone after up to `context` known frames
    ending at its first key (the previous gaps' fill, gap after gap); with `overlap` (one gap per
    window), each key between two gaps that fit one window together gets their window, the
    graph's KEY_PASS over their fills, faded in near the key (FADE); models without that pass
    skip it. Every window is mirror-averaged. Returns what fill_chains returns."""
    if graph not in KINDS:
        raise FillError(f"graph must be one of {', '.join(KINDS)}, not {graph!r}")
    if context < 1:
        raise FillError(f"context must be at least the gap's own key (1), not {context}")
    if span < 1 or span % 2 == 0 or (span > 1 and context > 1):
        raise FillError(f"span must be an odd number of gaps, and 1 with context, not {span}")
    if overlap and (span > 1 or context > 1):
        raise FillError(f"overlap needs one gap per window without context, not span {span} "
                        f"and context {context}")
    outs = []
    for aa, root, at in chains:
        r = np.zeros((at[-1] + 1,) + aa.shape[1:], dtype=np.float32)
        t = np.zeros((at[-1] + 1, 3), dtype=np.float32)
        r[at], t[at] = aa, root
        outs.append((r, t))
    gaps = [(c, g) for c, (_, _, at) in enumerate(chains) for g in range(len(at) - 1)
            if at[g + 1] - at[g] > 1]
    if context == 1:
        waves = [gaps]  # independent windows: all in one pass
    else:  # each gap waits for the one before it
        depth = max((g for _, g in gaps), default=-1) + 1
        waves = [[(c, g) for c, g in gaps if g == w] for w in range(depth)]
    for wave in waves:
        windows = [(c, *_window(chains[c][2], g, context, span, model.max_frames)) for c, g in wave]
        for members in batches(windows):
            r_out, t_out = call(model, outs, [m[:3] for m in members], graph, spacing)
            for j, (c, s, _, (a, b)) in enumerate(members):
                outs[c][0][s + a + 1:s + b] = r_out[j, a + 1:b]
                outs[c][1][s + a + 1:s + b] = t_out[j, a + 1:b]
    key_pass = KEY_PASS.get(graph) if overlap else None
    if key_pass not in getattr(model, "graph_kinds", ()):
        return [(r.astype(np.float64), t.astype(np.float64)) for r, t in outs]
    keyed = []  # a key's window: (chain, window start, (0, key, end) rows, unused)
    for c, (_, _, at) in enumerate(chains):
        for g in range(1, len(at) - 1):
            a, k, b = at[g - 1], at[g], at[g + 1]
            if k - a > 1 and b - k > 1 and b - a < model.max_frames:
                keyed.append((c, int(a), (0, int(k - a), int(b - a)), None))
    fills = [(r.copy(), t.copy()) for r, t in outs]
    for members in batches(keyed):  # the fades of two keys never meet
        r_out, t_out = call(model, fills, [m[:3] for m in members], key_pass, spacing, KEY_MIRRORED)
        for j, (c, s, rows, _) in enumerate(members):
            _fade_in(outs[c], s, rows, r_out[j], t_out[j], FADE)
    return [(r.astype(np.float64), t.astype(np.float64)) for r, t in outs]
