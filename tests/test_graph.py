import pytest
import torch

from model.net.graph import (KINDS, adjacency, build_graph, check_graph, custom_graph, fdam,
                         smooths)


pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated")


def mask_of(n, frames):
    return [t in frames for t in range(n)]


# (N, known frames): two ends, several keyframes, 10 context frames + end, frames outside the span.
CASES = [(3, {0, 2}), (31, {0, 30}), (200, {0, 199}), (61, {0, 7, 20, 45, 60}),
         (40, set(range(10)) | {39}), (40, {5, 30}), (17, {0}), (4, {1}), (1, {0})]


def paper31(spacing=10):
    return build_graph(mask_of(31, {0, 30}), "pipeline", spacing, [1, 9, 19, 29])


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n,ks", CASES)
def test_every_kind_gives_a_valid_graph(kind, n, ks):
    known = mask_of(n, ks)
    order, deps, stage = build_graph(known, kind)
    check_graph(known, order, deps)
    assert sorted(order) == list(range(n))
    pos = {t: i for i, t in enumerate(order)}
    assert all(pos[j] < pos[t] for t in range(n) for j in deps[t])
    kl = sorted(ks)
    assert order[:len(kl)] == kl
    for i, k in enumerate(kl):
        assert deps[k] == kl[:i] and stage[k] == 0
    for t in set(range(n)) - ks:
        assert set(kl) <= set(deps[t]) and stage[t] >= 1


def test_pipeline_paper_keyframes_by_hand():
    order, deps, stage = paper31()
    assert order == [0, 30, 1, 9, 19, 29] + list(range(2, 9)) + list(range(10, 19)) + list(range(20, 29))
    assert deps[0] == [] and deps[30] == [0]
    assert deps[1] == deps[9] == deps[29] == [0, 30]
    assert deps[2] == [0, 1, 9, 19, 29, 30]
    assert deps[10] == [0, 1] + list(range(2, 9)) + [9, 19, 29, 30]  # sees the run into frame 9
    assert deps[14] == [0, 1] + list(range(2, 9)) + [9, 10, 11, 12, 13, 19, 29, 30]
    assert deps[28] == sorted({0, 1, 9, 19, 29, 30} | set(range(2, 9)) | set(range(10, 19))
                              | set(range(20, 28)))
    assert [stage[t] for t in (0, 1, 9, 2, 8, 10, 18, 28)] == [0, 1, 1, 2, 8, 2, 10, 10]
    assert smooths("pipeline") and not smooths("pipeline_nosmooth")
    assert build_graph(mask_of(31, {0, 30}), "pipeline_nosmooth", 10, [1, 9, 19, 29]) == paper31()


def test_explicit_keyframes_are_refined_and_bad_entries_ignored():
    # intervals 9-19 and 19-29 (length 10) exceed spacing 8 -> one level-2 keyframe each, mid-interval
    order, deps, stage = paper31(spacing=8)
    assert order[:8] == [0, 30, 1, 9, 19, 29, 14, 24]
    assert stage[14] == stage[24] == 2 and deps[14] == deps[24] == [0, 1, 9, 19, 29, 30]
    noisy = build_graph(mask_of(31, {0, 30}), "pipeline", 10, [29, 0, 40, -1, 9, 19, 1, 9])
    assert noisy == paper31()


def test_automatic_keyframes_hand_computed():
    # gap 0-20: n = ceil(20/8)-1 = 2 at round(6.67), round(13.33); gap 20-50: n = 3 at 20 + 7.5, 15, 22.5
    order, deps, stage = build_graph(mask_of(51, {0, 20, 50}), "pipeline")
    assert order[:8] == [0, 20, 50, 7, 13, 28, 35, 43]
    assert [stage[t] for t in order[3:8]] == [1] * 5 and stage[8] == 2 and stage[12] == 6  # 1 + run index
    assert deps[28] == [0, 20, 50] and deps[9] == [0, 1, 2, 3, 4, 5, 6, 7, 8, 13, 20, 28, 35, 43, 50]
    # 31 frames, spacing 8: n = 3 at 7.75 -> 8, 15.5 -> 16 (halves round up), 23.25 -> 23
    assert build_graph(mask_of(32, {0, 31}), "pipeline")[0][2:5] == [8, 16, 23]


def test_pairs_is_the_pipeline_two_frames_a_step():
    """The pipeline's order and dependencies, but the second of each pair of generated frames
    does not see the first; the row two places back predicts each frame."""
    known = mask_of(33, {0, 1, 32})  # three known frames: the pairs start at position 3
    order, deps, _ = build_graph(known, "pipeline")
    p_order, p_deps, _ = build_graph(known, "pairs")
    assert p_order == order
    for i, t in enumerate(order):
        blind = i >= 3 and (i - 3) % 2 == 1
        assert p_deps[t] == [j for j in deps[t] if not (blind and j == order[i - 1])]
        assert i < 3 or {0, 1, 32} <= set(p_deps[t])
    assert sum(order[i - 1] in deps[order[i]] for i in range(4, 33, 2)) > 10  # blind to a real dependency
    mask, target = fdam(p_order, p_deps, 2, 3)
    assert [int(target[order[i - 2]]) for i in range(2, 33)] == order[2:]
    assert all(bool(mask[order[i - 2], order[i - 1]]) != (i >= 3 and (i - 3) % 2 == 1)
               for i in range(3, 33) if order[i - 1] in deps[order[i]])


def test_long_gap_gets_several_keyframe_levels():
    order, deps, stage = build_graph(mask_of(241, {0, 240}), "pipeline")
    assert order[2] == 120 and stage[120] == 1  # 240 > 8 * 4**2 -> spacing 128 -> one at the middle
    assert order[3:9] == [30, 60, 90, 150, 180, 210] and all(stage[t] == 2 for t in order[3:9])
    assert deps[30] == [0, 120, 240]
    assert [t for t in range(31) if stage[t] == 3] == [8, 15, 23]  # 30-frame interval at spacing 8
    assert deps[8] == [0, 30, 60, 90, 120, 150, 180, 210, 240]
    keys = [t for t in range(241) if stage[t] <= 3]  # known frames and keyframes of all 3 levels
    assert max(b - a for a, b in zip(keys, keys[1:])) <= 8
    staged = [stage[t] for t in order]  # level by level, then frame by frame
    assert staged[:len(keys)] == sorted(staged[:len(keys)]) and min(staged[len(keys):]) == 4
    flat = build_graph(mask_of(241, {0, 240}), "pipeline", 8, None, 32)  # 240 <= 8 * 32: one level
    assert flat[0][2:5] == [8, 16, 24] and flat[2][8] == 1 and flat[2][9] == 2


def test_binary_and_ar_by_hand():
    order, deps, stage = build_graph(mask_of(8, {0, 7}), "binary")
    assert order == [0, 7, 3, 1, 5, 2, 4, 6]
    assert deps[3] == [0, 7] and deps[1] == deps[5] == [0, 3, 7] and deps[6] == [0, 1, 3, 5, 7]
    assert stage == [0, 2, 3, 1, 3, 2, 3, 0]
    order, deps, stage = build_graph(mask_of(5, {0, 4}), "ar")
    assert order == [0, 4, 1, 2, 3] and deps[3] == [0, 1, 2, 4] and stage == [0, 1, 1, 1, 0]


@pytest.mark.parametrize("n", [1, 2, 7, 33])
def test_fdam_ar_is_the_causal_mask(n):
    causal = torch.tril(torch.ones(n, n, dtype=torch.bool))
    mask, target = fdam(*build_graph(mask_of(n, {0}), "ar")[:2])
    assert torch.equal(mask, causal)
    assert target.tolist() == list(range(1, n)) + [n - 1]
    if n > 1:
        order, deps, _ = build_graph(mask_of(n, {0, n - 1}), "ar")
        mask, target = fdam(order, deps)
        idx = torch.tensor(order)
        assert torch.equal(mask[idx][:, idx], causal)
        assert target[idx].tolist() == order[1:] + [order[-1]]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n,ks", [(31, {0, 30}), (61, {0, 7, 20, 45, 60}), (40, {5, 30})])
def test_fdam_is_the_shuffled_transposed_adjacency(kind, n, ks):
    """A[i, j] = 1 iff frame i depends on frame j (= Adj^T for edges j -> i); FDAM row order[i-1] is
    A's row order[i], the last row is all True, and no row sees a frame not yet generated."""
    order, deps, _ = build_graph(mask_of(n, ks), kind)
    a = torch.zeros(n, n, dtype=torch.bool)
    for i in range(n):
        for j in deps[i]:
            a[i, j] = True
    assert torch.equal(adjacency(deps), a)
    mask, target = fdam(order, deps)
    for i in range(1, n):
        assert torch.equal(mask[order[i - 1]], a[order[i]])
        assert target[order[i - 1]] == order[i]
        assert set(torch.nonzero(mask[order[i - 1]]).flatten().tolist()) <= set(order[:i])
    assert mask[order[-1]].all() and target[order[-1]] == order[-1]
    assert mask.any(dim=1).all()


def test_scripted_matches_eager():
    s_build, s_fdam = torch.jit.script(build_graph), torch.jit.script(fdam)
    s_custom, s_check = torch.jit.script(custom_graph), torch.jit.script(check_graph)
    for n, ks in CASES + [(241, {0, 240})]:
        known = mask_of(n, ks)
        for kind in KINDS:
            g = build_graph(known, kind)
            for _ in range(3):  # TorchScript optimises after the first calls; state must not leak
                assert s_build(known, kind) == g
            assert all(torch.equal(x, y) for x, y in zip(s_fdam(g[0], g[1]), fdam(g[0], g[1])))
            s_check(known, g[0], g[1])
    assert s_build(mask_of(31, {0, 30}), "pipeline", 10, [1, 9, 19, 29], 4) == paper31()
    assert s_build(mask_of(51, {0, 20, 50}), "binary", 3, None, 2) == build_graph(mask_of(51, {0, 20, 50}), "binary")
    dag = [[], [0, 3], [1], [5], [2, 3], []]
    for _ in range(3):
        assert s_custom(mask_of(6, {0, 5}), dag) == custom_graph(mask_of(6, {0, 5}), dag)
    with pytest.raises(Exception, match="unknown kind"):
        s_build(mask_of(4, {0}), "spline")


def test_custom_graph_sorts_a_hand_dag():
    known = mask_of(6, {0, 5})
    order, deps, stage = custom_graph(known, [[3], [0, 3, 3], [1], [5], [3, 2], [1]])
    assert order == [0, 5, 3, 1, 2, 4]  # 3 is ready first; then 1; then 2; then 4
    assert deps == [[], [0, 3], [1], [5], [2, 3], [0]] and stage == [0, 1, 1, 1, 1, 0]
    check_graph(known, order, deps)
    with pytest.raises(ValueError, match="cycle"):
        custom_graph(known, [[], [2], [3], [1], [0], []])
    with pytest.raises(ValueError, match="generated frame 2 depends on nothing"):
        custom_graph(known, [[], [0], [], [0], [0], []])
    with pytest.raises(ValueError, match="frame 1 depends on itself"):
        custom_graph(known, [[], [1], [0], [0], [0], []])


def test_check_graph_rejects_bad_graphs():
    known = mask_of(4, {0, 3})
    good = ([0, 3, 1, 2], [[], [0, 3], [0, 1, 3], [0]])
    check_graph(known, *good)
    bad = [
        (good[0], [[], [0, 2], [0, 1], [0]], "cycle"),
        ([0, 3, 1], good[1], "frame 2 appears 0 times"),
        ([0, 3, 1, 1, 2], good[1], "frame 1 appears 2 times"),
        ([0, 3, 1, 9], good[1], "frame 9, out of range"),
        (good[0], [[], [1], [0], [0]], "frame 1 depends on itself"),
        (good[0], [[], [0, 4], [0], [0]], "frame 1 depends on frame 4, out of range"),
        ([0, 3, 2, 1], good[1], "not topological; frame 2 comes before its dependency 1"),
        ([0, 1, 3, 2], [[], [0], [0, 1, 3], [0]], "known frames must come first"),
        (good[0], [[], [0, 3], [], [0]], "frame 2 depends on nothing"),
        (good[0], good[1][:3], "deps has 3 entries for 4 frames"),
    ]
    for order, deps, message in bad:
        with pytest.raises(ValueError, match=message):
            check_graph(known, order, deps)


def test_build_graph_rejects_bad_arguments():
    with pytest.raises(ValueError, match="unknown kind 'spline'; use one of pipeline, pipeline_nosmooth, pairs, binary, ar"):
        build_graph(mask_of(4, {0}), "spline")
    with pytest.raises(ValueError, match="no known frame"):
        build_graph([False] * 5, "ar")
    with pytest.raises(ValueError, match="level_ratio >= 2"):
        build_graph(mask_of(9, {0, 8}), "pipeline", 8, None, 1)
