"""sar_addon.core.sequence: one window per gap, batched across gaps and sequences, then each gap again
between the first fill's frames; or with each key's window of the two gaps around it faded in,
or with the gaps around it, or gap after gap with the frames before each as context; the model's
output checked before it is used."""
import numpy as np
import pytest

from sar_addon.core import rotations as rot, sequence


class Recorder(sequence.SlerpModel):
    """SLERP, with every call's inputs kept and the generated hips lifted by the call's number,
    so that a later window's context shows which call made it."""

    graph_kinds = ("smoothing",)  # a key's pass: SLERP again, lifted by its call's number

    def __init__(self):
        super().__init__()
        self.calls, self.kinds = [], []

    def fill(self, rotations, root, known, graph, spacing=8, mirrored=True):
        self.calls.append((rotations.copy(), root.copy(), known.copy()))
        self.kinds.append((graph, mirrored))
        r, t = super().fill(rotations, root, known, graph, spacing)
        t = t.copy()
        t[~known] += np.float32(len(self.calls))
        return r, t


def chain(keys, seed=0, joints=3):
    rng = np.random.default_rng(seed)
    keys = np.asarray(keys)
    aa = rng.normal(0, 0.4, (len(keys), joints, 3)).astype(np.float32)
    return aa, rng.normal(0, 1, (len(keys), 3)).astype(np.float32), keys


def test_each_gap_sees_the_frames_before_it():
    model = Recorder()
    aa, root, at = chain([0, 5, 20, 22, 30])
    [(r, t)] = sequence.fill_chains(model, [(aa, root, at)], context=4, overlap=False, around=0)
    windows = [(0, 5), (2, 20), (17, 22), (19, 30)]  # (start, end): up to 4 known frames at the start
    assert [len(k[0]) for _, _, k in model.calls] == [e - s + 1 for s, e in windows]
    for (s, e), (_, t_in, known), g in zip(windows, model.calls, range(4)):
        a = at[g]
        np.testing.assert_array_equal(known[0], np.isin(np.arange(s, e + 1), list(range(s, a + 1)) + [e]))
        np.testing.assert_array_equal(t_in[0, :a - s + 1], t[s:a + 1])  # context = the fill so far
    np.testing.assert_array_equal(r[at], aa)  # keys come back as given
    np.testing.assert_array_equal(t[at], root)
    np.testing.assert_allclose(t[21], (t[20] + t[22]) / 2 + 3, atol=1e-5)  # the third call's


def test_context_one_fills_every_gap_on_its_own_and_batches_equal_gaps():
    model = Recorder()
    chains = [chain([0, 10, 20], seed=1), chain([0, 10, 20, 30], seed=2)]
    out = sequence.fill_chains(model, chains, context=1, overlap=False, around=0)
    assert len(model.calls) == 1  # every gap of both chains in one call
    assert model.calls[0][2].shape == (5, 11)
    for (aa, root, at), (r, t) in zip(chains, out):
        q = rot.aa_to_quat(r)
        for a, b in zip(at[:-1], at[1:]):  # SLERP between the two keys of each gap, alone
            w = (np.arange(a + 1, b) - a) / (b - a)
            qa, qb = rot.aa_to_quat(aa[list(at).index(a)]), rot.aa_to_quat(aa[list(at).index(b)])
            want = rot.quat_slerp(qa, qb, w[:, None])
            assert rot.quat_angle(q[a + 1:b], want).max() < 1e-4


def test_span_windows_hold_the_gaps_around_each_gap_and_keep_only_it():
    model = Recorder()
    model.max_frames = 36
    aa, root, at = chain([0, 10, 20, 30, 40, 60])
    [(r, t)] = sequence.fill_chains(model, [(aa, root, at)], span=3, overlap=False, around=0)
    # (first frame, known rows) per gap: a gap on either side, one at the first gap; for gap
    # 30..40, 20..60 would be 41 frames, so the window loses its last gap
    want = [(0, (0, 10, 20)), (0, (0, 10, 20, 30)), (10, (0, 10, 20, 30)), (20, (0, 10, 20)),
            (30, (0, 10, 30))]
    got = []
    for _, t_in, known in model.calls:
        for j in range(len(known)):
            rows = tuple(int(i) for i in np.flatnonzero(known[j]))
            first = [k for k in at if np.array_equal(t_in[j, 0], root[list(at).index(k)])][0]
            np.testing.assert_array_equal(t_in[j, list(rows)], root[np.searchsorted(at, first + np.array(rows))])
            got.append((int(first), rows))
    assert sorted(got) == sorted(want)
    for a, b in zip(at[:-1], at[1:]):  # each gap is SLERP between its own keys
        ka, kb = list(at).index(a), list(at).index(b)
        w = (np.arange(a + 1, b) - a) / (b - a)
        want_q = rot.quat_slerp(rot.aa_to_quat(aa[ka]), rot.aa_to_quat(aa[kb]), w[:, None])
        assert rot.quat_angle(rot.aa_to_quat(r[a + 1:b]), want_q).max() < 1e-4
    np.testing.assert_array_equal(t[at], root)
    with pytest.raises(sequence.FillError, match="span must be an odd number"):
        sequence.fill_chains(model, [(aa, root, at)], span=2, overlap=False, around=0)


def faded_lift(at, reach):
    """The Recorder's hips lift over frames 0..at[-1]: 1 from the gaps' windows, up to 2 near the
    interior keys, cos^2 down to 1 at `reach` frames from them; 0 on the keys."""
    w = lambda d: np.cos(0.5 * np.pi * min(d / reach, 1.0)) ** 2
    lift = np.ones(at[-1] + 1)
    for key in at[1:-1]:
        for d in range(1, int(np.ceil(reach))):
            lift[key - d] = lift[key + d] = 1 + w(d)
    lift[at] = 0
    return lift


def test_a_keys_window_fades_out_over_fade_frames_on_long_gaps():
    aa, root, at = chain([0, 30, 60])
    [(r, t)] = sequence.fill_chains(Recorder(), [(aa, root, at)], overlap=True, around=0)
    lerp = np.concatenate([root[g] + (root[g + 1] - root[g]) * np.arange(30)[:, None] / 30
                           for g in range(2)] + [root[2:]])
    lift = faded_lift(at, sequence.FADE)
    np.testing.assert_allclose(t, lerp + lift[:, None], atol=1e-5)
    assert lift[30 - int(sequence.FADE)] == lift[30 + int(sequence.FADE)] == 1 < lift[29]


def test_each_key_between_two_gaps_gets_their_window_faded_in_near_it():
    model = Recorder()  # gaps' windows lift their hips by 1, the keys' windows by 2
    aa, root, at = chain([0, 10, 20, 30])
    [(r, t)] = sequence.fill_chains(model, [(aa, root, at)], overlap=True, around=0)
    assert [c[2].shape for c in model.calls] == [(3, 11), (2, 21)]
    assert model.kinds == [("pipeline", True), ("smoothing", False)]  # the key pass, once
    for j, first in enumerate((0, 10)):  # the keys at 10 and 20: from the key before to the key after
        np.testing.assert_array_equal(np.flatnonzero(model.calls[1][2][j]), [0, 10, 20])
        np.testing.assert_array_equal(model.calls[1][1][j, [0, 10, 20]], root[[first // 10, first // 10 + 1, first // 10 + 2]])
        # the key's pass reads the gaps' own fills (SLERP lifted by 1), not the other key's fade
        lerp2 = [root[first // 10 + g] + (root[first // 10 + g + 1] - root[first // 10 + g]) * np.arange(1, 10)[:, None] / 10
                 for g in (0, 1)]
        np.testing.assert_allclose(model.calls[1][1][j, 1:10], lerp2[0] + 1, atol=1e-5)
        np.testing.assert_allclose(model.calls[1][1][j, 11:20], lerp2[1] + 1, atol=1e-5)
    lerp = np.concatenate([root[g] + (root[g + 1] - root[g]) * np.arange(10)[:, None] / 10
                           for g in range(3)] + [root[3:]])
    np.testing.assert_allclose(t, lerp + faded_lift(at, min(10 / 2, sequence.FADE))[:, None], atol=1e-5)
    assert sequence.FADE >= 5  # a 10-frame gap's fade: half of it, to the fill's own at frame 15
    q = rot.aa_to_quat(r)  # SLERP's key windows are its gaps' own fills
    for g in range(3):
        want = rot.quat_slerp(rot.aa_to_quat(aa[g]), rot.aa_to_quat(aa[g + 1]), (np.arange(1, 10) / 10)[:, None])
        assert rot.quat_angle(q[at[g] + 1:at[g + 1]], want).max() < 1e-4
    model = Recorder()
    model.max_frames = 20  # the two gaps around a key do not fit one window: no key windows
    sequence.fill_chains(model, [(aa, root, at)], overlap=True, around=0)
    assert len(model.calls) == 1
    with pytest.raises(sequence.FillError, match="overlap and around need one gap per window"):
        sequence.fill_chains(model, [(aa, root, at)], span=3, overlap=True, around=0)


def test_a_second_pass_fills_each_gap_again_between_the_first_fills_frames():
    model = Recorder()  # each call lifts its generated hips by its number
    model.max_frames = 18
    aa, root, at = chain([0, 10, 20, 30, 45])
    [(r, t)] = sequence.fill_chains(model, [(aa, root, at)], overlap=False, around=3)
    frames = np.arange(46)
    lerp = np.stack([np.interp(frames, at, root[:, i]) for i in range(3)], -1)
    lift = lambda *parts: np.where(np.isin(frames, at), 0.0, np.select(
        [(frames > a) & (frames < b) for a, b, _ in parts], [n for *_, n in parts]))[:, None]
    first = lerp + lift((0, 30, 1), (30, 45, 2))  # the 10-frame gaps in one call, then the 15-frame one
    # each gap's second window, (first frame, known rows): 3 frames of the first fill on either
    # side but none before frame 0 or past the last key, and 28..45, not 27..45, within 18 frames
    windows = {3: [(0, (0, 10, 11, 12, 13))], 4: [(7, (0, 1, 2, 3, 13, 14, 15, 16)),
                                                  (17, (0, 1, 2, 3, 13, 14, 15, 16))],
               5: [(28, (0, 1, 2, 17))]}
    assert len(model.calls) == 5
    # the first pass runs once where a second one follows (here, every gap), which is mirrored
    assert model.kinds == [("pipeline", False)] * 2 + [("pipeline", True)] * 3
    for call, members in windows.items():
        _, t_in, known = model.calls[call - 1]
        for j, (s, rows) in enumerate(members):
            np.testing.assert_array_equal(np.flatnonzero(known[j]), rows)
            np.testing.assert_allclose(t_in[j], first[s:s + rows[-1] + 1], atol=1e-5)
    np.testing.assert_allclose(t, lerp + lift((0, 10, 3), (10, 30, 4), (30, 45, 5)), atol=1e-5)
    np.testing.assert_array_equal(r[at], aa)
    model = Recorder()  # a lone gap has no second window: its one pass is mirror-averaged
    sequence.fill_chains(model, [chain([0, 10])], overlap=False, around=3)
    assert model.kinds == [("pipeline", True)]
    with pytest.raises(sequence.FillError, match="overlap and around need one gap per window"):
        sequence.fill_chains(model, [(aa, root, at)], overlap=False, around=3, context=4)


def test_neighbouring_keys_need_no_window():
    model = Recorder()
    aa, root, at = chain([0, 1, 9])
    [(r, t)] = sequence.fill_chains(model, [(aa, root, at)], overlap=True, around=0)
    assert len(model.calls) == 1 and model.calls[0][2].shape == (1, 9)  # frames 1..9 only
    model = Recorder()  # the second pass's window of gap 1..9 holds frame 0 too
    sequence.fill_chains(model, [(aa, root, at)])
    assert [c[2].shape for c in model.calls] == [(1, 9), (1, 10)]


class Broken(sequence.SlerpModel):
    path = "broken.pt"

    def __init__(self, how):
        super().__init__()
        self.how = how

    def fill(self, rotations, root, known, graph, spacing=8, mirrored=True):
        r, t = super().fill(rotations, root, known, graph, spacing)
        if self.how == "short":
            return r[:, :-1], t[:, :-1]
        r, t = r.copy(), t.copy()
        if self.how == "nan":
            r[0, 2, 0, 0] = np.nan
        elif self.how == "huge":
            t[0, 2] = 1e30
        return r, t


@pytest.mark.parametrize("how,message", [
    ("short", r"model file broken.pt returned shapes \(1, 10, 3, 3\).*not \(1, 11, 3, 3\)"),
    ("nan", "model file broken.pt returned NaN or infinite rotations"),
    ("huge", "model file broken.pt returned a hip 1e\\+30 m away from every key"),
])
def test_bad_model_output_is_refused_naming_the_model(how, message):
    with pytest.raises(sequence.FillError, match=message):
        sequence.fill_chains(Broken(how), [chain([0, 10])])


def test_model_grid_and_resample():
    np.testing.assert_array_equal(sequence.model_grid(np.array([1, 25, 49]), 30 / 24), [0, 30, 60])
    with pytest.raises(sequence.FillError, match="keys at frames 10 and 11 are closer than one model frame"):
        sequence.model_grid(np.array([1, 10, 11]), 0.4)
    aa, root, _ = chain([0, 1, 2])
    q, t = sequence.resample(aa, root, np.array([0.0, 1.0, 1.5, 2.0]))
    assert rot.quat_angle(q[[0, 1, 3]], rot.aa_to_quat(aa)).max() < 1e-6
    np.testing.assert_allclose(t[2], (root[1] + root[2]) / 2, atol=1e-6)
    mid = rot.quat_slerp(rot.aa_to_quat(aa[1]), rot.aa_to_quat(aa[2]), np.array([[0.5]]))
    assert rot.quat_angle(q[2], mid[0]).max() < 1e-6
