import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from model.eval import evaluate as E  # noqa: E402
from model.eval.baselines import slerp  # noqa: E402
from model.train.data import gather_windows, load_motion, split_names, window_starts  # noqa: E402
from model.eval import metrics as M  # noqa: E402
from model.eval.metrics import mpjpe  # noqa: E402
from sar_addon.core.skeleton import forward_kinematics  # noqa: E402

GAP = 15


def _yaw(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # +Z -> (sin, 0, cos)


def test_canonical_positions_root_at_origin_facing_plus_z():
    # joints: root, left hip, right hip, a point 0.3 m in front of the root
    body = np.array([[0, 0, 0], [0.1, -0.05, 0], [-0.1, -0.05, 0], [0, 0, 0.3]])
    pos = np.empty((2, 3, 4, 3))
    for b, theta in enumerate((0.7, -2.5)):
        for n in range(3):
            pos[b, n] = (_yaw(theta) @ body.T).T + np.array([2.0 + n, 0.9, -1.0 + 2 * b])
    out = M.canonical_positions(pos, ref=1, root=0, hips=(1, 2))
    np.testing.assert_allclose(out[:, 1], np.broadcast_to(body + [0, 0.9, 0], (2, 4, 3)), atol=1e-12)
    # the other frames share frame 1's transform: the root's +1 m world x step turned by -theta
    for b, theta in enumerate((0.7, -2.5)):
        np.testing.assert_allclose(out[b, 2, 0], _yaw(-theta) @ [1.0, 0, 0] + [0, 0.9, 0], atol=1e-12)


@pytest.fixture(scope="module")
def motion(bandai_dir):
    return load_motion(bandai_dir)


def test_clip_sources_name_every_clip_as_the_loader_does(bandai_dir, motion):
    sources = E.clip_sources(bandai_dir)
    assert sorted(sources) == sorted(motion.names)
    path, member = sources[motion.names[0]]
    assert path.name == "data.zip" and member == motion.names[0].split("/", 1)[1]


@pytest.fixture(scope="module")
def tiny_model(motion, tmp_path_factory):
    from model.net.export import script
    from model.net.network import SARConfig
    from model.net.build import make_model
    cfg = SARConfig(joint_dim=4, spatial_layers=1, spatial_heads=1, width=16, layers=1, heads=2)
    path = tmp_path_factory.mktemp("model") / "tiny.pt"
    script(make_model(cfg, motion.skeleton).eval()).save(str(path))
    return path


@pytest.fixture(scope="module")
def report(bandai_dir, tiny_model, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    E.main(["--data", str(bandai_dir), "--split", "test", "--limit", "2", "--gap", str(GAP),
            "--sar", str(tiny_model), "--bert", str(tiny_model), "--out", str(out)])
    return json.loads((out / "results.json").read_text()), (out / "RESULTS.md").read_text()


def test_every_row_is_scored(report):
    res, _ = report
    assert [s["key"] for s in res["settings"]] == [f"context1_gap{GAP}"]
    rows = res["settings"][0]["results"]
    assert list(rows) == list(E.METHODS)
    assert all(v is not None for r in rows.values() for k, v in r.items() if k != "key_hitch")
    assert all(r["key_hitch"] is None for r in rows.values())  # two keys: no interior key
    assert res["clips"] == 2 and res["skipped"] == []
    assert set(res["timings"]["methods"]) == set(E.METHODS)


def test_slerp_mpjpe_matches_an_independent_recomputation(report, motion):
    res, _ = report
    test = motion.subset(split_names(motion.names)["test"][:2])
    n = GAP + 2
    win = window_starts(test, n, 20)
    q, r = gather_windows(test, win, n)
    known = np.zeros(q.shape[:2], bool)
    known[:, [0, -1]] = True
    _, gt = forward_kinematics(q, r, motion.skeleton)
    _, pred = forward_kinematics(*slerp(q, r, known), motion.skeleton)
    assert res["settings"][0]["windows"] == len(win)
    assert res["settings"][0]["results"]["SLERP"]["mpjpe"] == pytest.approx(
        mpjpe(pred, gt, known, motion.skeleton.body), rel=1e-9)


def test_untrained_models_equal_slerp(report):
    rows = report[0]["settings"][0]["results"]
    for m in ("SAR (ours)", "SAR: original AR", "SAR: binary search", "SAR: w/o smoothing",
              "SAR: a frame a step (the pipeline)",
              "BERT-like (full attention)"):
        for k in ("mpjae", "mpjpe", "neighbour_l2", "npss", "l2q", "l2p", "foot_skating"):
            assert rows[m][k] == pytest.approx(rows["SLERP"][k], abs=1e-5), (m, k)
        # SLERP barely jerks, so float32 rounding is a visible share of the ratio
        assert rows[m]["jerk_ratio"] == pytest.approx(rows["SLERP"]["jerk_ratio"], rel=0.05), m
        assert rows[m]["pop_rate"] == rows["SLERP"]["pop_rate"] == 0.0
    assert rows["Zero velocity"]["mpjpe"] > rows["SLERP"]["mpjpe"]


def test_results_md_has_the_table_and_its_command(report):
    res, md = report
    assert res["command"] in md and "python3 build.py eval" in res["command"]
    assert ("| Method | MPJAE (rad) | MPJPE (m) | Neighbour L2 (m) | NPSS | Foot skating (m/s) "
            "| Jerk ratio | Pop rate |") in md
    slerp_row = next(line for line in md.splitlines() if line.startswith("| SLERP |"))
    assert f"{res['settings'][0]['results']['SLERP']['mpjpe']:.4f}" in slerp_row


def test_missing_model_rows_are_skipped_and_said(bandai_dir, tiny_model, tmp_path):
    E.main(["--data", str(bandai_dir), "--split", "test", "--limit", "1", "--gap", "5",
            "--sar", str(tiny_model), "--bert", str(tmp_path / "none.pt"), "--out", str(tmp_path)])
    res = json.loads((tmp_path / "results.json").read_text())
    assert "BERT-like (full attention)" not in res["settings"][0]["results"]
    assert "SAR (ours)" in res["settings"][0]["results"]
    assert "none.pt" in res["skipped"][0] and "none.pt" in (tmp_path / "RESULTS.md").read_text()


def test_blender_fill_imports_once_and_matches_per_setting_calls(bandai_dir, motion):
    pytest.importorskip("bpy")
    from model.eval.blender_baseline import blender_default_fill, extracted
    test = motion.subset(split_names(motion.names)["test"][:1])
    short, long_ = E.Setting(1, 5, "table1"), E.Setting(10, 20, "table1")
    jobs = {s: window_starts(test, s.n, 20)[-3:] for s in (short, long_)}  # the short ones moved back
    got = E.blender_fill(test, E.clip_sources(bandai_dir), jobs, "Hips")
    path, member = E.clip_sources(bandai_dir)[test.names[0]]
    with extracted(path, member) as bvh:
        for s, win in jobs.items():
            q, r = blender_default_fill(bvh, [(int(st), s.known) for st in win[:, 1]])
            np.testing.assert_allclose(got[s][0], q, atol=1e-12)
            np.testing.assert_allclose(got[s][1], r, atol=1e-12)


@pytest.fixture(scope="module")
def long_report(bandai_dir, tiny_model, tmp_path_factory):
    out = tmp_path_factory.mktemp("long")
    E.main(["--data", str(bandai_dir), "--split", "test", "--limit", "3", "--long",
            "--sar", str(tiny_model), "--bert", str(tiny_model), "--out", str(out)])
    return json.loads((out / "results.json").read_text()), out


def test_long_sequences_rows_and_figure(long_report, motion):
    from model.eval.long_sequences import KEY_EVERY, METHODS, clip_keys
    res, out = long_report
    assert res["settings"] == [] and list(res["long"]) == [str(k) for k in KEY_EVERY]
    test = motion.subset(split_names(motion.names)["test"][:3])
    for k, v in res["long"].items():
        assert list(v["results"]) == list(METHODS)
        rows = v["results"]
        for m in ("SAR (ours)", "SAR: the previous frames as context", "BERT-like (full attention)"):
            for key in ("mpjpe", "npss", "key_hitch"):  # untrained: SLERP
                assert rows[m][key] == pytest.approx(rows["SLERP"][key], rel=1e-4, abs=1e-6), (m, k, key)
        # SLERP's MPJPE over whole clips, recomputed with the baseline on each clip
        errs, counts = [], []
        for c in range(3):
            keys = clip_keys(test.starts[c + 1] - test.starts[c], int(k))
            q = test.quats[test.starts[c]:test.starts[c] + keys[-1] + 1][None]
            r = test.root[test.starts[c]:test.starts[c] + keys[-1] + 1][None]
            known = np.zeros(q.shape[:2], bool)
            known[0, keys] = True
            _, gt = forward_kinematics(q, r, motion.skeleton)
            _, pred = forward_kinematics(*slerp(q, r, known), motion.skeleton)
            errs.append(mpjpe(pred, gt, known, motion.skeleton.body))
            counts.append((~known).sum())
        assert rows["SLERP"]["mpjpe"] == pytest.approx(np.average(errs, weights=counts), rel=1e-6)
        assert rows["SLERP"]["key_hitch"] > 1  # SLERP breaks speed at every key
    assert (out / "long_heights.png").stat().st_size > 10_000
    assert "## Long sequences: the animator's case" in (out / "RESULTS.md").read_text()
