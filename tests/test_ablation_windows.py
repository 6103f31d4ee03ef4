"""model.eval.ablation_windows: the windowings that lost to the add-on's, kept for their eval rows:
gap after gap with the frames before each as context, the gaps around each gap, and each key's
window of the two gaps around it faded in."""
import numpy as np
import pytest

from model.eval import ablation_windows as A
from recorder import Recorder, chain
from sar_addon.core import errors, models, rotations as rot, sequence


def test_each_gap_sees_the_frames_before_it():
    model = Recorder()
    aa, root, at = chain([0, 5, 20, 22, 30])
    [(r, t)] = A.fill_ablation(model, [(aa, root, at)], context=4)
    windows = [(0, 5), (2, 20), (17, 22), (19, 30)]  # (start, end): up to 4 known frames at the start
    assert [len(k[0]) for _, _, k in model.calls] == [e - s + 1 for s, e in windows]
    for (s, e), (_, t_in, known), g in zip(windows, model.calls, range(4)):
        a = at[g]
        np.testing.assert_array_equal(known[0], np.isin(np.arange(s, e + 1), list(range(s, a + 1)) + [e]))
        np.testing.assert_array_equal(t_in[0, :a - s + 1], t[s:a + 1])  # context = the fill so far
    np.testing.assert_array_equal(r[at], aa)  # keys come back as given
    np.testing.assert_array_equal(t[at], root)
    np.testing.assert_allclose(t[21], (t[20] + t[22]) / 2 + 3, atol=1e-5)  # the third call's


def test_span_windows_hold_the_gaps_around_each_gap_and_keep_only_it():
    model = Recorder()
    model.max_frames = 36
    aa, root, at = chain([0, 10, 20, 30, 40, 60])
    [(r, t)] = A.fill_ablation(model, [(aa, root, at)], span=3)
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
    with pytest.raises(errors.FillError, match="span must be an odd number"):
        A.fill_ablation(model, [(aa, root, at)], span=2)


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
    [(r, t)] = A.fill_ablation(Recorder(), [(aa, root, at)], overlap=True)
    lerp = np.concatenate([root[g] + (root[g + 1] - root[g]) * np.arange(30)[:, None] / 30
                           for g in range(2)] + [root[2:]])
    lift = faded_lift(at, A.FADE)
    np.testing.assert_allclose(t, lerp + lift[:, None], atol=1e-5)
    assert lift[30 - int(A.FADE)] == lift[30 + int(A.FADE)] == 1 < lift[29]


def test_each_key_between_two_gaps_gets_their_window_faded_in_near_it():
    model = Recorder()  # gaps' windows lift their hips by 1, the keys' windows by 2
    aa, root, at = chain([0, 10, 20, 30])
    [(r, t)] = A.fill_ablation(model, [(aa, root, at)], overlap=True)
    assert [c[2].shape for c in model.calls] == [(3, 11), (2, 21)]
    assert model.kinds == [(models.DEFAULT_GRAPH, True), ("smoothing", False)]  # the key pass, once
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
    np.testing.assert_allclose(t, lerp + faded_lift(at, min(10 / 2, A.FADE))[:, None], atol=1e-5)
    assert A.FADE >= 5  # a 10-frame gap's fade: half of it, to the fill's own at frame 15
    q = rot.aa_to_quat(r)  # SLERP's key windows are its gaps' own fills
    for g in range(3):
        want = rot.quat_slerp(rot.aa_to_quat(aa[g]), rot.aa_to_quat(aa[g + 1]), (np.arange(1, 10) / 10)[:, None])
        assert rot.quat_angle(q[at[g] + 1:at[g + 1]], want).max() < 1e-4
    model = Recorder()
    model.max_frames = 20  # the two gaps around a key do not fit one window: no key windows
    A.fill_ablation(model, [(aa, root, at)], overlap=True)
    assert len(model.calls) == 1
    with pytest.raises(errors.FillError, match="overlap needs one gap per window"):
        A.fill_ablation(model, [(aa, root, at)], span=3, overlap=True)
