"""The slow-motion check (model/eval/slow_motion.py) on small synthetic clips."""
import numpy as np
import pytest

from model.eval import slow_motion as S
from model.tools.canonical import skeleton
from sar_addon.core import models
from sar_addon.core.rotations import aa_to_quat, quat_slerp

SK = skeleton()


def test_a_clip_played_at_half_pace_holds_its_frames_on_every_other_frame():
    rng = np.random.default_rng(0)
    q = aa_to_quat(np.cumsum(rng.normal(scale=0.05, size=(11, 22, 3)), axis=0))
    r = np.cumsum(rng.normal(size=(11, 3)), axis=0)
    sq, sr = S.played_at(q, r, 0.5)
    assert len(sr) == 21
    dots = np.abs(np.sum(sq[::2] * q, axis=-1))  # q and -q are one rotation
    np.testing.assert_allclose(dots, 1.0, atol=1e-6)
    np.testing.assert_allclose(sr[::2], r, atol=1e-6)
    np.testing.assert_allclose(sr[1::2], (r[:-1] + r[1:]) / 2, atol=1e-6)


def test_interpolation_is_exact_on_motion_that_is_interpolation_at_every_pace():
    """Constant-speed turns and a straight root path: SLERP between keys is the motion itself,
    so its error is 0 and its jerk the capture's, slowed or not; holding each key is not."""
    t = np.linspace(0.0, 1.0, 90)[:, None]  # (F, 1)
    a, b = aa_to_quat(np.random.default_rng(1).normal(scale=0.5, size=(2, 22, 3)))
    clips = [(quat_slerp(a, b, t), np.c_[t, 0.9 + 0 * t, 2 * t])]

    class Hold(models.SlerpModel):
        """Every generated frame is its window's first key."""
        def fill(self, rotations, root, known, graph, spacing=8, mirrored=True):
            return (np.repeat(rotations[:, :1], rotations.shape[1], 1),
                    np.repeat(root[:, :1], root.shape[1], 1))

    methods = {"SLERP": (models.SlerpModel(), "pipeline"), "hold": (Hold(), "pipeline")}
    res = S.evaluate(clips, methods, SK, paces=(1.0, 0.5))
    assert sorted(res) == [0.5, 1.0]
    for pace in (1.0, 0.5):
        mpjpe, jerk = res[pace]["SLERP"]
        assert mpjpe == pytest.approx(0.0, abs=1e-6)
        assert jerk == pytest.approx(1.0, abs=0.05)
        assert res[pace]["hold"][0] > 0.01
    assert res[0.5]["hold"][0] < res[1.0]["hold"][0]  # keys 15 frames apart: less ground between
