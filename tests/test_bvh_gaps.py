"""model.eval.bvh_gaps: the batch command's fills of a BVH clip scored against it in the file's
units, per joint and per gap (how docs/MODEL.md diagnoses rigs outside the training data)."""
import copy

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import synthetic_bvh  # noqa: E402
from model.eval import bvh_gaps  # noqa: E402
from sar_addon.core.bvh import read_bvh  # noqa: E402
from sar_addon.core.skeleton import Skeleton  # noqa: E402


def test_errors_are_zero_on_the_source_and_the_shift_of_shifted_hips(tmp_path):
    synthetic_bvh(tmp_path / "clip.bvh", n_frames=41)
    src = read_bvh(tmp_path / "clip.bvh")
    assert bvh_gaps.errors(src, src, 10).shape == (36, len(src.names))  # 40 frames, 4 keys inside
    assert bvh_gaps.errors(src, src, 10).max() == 0.0
    moved = copy.deepcopy(src)
    root = Skeleton.from_bvh(src, scale=1.0).root  # the joint that carries the trajectory
    moved.positions[:, root] += [3.0, 0.0, 4.0]  # the whole body, 5 units away
    err = bvh_gaps.errors(src, moved, 10)
    np.testing.assert_allclose(err[:, root:], 5.0, rtol=1e-9)
    assert root == 1 and err[:, 0].max() == 0.0  # joint_Root, above the hips, stays


def test_report_scores_each_method_as_its_own_fill_does(tmp_path):
    synthetic_bvh(tmp_path / "clip.bvh", n_frames=41)
    src = read_bvh(tmp_path / "clip.bvh")
    methods = {m: ["--method", m] for m in ("bezier", "slerp")}
    text = bvh_gaps.report(tmp_path / "clip.bvh", 10, methods)
    rows = {line.split(" | ")[0][2:]: line.split(" | ")[1:] for line in text.splitlines()
            if line.startswith("| ") and not line.startswith("| method")}
    for m, options in methods.items():
        mine = bvh_gaps.fill(tmp_path / "clip.bvh", 10, options, tmp_path / f"{m}.bvh")
        assert rows[m][0] == f"{bvh_gaps.errors(src, mine, 10).mean():.4f}"
    assert all(name in rows for name in src.names)  # a row per joint
    assert [g for g in rows if "-" in g and g[0].isdigit()] == ["0-10", "10-20", "20-30", "30-40"]
    assert float(rows["slerp"][0]) > 0  # a fill, not the capture


def test_by_part_rows_take_that_part_from_bezier(tmp_path, capsys):
    pytest.importorskip("torch")
    synthetic_bvh(tmp_path / "clip.bvh", n_frames=41)
    bvh_gaps.main([str(tmp_path / "clip.bvh"), "--key-every", "10", "--by-part"])
    lines = capsys.readouterr().out.splitlines()
    header = [line for line in lines if line.startswith("| joint |")][0].split(" | ")[1:]
    header[-1] = header[-1].rstrip(" |")
    hips = [line for line in lines if line.startswith("| Hips |")][0].rstrip(" |").split(" | ")[1:]
    col = dict(zip(header, hips))
    assert [h for h in header if "as Bezier" in h] == [
        f"sar, no foot lock, {p} as Bezier" for p in bvh_gaps.PARTS]
    assert col["sar, no foot lock, root as Bezier"] == col["bezier"]  # the hips are Bezier's
    assert col["sar, no foot lock, arms as Bezier"] == col["sar, no foot lock"]  # and SAR's
    assert col["sar, no foot lock"] != col["bezier"]


def test_model_rows_score_another_model_file(tmp_path, capsys):
    """An untrained copy of the shipped model (decoder's last layer zeroed, on the SLERP base)
    fills as SLERP."""
    torch = pytest.importorskip("torch")
    from sar_addon.core.models import DEFAULT_MODEL, load_torchscript
    model = load_torchscript(str(DEFAULT_MODEL))
    last = getattr(model.net.decoder, "2")
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
    model.base_kind = "slerp"
    model.save(str(tmp_path / "untrained.pt"))
    synthetic_bvh(tmp_path / "clip.bvh", n_frames=41)
    bvh_gaps.main([str(tmp_path / "clip.bvh"), "--key-every", "10", "--model",
                   str(tmp_path / "untrained.pt")])
    rows = {line.split(" | ")[0][2:]: line.split(" | ")[1] for line in capsys.readouterr().out.splitlines()
            if line.startswith("| ") and " | " in line}
    assert rows["sar, no foot lock, untrained.pt"] == rows["slerp"] != rows["sar, no foot lock"]
    assert "sar, untrained.pt" in rows
