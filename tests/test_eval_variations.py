"""The eval's variations section: scored from seeds' fills (variety, best of 8 gap by gap) and
rendered into RESULTS.md from a small results dict."""
import numpy as np

from model.eval import report as R
from model.eval import variations as V
from sar_addon.core import models, variation


def test_variety_is_the_mean_distance_between_seeds_and_best_of_picks_each_gap():
    gt = np.zeros((1, 7, 2, 3))
    known = np.zeros((1, 7), bool)
    known[0, [0, 3, 6]] = True
    keys = [np.array([0, 3, 6])]
    fills = [gt.copy() for _ in range(3)]
    fills[1][0, 1:3, :, 0] = 0.1  # seed 1: 10 cm off in the first gap only
    fills[2][0, 4:6, :, 0] = 0.2  # seed 2: 20 cm off in the second gap only
    errors = np.stack([V.gap_errors(f, gt, keys, [0, 1]) for f in fills])
    assert errors.tolist() == [[0.0, 0.0], [0.1, 0.0], [0.0, 0.2]]
    from model.eval import metrics as M
    pairs = [M.mpjpe(a, b, known, [0, 1]) for a, b in [(fills[0], fills[1]), (fills[0], fills[2]),
                                                      (fills[1], fills[2])]]
    assert np.isclose(np.mean(pairs), (0.05 + 0.1 + (0.05 + 0.1)) / 3)


def test_the_shipped_source_is_a_row_of_the_section():
    assert V.shipped(models.SlerpModel()) == "order: spacing"
    assert V.METHODS[V.shipped(models.SlerpModel())] == variation.SOURCES["order"]


def test_the_section_renders_from_a_small_results_dict():
    row = {"mpjpe": [0.04] + [0.045] * 7, "vs_seed0": [0.0] + [0.06] * 7,
           "jerk_ratio": [1.0] * 7 + [1.2], "skating_floor": [0.1] * 7 + [None],
           "skating_floor_gt": 0.08, "variety": 0.055, "best_of": 0.03, "seed0_gaps": 0.04}
    var = {"Bandai, test split": {"clips": 2, "frames": 182, "gaps": 6, "seeds": 8,
                                  "shipped": "latent", "results": {"latent": row}},
           "CMU dance, test split": {"skipped": "cmu-dance.zip is absent"}}
    text = "\n".join(R.render_variations(var))
    assert "## Variations" in text and "### Bandai, test split (2 clips, 182 frames, 6 gaps)" in text
    assert "| latent (shipped) | 0.0550 | 0.0400 | 0.0600 | 1.12 | 0.75 | 1.00 to 1.20 | 0.100 to 0.100 |" in text
    assert "gives 5.5 cm between seeds: at or above the 5 cm target" in text
    assert "CMU dance, test split: skipped, cmu-dance.zip is absent." in text


def test_the_picture_shows_the_gap_of_median_variety_and_is_drawn_from_the_report(tmp_path):
    from model.tools.canonical import skeleton
    sk = skeleton()
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(2, 7, len(sk.names), 3))
    keys = [np.array([0, 3, 6]), np.array([0, 3])]
    fills = [gt.copy() for _ in range(4)]
    for s, f in enumerate(fills):  # gap variety 0 (clip 0, first), 0.1 s (second), 0.3 s (clip 1)
        f[0, 4:6] += 0.1 * s
        f[1, 1:3] += 0.3 * s
    fig = V.figure_gap(fills, gt, keys, sk, [5, 2], [f"clip{i}" for i in range(6)])
    assert fig["clip"] == "clip5" and fig["keys"] == [3, 6]
    assert list(fig["positions"]) == ["capture", "seed 0", "seed 1", "seed 2", "seed 3"]
    pos = {k: np.array(v) for k, v in fig["positions"].items()}
    assert pos["capture"].shape == (4, len(sk.names), 3)
    moved = np.linalg.norm(pos["seed 3"] - pos["seed 0"], axis=-1)  # a shift turned, not scaled
    assert np.allclose(moved[1:3], 0.3 * np.sqrt(3), atol=1e-3) and np.allclose(moved[[0, 3]], 0)
    var = {"Bandai, test split": {"figure": fig}, "CMU dance, test split": {"figure": None}}
    got = R.write_variations_figure(tmp_path, var)
    assert got == {"file": "variations.png", "clip": "clip5", "keys": [3, 6]}
    assert (tmp_path / "variations.png").stat().st_size > 1000 and all("figure" not in v for v in var.values())
