"""sar_addon.core.sequence: one window per gap, batched across gaps and sequences, then each gap again
between the first fill's frames; some gaps alone as a fill of all gives them; the model's output
checked before it is used."""
import numpy as np
import pytest

from recorder import Recorder, chain
from sar_addon.core import errors, models, rotations as rot, sequence


def test_without_a_second_pass_every_gap_is_filled_on_its_own_and_equal_gaps_batched():
    model = Recorder()
    chains = [chain([0, 10, 20], seed=1), chain([0, 10, 20, 30], seed=2)]
    out = sequence.fill_chains(model, chains, around=0)
    assert len(model.calls) == 1  # every gap of both chains in one call
    assert model.calls[0][2].shape == (5, 11)
    for (aa, root, at), (r, t) in zip(chains, out):
        q = rot.aa_to_quat(r)
        for a, b in zip(at[:-1], at[1:]):  # SLERP between the two keys of each gap, alone
            w = (np.arange(a + 1, b) - a) / (b - a)
            qa, qb = rot.aa_to_quat(aa[list(at).index(a)]), rot.aa_to_quat(aa[list(at).index(b)])
            want = rot.quat_slerp(qa, qb, w[:, None])
            assert rot.quat_angle(q[a + 1:b], want).max() < 1e-4


def test_a_second_pass_fills_each_gap_again_between_the_first_fills_frames():
    model = Recorder()  # each call lifts its generated hips by its number
    model.max_frames = 18
    aa, root, at = chain([0, 10, 20, 30, 45])
    [(r, t)] = sequence.fill_chains(model, [(aa, root, at)], around=3)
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
    assert model.kinds == [(models.DEFAULT_GRAPH, True)] * 5  # every pass mirror-averaged
    for call, members in windows.items():
        _, t_in, known = model.calls[call - 1]
        for j, (s, rows) in enumerate(members):
            np.testing.assert_array_equal(np.flatnonzero(known[j]), rows)
            np.testing.assert_allclose(t_in[j], first[s:s + rows[-1] + 1], atol=1e-5)
    # the second pass's near the keys, eased onto the first fill in the middle (ease_middle)
    second = lerp + lift((0, 10, 3), (10, 30, 4), (30, 45, 5))
    i = np.clip(np.searchsorted(at, frames, side="right") - 1, 0, len(at) - 2)
    x = np.clip((np.minimum(frames - at[i], at[i + 1] - frames) - sequence.MIDDLE[0])
                / sequence.MIDDLE[1], 0, 1)[:, None]
    w = x * x * (3 - 2 * x)
    assert w.max() > 0.1  # the 15-frame gap's middle leans on its first fill
    np.testing.assert_allclose(t, second + (first - second) * w, atol=1e-5)
    np.testing.assert_array_equal(r[at], aa)
    model = Recorder()  # a lone gap has no second window: its one pass is mirror-averaged
    sequence.fill_chains(model, [chain([0, 10])], around=3)
    assert model.kinds == [(models.DEFAULT_GRAPH, True)]


def test_a_long_gap_keeps_its_second_pass_near_the_keys_and_its_first_fill_in_the_middle():
    rng = np.random.default_rng(4)
    a, b = 10, 70
    first = [rng.normal(0, 0.5, (80, 3, 3)), rng.normal(0, 1, (80, 3))]
    second = [rng.normal(0, 0.5, (80, 3, 3)), rng.normal(0, 1, (80, 3))]
    out = [x.copy() for x in second]
    sequence.ease_middle(out, first, a, b)
    near, far = sequence.MIDDLE[0], sum(sequence.MIDDLE)
    t = np.arange(a + 1, b)
    d = np.minimum(t - a, b - t)
    for x, y in zip(out, second):  # near the keys, and outside the gap: the second pass's
        np.testing.assert_array_equal(x[t[d <= near]], y[t[d <= near]])
        np.testing.assert_array_equal(x[:a + 1], y[:a + 1])
        np.testing.assert_array_equal(x[b:], y[b:])
    mid = t[d >= far]
    assert len(mid) > 10
    np.testing.assert_allclose(rot.quat_angle(rot.aa_to_quat(out[0][mid]), rot.aa_to_quat(first[0][mid])),
                               0, atol=1e-6)
    np.testing.assert_allclose(out[1][mid], first[1][mid], atol=1e-12)
    ease = t[(d > near) & (d < far)]  # on the way from one to the other, ever nearer the first
    q1, q2, q = (rot.aa_to_quat(x[ease]) for x in (first[0], second[0], out[0]))
    np.testing.assert_allclose(rot.quat_angle(q, q2) + rot.quat_angle(q, q1), rot.quat_angle(q1, q2),
                               atol=1e-6)
    share = rot.quat_angle(q, q2) / rot.quat_angle(q1, q2)
    left = ease < (a + b) / 2
    assert (np.diff(share[left], axis=0) > 0).all() and (np.diff(share[~left], axis=0) < 0).all()


def test_neighbouring_keys_need_no_window():
    model = Recorder()
    aa, root, at = chain([0, 1, 9])
    [(r, t)] = sequence.fill_chains(model, [(aa, root, at)], around=0)
    assert len(model.calls) == 1 and model.calls[0][2].shape == (1, 9)  # frames 1..9 only
    model = Recorder()  # the second pass's window of gap 1..9 holds frame 0 too
    sequence.fill_chains(model, [(aa, root, at)])
    assert [c[2].shape for c in model.calls] == [(1, 9), (1, 10)]


def test_windows_of_one_length_share_a_call_whatever_their_known_rows():
    model = Recorder()
    sequence.fill_chains(model, [chain([0, 10, 20, 23, 33, 43])], around=3)
    # the first pass, shortest windows first; then the second: 20..23 within 17..26, the two
    # end gaps (14 frames each, 3 known frames on one side only) together, 10..20 and 23..33
    assert [c[2].shape for c in model.calls] == [(1, 4), (4, 11), (1, 10), (2, 14), (2, 17)]
    assert {tuple(np.flatnonzero(k)) for k in model.calls[3][2]} == {(0, 10, 11, 12, 13),
                                                                       (0, 1, 2, 3, 13)}


class Context(models.SlerpModel):
    """SLERP with the generated hips raised by a tenth of the window's mean known hips, so that
    a fill depends on the frames known around its gap; every window counted."""

    def __init__(self):
        super().__init__()
        self.windows = 0

    def fill(self, rotations, root, known, graph, spacing=8, mirrored=True):
        self.windows += len(known)
        r, t = super().fill(rotations, root, known, graph, spacing)
        lift = np.stack([root[b][known[b]].mean(0) for b in range(len(known))])[:, None]
        return r, np.where(known[..., None], t, t + np.float32(0.1) * lift)


def test_some_gaps_alone_get_what_a_fill_of_every_gap_gives_them():
    chains = [chain([0, 10, 20, 30, 45, 52, 60], seed=3), chain([0, 12, 24], seed=4)]
    full = sequence.fill_chains(Context(), chains, around=3)
    model = Context()
    part = sequence.fill_chains(model, chains, around=3, only=[[2, 3], []])
    for i in (0, 1):  # gaps 20..30 and 30..45, bit for bit
        np.testing.assert_array_equal(part[0][i][20:46], full[0][i][20:46])
    assert not np.array_equal(part[0][1][11:20], full[0][1][11:20])  # gap 1: its first pass only
    # the first pass of every gap (the second windows of gaps 2 and 3 read 3 frames into their
    # neighbours; the others are the context a range shows Foot Lock), those two second passes
    assert model.windows == 6 + 2 + 2
    [(r, t)] = sequence.fill_chains(Context(), chains[1:], around=0)  # a first fill alone
    np.testing.assert_array_equal(part[1][1], t)


class Broken(models.SlerpModel):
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
    with pytest.raises(errors.FillError, match=message):
        sequence.fill_chains(Broken(how), [chain([0, 10])])


def test_model_grid_and_resample():
    np.testing.assert_array_equal(sequence.model_grid(np.array([1, 25, 49]), 30 / 24), [0, 30, 60])
    with pytest.raises(errors.FillError, match="keys at frames 10 and 11 are closer than one model frame"):
        sequence.model_grid(np.array([1, 10, 11]), 0.4)
    aa, root, _ = chain([0, 1, 2])
    q, t = sequence.resample(aa, root, np.array([0.0, 1.0, 1.5, 2.0]))
    assert rot.quat_angle(q[[0, 1, 3]], rot.aa_to_quat(aa)).max() < 1e-6
    # between model frames the Catmull-Rom cubic, past the last frame along the line through
    # the last two: at 1.5, (-p0 + 9 p1 + 9 p2 - (2 p2 - p1)) / 16
    np.testing.assert_allclose(t[2], (-root[0] + 10 * root[1] + 7 * root[2]) / 16, atol=1e-6)
    k = rot.aa_to_quat(aa).astype(np.float64)  # (3, J, 4), each aligned with the one before
    for i in (1, 2):
        k[i] *= np.where((k[i] * k[i - 1]).sum(-1, keepdims=True) < 0, -1.0, 1.0)
    k[0] *= np.where((k[0] * k[1]).sum(-1, keepdims=True) < 0, -1.0, 1.0)
    want = rot.normalize((-k[0] + 10 * k[1] + 7 * k[2]) / 16)
    assert rot.quat_angle(q[2], want).max() < 1e-6


class _Calls:
    """A TorchScript model that notes each call's windows and thread: `calls` those of fill,
    `halves` those of fill_side (a lone window's two halves of the mirror average)."""

    def __init__(self, module):
        self.module, self.calls, self.halves = module, [], []

    def __getattr__(self, name):
        return getattr(self.module, name)

    def fill(self, rotations, *args):
        import threading
        self.calls.append((len(rotations), threading.current_thread().name))
        return self.module.fill(rotations, *args)

    def fill_side(self, rotations, *args):
        import threading
        self.halves.append((len(rotations), threading.current_thread().name))
        return self.module.fill_side(rotations, *args)


@pytest.mark.parametrize("mirrored", [True, False])
def test_a_call_shares_its_windows_out_over_workers_and_fills_them_as_one_call(mirrored):
    torch = pytest.importorskip("torch")
    model = models.load_model(models.DEFAULT_MODEL)
    rng = np.random.default_rng(3)
    aa = (rng.normal(size=(3, 20, 22, 3)) * 0.3).astype(np.float32)
    root = np.zeros((3, 20, 3), np.float32)
    root[..., 1], root[..., 0] = 0.9, np.linspace(0, 2, 20)
    known = np.zeros((3, 20), bool)
    known[:, [0, 19]] = True
    known[1, 7] = True
    threads = torch.get_num_threads()
    spy = models.TorchModel(_Calls(model.module), model.path)
    assert model.unmirrored
    spy.unmirrored = True  # read from the schema of fill, which the spy's lacks
    try:
        torch.set_num_threads(1)
        one = spy.fill(aa, root, known, "pipeline", 8, mirrored)
        assert spy.module.calls == [(3, spy.module.calls[0][1])]  # one worker: the call itself
        torch.set_num_threads(2)
        spy.module.calls.clear()
        spy.module.halves.clear()
        spy.windows.clear()  # not from the fills before
        split = spy.fill(aa, root, known, "pipeline", 8, mirrored)
        assert torch.get_num_threads() == 2  # given back
        spy.windows.clear()
        alone = spy.fill(aa[2:], root[2:], known[2:], "pipeline", 8, mirrored)
    finally:
        torch.set_num_threads(threads)
    # the lone window: its two halves side by side, or, not mirror-averaged, one call
    assert sorted(n for n, _ in spy.module.calls) == ([1, 2] if mirrored else [1, 1, 2])
    assert [n for n, _ in spy.module.halves] == ([1, 1] if mirrored else [])
    assert len({name for _, name in spy.module.halves}) == (2 if mirrored else 0)
    assert all(name.startswith("sar-fill") for n, name in spy.module.calls if n == 2)
    assert all(name.startswith("sar-fill") for _, name in spy.module.halves)
    for a, b in zip(one, split):
        np.testing.assert_allclose(b, a, atol=1e-5)
    for a, b in zip(alone, split):
        np.testing.assert_allclose(a[0], b[2], atol=1e-5)
    assert np.abs(split[0][:, 1:19] - aa[:, 1:19]).max() > 0.05  # it filled, not copied


def test_a_window_filled_before_is_not_filled_again():
    pytest.importorskip("torch")
    model = models.load_model(models.DEFAULT_MODEL)
    rng = np.random.default_rng(5)
    aa = (rng.normal(size=(3, 12, 22, 3)) * 0.3).astype(np.float32)
    root = np.zeros((3, 12, 3), np.float32)
    known = np.zeros((3, 12), bool)
    known[:, [0, 11]] = True
    spy = models.TorchModel(_Calls(model.module), model.path)
    spy.unmirrored = True
    first = spy.fill(aa, root, known, "pipeline", 8, True)
    windows = lambda: (sum(n for n, _ in spy.module.calls)  # over the workers' calls
                       + sum(n for n, _ in spy.module.halves) // 2)
    assert windows() == 3
    spy.module.calls.clear()
    spy.module.halves.clear()
    again = spy.fill(aa[[2, 0]], root[[2, 0]], known[[2, 0]], "pipeline", 8, True)
    assert windows() == 0
    np.testing.assert_array_equal(again[0], first[0][[2, 0]])
    aa[2, 11] += 0.1  # a key moved: that window is filled again, alone
    edited = spy.fill(aa, root, known, "pipeline", 8, True)
    assert windows() == 1
    np.testing.assert_array_equal(edited[0][:2], first[0][:2])
    assert np.abs(edited[0][2, 1:11] - first[0][2, 1:11]).max() > 1e-3
    spy.fill(aa[:1], root[:1], known[:1], "pipeline", 8, False)  # other options: filled anew
    assert windows() == 2
    assert len(spy.windows) <= models.WINDOWS


def test_a_scene_at_another_rate_plays_the_model_frames_through_a_cubic():
    """On the model's frames, resample is resample_quats bit for bit (a 30 fps scene fills as it
    did); between them a cubic, whose speed carries through each model frame (the root's third
    difference at 60 and 120 fps a fraction of SLERP and lerp's), with unit quaternions."""
    from sar_addon.core import rotations as rot
    t = np.arange(25.0)
    aa = np.stack([np.sin(0.3 * t)[:, None] * [0.5, 0.2, 0.1], np.cos(0.2 * t)[:, None] * [0.1, 0.4, 0.0]], 1)
    root = np.stack([np.sin(0.2 * t), np.cos(0.2 * t), 0.1 * t], 1)
    grid = sequence.resample(aa, root, t)
    plain = sequence.resample_quats(rot.aa_to_quat(aa), root, t)
    assert all(np.array_equal(a, b) for a, b in zip(grid, plain))
    for k in (0.5, 0.25):
        u = np.arange(0, 24 / k + 1) * k
        q, r = sequence.resample(aa, root, u)
        ql, rl = sequence.resample_quats(rot.aa_to_quat(aa), root, u)
        on = u == np.round(u)
        assert np.array_equal(q[on], ql[on]) and np.array_equal(r[on], rl[on])
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
        jerk = lambda x: np.linalg.norm(np.diff(x, 3, axis=0), axis=-1)[2:-2].mean()
        assert jerk(r) < 0.4 * jerk(rl)
        assert jerk(q.reshape(len(u), -1)) < 0.4 * jerk(ql.reshape(len(u), -1))
