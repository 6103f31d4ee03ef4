"""SAR dependency graphs and the Flexible Dependency Attention Mask (paper 3.1, 3.2.2).

A graph over an N-frame window is (order, deps): `order` lists every frame, the known ones first
(ascending), then the generated ones in a topological order; deps[t] lists the frames frame t is
conditioned on (sorted). `stage[t]` is for reporting only. Everything here is TorchScript-scriptable
because the exported model builds the graph from the `known` flags at run time, so the code avoids
sets, recursion, closures and comprehension filters, and reuses lists with .clear(): TorchScript's
optimised graph shares an empty-list literal assigned inside a loop's if-branch across calls.
"""
from typing import List, Optional, Tuple

import torch
from torch import Tensor

from model.net.network import partly
from sar_addon.core.models import GRAPHS

KINDS = GRAPHS  # the built-in kinds; build_graph's error repeats them (TorchScript reads no globals)


def smooths(kind: str) -> bool:
    """"pipeline" and "pairs" add the parallel smoothing pass (run by the network, not part of the
    graph)."""
    return kind == "pipeline" or kind == "pairs"


def lag(kind: str) -> int:
    """Positions along the order from the row to the frame it predicts: "pairs" generates two
    frames a step, so the row two back predicts each (FDAM)."""
    return 2 if kind == "pairs" else 1


def _known_deps(known: List[bool]) -> Tuple[List[int], List[List[int]], List[int], List[int]]:
    """Known frames, deps (known frame k_i -> k_0..k_{i-1}, others empty), order and stage so far."""
    ks: List[int] = []
    deps: List[List[int]] = []
    for t in range(len(known)):
        d: List[int] = []
        if known[t]:
            d = ks.copy()
            ks.append(t)
        deps.append(d)
    if len(ks) == 0:
        raise ValueError("graph: no known frame in `known`; mark at least one frame as known")
    return ks, deps, ks.copy(), [0 for _ in range(len(known))]


def _joined(a: List[int], b: List[int]) -> List[int]:
    out = a + b
    out.sort()
    return out


def _split(a: int, b: int, spacing: int, ratio: int) -> List[int]:
    """Evenly spaced keyframes strictly inside (a, b); long intervals use a coarser spacing * ratio**L.

    Positions are a + round(i * (b - a) / (n + 1)) with halves rounded up (integer maths, so eager
    and TorchScript agree)."""
    length = b - a
    s = spacing
    while length > s * ratio:
        s *= ratio
    n = (length + s - 1) // s - 1
    return [a + (2 * i * length + n + 1) // (2 * (n + 1)) for i in range(1, n + 1)]


def _pipeline(known: List[bool], spacing: int, keyframes: Optional[List[int]],
              ratio: int) -> Tuple[List[int], List[List[int]], List[int]]:
    if spacing < 1 or ratio < 2:
        raise ValueError("pipeline graph: need spacing >= 1 and level_ratio >= 2, got "
                         + str(spacing) + " and " + str(ratio))
    n = len(known)
    ks, deps, order, stage = _known_deps(known)
    anchor = known.copy()
    level: List[int] = []  # the explicit keyframes, if any, are level 1
    if keyframes is not None:
        for k in keyframes:
            if 0 <= k < n and not anchor[k]:
                anchor[k] = True
                level.append(k)
    coarser: List[int] = []
    depth = 0
    while True:  # stage 1: each level splits every interval between adjacent anchors
        if len(level) == 0:
            prev = -1
            for t in range(n):
                if anchor[t]:
                    if prev >= 0:
                        level.extend(_split(prev, t, spacing, ratio))
                    prev = t
            if len(level) == 0:
                break
        depth += 1
        level.sort()
        for k in level:
            deps[k] = _joined(ks, coarser)
            stage[k] = depth
            order.append(k)
            anchor[k] = True
        coarser = coarser + level
        level.clear()
    # stage 2: frame by frame, left to right. Each frame also sees the frames generated before it
    # in earlier sub-intervals (the paper's runs see only their own): a run that starts at a
    # keyframe without the frames that led into it cannot know the speed there, and pops.
    earlier: List[int] = []
    run_len = 0
    for t in range(n):
        if anchor[t]:
            run_len = 0
        else:
            deps[t] = _joined(_joined(ks, coarser), earlier)
            earlier.append(t)
            run_len += 1
            stage[t] = depth + run_len
            order.append(t)
    return order, deps, stage


def _pairs(known: List[bool], spacing: int, keyframes: Optional[List[int]],
           ratio: int) -> Tuple[List[int], List[List[int]], List[int]]:
    """The pipeline's order, generated two frames a step: the generated frames pair up in
    order, and the second of each pair does not see the first, which is made in the same step."""
    order, deps, stage = _pipeline(known, spacing, keyframes, ratio)
    nk = 0
    for k in known:
        if k:
            nk += 1
    for i in range(nk + 1, len(order), 2):
        before = order[i - 1]
        d: List[int] = []
        for j in deps[order[i]]:
            if j != before:
                d.append(j)
        deps[order[i]] = d
    return order, deps, stage


def _binary(known: List[bool]) -> Tuple[List[int], List[List[int]], List[int]]:
    """Bisection; virtual bounds -1 and N make it also fill frames outside the known span."""
    n = len(known)
    ks, deps, order, stage = _known_deps(known)
    avail = known.copy()
    earlier: List[int] = []
    level: List[int] = []
    depth = 0
    while True:
        depth += 1
        level.clear()
        prev = -1
        for t in range(n + 1):
            if t == n or avail[t]:
                if t - prev > 1:
                    level.append((prev + t) // 2)
                prev = t
        if len(level) == 0:
            break
        for m in level:
            deps[m] = _joined(ks, earlier)
            stage[m] = depth
            avail[m] = True
            order.append(m)
        earlier = earlier + level
    return order, deps, stage


def _ar(known: List[bool]) -> Tuple[List[int], List[List[int]], List[int]]:
    ks, deps, order, stage = _known_deps(known)
    earlier: List[int] = []
    for t in range(len(known)):
        if not known[t]:
            deps[t] = _joined(ks, earlier)
            stage[t] = 1
            order.append(t)
            earlier.append(t)
    return order, deps, stage


def build_graph(known: List[bool], kind: str, spacing: int = 8, keyframes: Optional[List[int]] = None,
                level_ratio: int = 4) -> Tuple[List[int], List[List[int]], List[int]]:
    """(order, deps, stage) of a built-in kind (KINDS).

    pipeline: `keyframes` (window frames) replace the automatic level 1, finer levels still refine
    them; frames before the first / after the last anchor run frame by frame too. Its stage is the
    keyframe level, or L + (index in its frame-by-frame run, from 1) after L keyframe levels."""
    if kind == "pipeline" or kind == "pipeline_nosmooth":
        return _pipeline(known, spacing, keyframes, level_ratio)
    if kind == "pairs":
        return _pairs(known, spacing, keyframes, level_ratio)
    if kind == "binary":
        return _binary(known)
    if kind == "ar":
        return _ar(known)
    raise ValueError("build_graph: unknown kind '" + kind + "'; use one of pipeline, pipeline_nosmooth, pairs, binary, ar")


def lone_frames(known: Tensor) -> Tensor:
    """(B, N) bool: the frames where some joint is known alone, not on the frame before or after
    and not as part of a whole pose (known (B, N, J + 1)): staggered keys and pins. The pipeline
    generates them first, as its level-1 keyframes, so that every frame of their gap sees what
    is known there; a part known on a run of frames (kept as it is) is generated in the usual
    order, each of its frames seeing the ones before."""
    part = partly(known)
    edge = torch.zeros_like(part[:, :1])
    before = torch.cat([edge, part[:, :-1]], 1)
    after = torch.cat([part[:, 1:], edge], 1)
    return (part & ~before & ~after).any(-1)


def _topo(deps: List[List[int]], first: List[int]) -> List[int]:
    """Kahn's sort with ties broken by ascending frame; `first` is placed up front, its deps ignored.
    Returns fewer than N frames when the rest lie on or behind a cycle."""
    n = len(deps)
    done = [False for _ in range(n)]
    for k in first:
        done[k] = True
    waiting = [0 for _ in range(n)]
    users: List[List[int]] = [first[:0] for _ in range(n)]
    ready: List[int] = []
    for t in range(n):
        if not done[t]:
            for j in deps[t]:
                if not done[j]:
                    waiting[t] += 1
                    users[j].append(t)
            if waiting[t] == 0:
                ready.append(t)
    order = first.copy()
    while len(ready) > 0:
        ready.sort()
        t = ready.pop(0)
        order.append(t)
        for u in users[t]:
            waiting[u] -= 1
            if waiting[u] == 0:
                ready.append(u)
    return order


def _check_deps(n: int, deps: List[List[int]], who: str):
    if len(deps) != n:
        raise ValueError(who + ": deps has " + str(len(deps)) + " entries for " + str(n) + " frames")
    for t in range(n):
        for j in deps[t]:
            if j == t:
                raise ValueError(who + ": frame " + str(t) + " depends on itself")
            if j < 0 or j >= n:
                raise ValueError(who + ": frame " + str(t) + " depends on frame " + str(j)
                                 + ", out of range 0.." + str(n - 1))


def custom_graph(known: List[bool], deps: List[List[int]]) -> Tuple[List[int], List[List[int]], List[int]]:
    """A user DAG for the generated frames (known frames' deps are rebuilt), sorted topologically."""
    n = len(known)
    _check_deps(n, deps, "custom_graph")
    ks, out, order, stage = _known_deps(known)
    for t in range(n):
        if not known[t]:
            for j in deps[t]:
                if j not in out[t]:
                    out[t].append(j)
            out[t].sort()
            if len(out[t]) == 0:
                raise ValueError("custom_graph: generated frame " + str(t) + " depends on nothing")
            stage[t] = 1
    order = _topo(out, ks)
    if len(order) < n:
        raise ValueError("custom_graph: the dependencies contain a cycle; "
                         + str(n - len(order)) + " frames can never be generated")
    return order, out, stage


def check_graph(known: List[bool], order: List[int], deps: List[List[int]]):
    """Raise ValueError naming the first problem that would make (order, deps) unusable."""
    n = len(known)
    _check_deps(n, deps, "check_graph")
    if len(_topo(deps, [])) < n:
        raise ValueError("check_graph: the dependencies contain a cycle")
    seen = [0 for _ in range(n)]
    for t in order:
        if t < 0 or t >= n:
            raise ValueError("check_graph: order holds frame " + str(t) + ", out of range 0.." + str(n - 1))
        seen[t] += 1
    for t in range(n):
        if seen[t] != 1:
            raise ValueError("check_graph: frame " + str(t) + " appears " + str(seen[t])
                             + " times in order; each frame must appear exactly once")
    nk = len(_known_deps(known)[0])
    pos = [0 for _ in range(n)]
    for i in range(n):
        pos[order[i]] = i
        if known[order[i]] != (i < nk):
            raise ValueError("check_graph: known frames must come first in order; frame "
                             + str(order[i]) + " is at position " + str(i))
    for t in range(n):
        for j in deps[t]:
            if pos[j] > pos[t]:
                raise ValueError("check_graph: order is not topological; frame " + str(t)
                                 + " comes before its dependency " + str(j))
        if pos[t] > 0 and len(deps[t]) == 0:
            raise ValueError("check_graph: frame " + str(t) + " depends on nothing; its FDAM row would be empty")


def adjacency(deps: List[List[int]]) -> Tensor:
    """(N, N) bool, A[i, j] = frame i depends on frame j (information flows along edge j -> i)."""
    n = len(deps)
    rows: List[int] = []
    cols: List[int] = []
    for t in range(n):
        for j in deps[t]:
            rows.append(t)
            cols.append(j)
    a = torch.zeros((n, n), dtype=torch.bool)
    a[torch.tensor(rows, dtype=torch.long), torch.tensor(cols, dtype=torch.long)] = True
    return a


def fdam(order: List[int], deps: List[List[int]], lag: int = 1, known: int = 0
         ) -> Tuple[Tensor, Tensor]:
    """FDAM (N, N) bool and target (N,) long: the output at position order[i-lag] predicts order[i].

    "Shuffled, transposed adjacency": with Adj[j, i] = 1 for each edge j -> i (i depends on j),
    FDAM[order[i-1]] = Adj^T[order[i]] = adjacency(deps)[order[i]] for i >= 1, i.e. each row of Adj^T
    moves up one step along `order` (`lag` steps for a graph that makes `lag` frames a step). The
    last `lag` positions predict nothing (target = itself); each attends to its own frame and the
    frames before it in the order, all of them there when the generation feeds it (later rows
    may attend to it), so "ar" with only frame 0 known gives exactly the causal mask
    tril(ones(N, N)). So does a row that predicts one of the `known` frames that lead the order:
    the generation feeds such rows before the rest (with two frames a step, a known frame's
    dependencies would reach one row past its row)."""
    n = len(order)
    if len(deps) != n:
        raise ValueError("fdam: order has " + str(n) + " frames but deps has " + str(len(deps)))
    idx = torch.tensor(order, dtype=torch.long)
    mask = torch.zeros((n, n), dtype=torch.bool)
    mask[idx[:-lag]] = adjacency(deps)[idx[lag:]]
    for p in range(n):
        if p >= n - lag or p + lag < known:
            mask[order[p]] = False
            mask[order[p], idx[:p + 1]] = True
    target = torch.arange(n, dtype=torch.long)
    target[idx[:-lag]] = idx[lag:]
    return mask, target
