"""Variations (core.variation through core.pipeline): seed 0 is the one fill bit for bit, every
seed is the same on every run and thread count and keeps the keys, a gap refilled alone gets
what a fill of every gap gives it, a model with a variation code takes one z per window, and a
bad seed is one line that names the fix."""
import numpy as np
import pytest

from addon_clip import synthetic_bvh
from variation_model import LATENT, latent_model_file
from sar_addon.core import models, pipeline, sequence, variation
from sar_addon.core import rotations as rot
from sar_addon.core.errors import FillError

KEYS = np.array([0, 30, 60, 90])


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    bvh = synthetic_bvh(tmp_path_factory.mktemp("clip") / "clip.bvh", n_frames=91)
    q, r = bvh.rotations.astype(np.float64), bvh.positions[:, 1] * 0.01
    return q, r


@pytest.fixture(scope="module")
def latent_path(tmp_path_factory):
    return latent_model_file(tmp_path_factory.mktemp("model") / "latent.pt")


def fresh(path):
    """A model that has filled no window yet (TorchModel keeps the windows it filled)."""
    return models.TorchModel(models.load_torchscript(path), path)


def filled(model, clip, seed, keys=KEYS, span=None):
    q, r = clip
    [(fq, fr)] = pipeline.fill(model, [pipeline.Clip(keys, q[keys], r[keys], span=span)], fps=30,
                               seed=seed)
    return fq, fr


def models_under_test(latent_path):
    out = [fresh(latent_path)]
    if models.DEFAULT_MODEL.is_file():
        out.append(fresh(models.DEFAULT_MODEL))
    return out


class Spy:
    """A model that records each call's z (and the options it ran with), then fills by SLERP."""

    def __init__(self, model):
        self.model, self.calls = model, []
        for name in ("joint_names", "parents", "offsets", "max_frames", "fps", "path", "latent",
                     "version"):
            setattr(self, name, getattr(model, name))

    def fill(self, rotations, root, known, graph, spacing=8, mirrored=True, **code):
        self.calls.append((len(rotations), graph, spacing, mirrored, code.get("z")))
        return self.model.fill(rotations, root, known, graph, spacing, mirrored, **code)


def test_seed_0_is_the_one_fill_bit_for_bit_and_takes_no_draws(latent_path, clip):
    for model in models_under_test(latent_path):
        spy = Spy(model)
        q0, r0 = filled(spy, clip, 0)
        assert all(z is None and mirrored and spacing == 8 for *_, spacing, mirrored, z in spy.calls)
        q, r = clip
        chain = [(rot.quat_to_aa(q[KEYS]).astype(np.float32), r[KEYS].astype(np.float32), KEYS)]
        model.windows.clear()
        [(a, t)] = sequence.fill_chains(model, chain)  # the fill as it was before seeds
        qa, ra = sequence.resample(a, t, np.arange(KEYS[-1] + 1))
        assert np.array_equal(q0, qa) and np.array_equal(r0, ra)


def test_each_seed_is_the_same_twice_and_on_one_or_two_threads_and_keeps_the_keys(latent_path, clip):
    torch = pytest.importorskip("torch")
    threads = torch.get_num_threads()
    q, r = clip
    for path in [latent_path] + ([models.DEFAULT_MODEL] if models.DEFAULT_MODEL.is_file() else []):
        one = filled(fresh(path), clip, 0)
        for seed in (1, 7):
            try:
                torch.set_num_threads(1)
                a, b = filled(fresh(path), clip, seed), filled(fresh(path), clip, seed)
                torch.set_num_threads(2)
                c = filled(fresh(path), clip, seed)
            finally:
                torch.set_num_threads(threads)
            assert all(np.array_equal(x, y) for x, y in zip(a, b))
            np.testing.assert_allclose(c[0], a[0], atol=1e-5)
            np.testing.assert_allclose(c[1], a[1], atol=1e-5)
            assert rot.quat_angle(a[0], one[0]).max() > 1e-3  # another fill than seed 0's
            assert rot.quat_angle(a[0][KEYS], q[KEYS]).max() < 1e-6
            np.testing.assert_allclose(a[1][KEYS], r[KEYS], atol=1e-6)


def test_a_gap_refilled_alone_gets_what_a_fill_of_every_gap_gives_it(latent_path, clip):
    model = fresh(latent_path)
    whole = filled(model, clip, 3)
    model.windows.clear()
    alone = filled(model, clip, 3, span=(30, 60))  # the keys beside it as context
    assert rot.quat_angle(alone[0], whole[0][30:61]).max() < 1e-4
    np.testing.assert_allclose(alone[1], whole[1][30:61], atol=1e-5)


def test_a_model_with_a_variation_code_takes_one_z_per_gap_from_the_seed(latent_path, clip):
    model = fresh(latent_path)
    spy = Spy(model)
    filled(spy, clip, 5)
    codes = [z for *_, z in spy.calls]
    assert all(z is not None and z.shape[1] == LATENT and z.dtype == np.float32 for z in codes)
    assert all(not mirrored for *_, mirrored, _ in spy.calls)  # SOURCES["latent"]
    gaps = {tuple(row) for z in codes for row in z}
    assert gaps == {tuple(variation.normals(5, f, LATENT).astype(np.float32)) for f in KEYS[:-1]}


def test_a_model_without_a_code_draws_the_keyframe_spacing(clip):
    spy = Spy(models.SlerpModel())
    filled(spy, clip, 4)
    spacings = {spacing for _, _, spacing, _, z in spy.calls}
    assert spacings <= set(variation.SPACINGS) and all(z is None for *_, z in spy.calls)
    expect = {variation.draw(spy, 4, int(f), "pairs", 8).spacing for f in KEYS[:-1]}
    assert spacings == expect


def test_the_draws_are_the_same_bits_everywhere():
    # sha256 of (seed, frame, counter): these numbers on every machine, numpy and thread count
    assert variation.uniforms(1, 0, 2).tolist() == [0.7321405820809896, 0.1721314582585787]
    assert variation.normals(1, 30, 2) == pytest.approx([-0.3709174398594958, 0.9918482359044802],
                                                        abs=1e-12)
    u = variation.uniforms(1, 30, 3)
    assert ((u > 0) & (u < 1)).all() and len(set(u.tolist())) == 3
    assert variation.uniforms(1, 30, 1)[0] == u[0] != variation.uniforms(2, 30, 1)[0]
    z = variation.normals(9, 0, 4000)
    assert abs(z.mean()) < 0.06 and abs(z.std() - 1) < 0.05


@pytest.mark.parametrize("seed", [-1, 1.5, "2", True, None])
def test_a_bad_seed_is_one_line_that_names_the_fix(seed):
    with pytest.raises(FillError, match=r"seed must be a whole number, 0 or more, not .*; 0 is "
                                        r"the one fill") as e:
        variation.check_seed(seed)
    assert "\n" not in str(e.value)


def test_a_gap_takes_the_seed_of_the_stored_gap_it_lies_in():
    stored = {(0, 30): 2, (30, 60): 5}
    assert variation.seed_at(stored, 0, 30) == 2
    assert variation.seed_at(stored, 30, 45) == 5 and variation.seed_at(stored, 45, 60) == 5
    assert variation.seed_at(stored, 60, 90) == 0 and variation.seed_at({}, 0, 30) == 0
