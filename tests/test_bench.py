import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
torch = pytest.importorskip("torch")

from model.tools import bench, bench_fill, bench_report  # noqa: E402
from model.net.network import SARConfig  # noqa: E402
from sar_addon.core.models import GRAPHS, KINDS  # noqa: E402

TINY = SARConfig(joint_dim=4, spatial_layers=1, spatial_heads=1, width=16, layers=1, heads=2)


@pytest.fixture(scope="module")
def figures(tmp_path_factory):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the machine is shared; one thread keeps the quick run quick
    try:
        path = bench.untrained_file(tmp_path_factory.mktemp("bench") / "tiny.pt", TINY)
        fig = bench.run_all(path, "quick", bench.rss_mib(), "untrained")
    finally:
        torch.set_num_threads(threads)
    return fig


def test_report_has_every_figure(figures, tmp_path):
    path = tmp_path / "bench.json"
    path.write_text(json.dumps(figures))  # what bench writes, and all the page is made from
    assert bench_report.main(["--json", str(path), "--out", str(tmp_path / "BENCH.md")]) == 0
    text = (tmp_path / "BENCH.md").read_text()
    assert "{" not in text and "}" not in text  # every field of the template filled
    for needle in ("AMD" if "AMD" in figures["machine"]["cpu"] else figures["machine"]["cpu"],
                   "torch " + torch.__version__, "bpy " + bpy.app.version_string, "intra-op threads",
                   "untrained model", "| add-on executor |", "| default executor |", "p95",
                   "gaps / s", "frames filled", "keys/s", "identical F-curves", "after `import bpy`",
                   "maxrss", "torch.jit.load", "MiB", "MFLOP", "GFLOP/s", "% of peak", "FLOPs/cycle",
                   "Interactive fill", "refill after one key edit, 120 frames", "| refill | check |"):
        assert needle in text, needle
    for kind in bench.KINDS:
        assert f"| {kind} |" in text
    # the targets' table, then the interactive table's 14 rows with no previous release, and
    # the verdicts of its 10 rows with a target
    assert text.count("MET") + text.count("MISSED") + text.count("not measured") == 4 + 14 + 10
    f, lat = figures["flops"], figures["latency"]["add-on executor"]
    peak, _ = bench_report.peak_gflops(figures["machine"])
    share = 100 * f["per_gap"] / (lat["median_ms"] / 1e3) / 1e9 / peak
    assert f"GFLOP/s, {share:.2f}% of peak" in text
    assert f"| {figures['fill'][60]['written']} | {figures['fill'][60]['keys']} |" in text
    assert f"| {figures['fill'][60]['reduced_keys']} of {figures['fill'][60]['dense_keys']} |" in text


def test_figures_are_consistent(figures):
    assert bench.KINDS == (*GRAPHS, "parallel") == KINDS
    st = figures["stages"]
    for kind in ("pipeline", "pipeline_nosmooth", "binary", "ar"):
        assert st[kind]["steps"] == bench.GAP + 1  # every frame but the last feeds one step
    assert st["pairs"]["steps"] == bench.GAP // 2  # two frames a step, from the keys' two rows
    assert [st[k]["passes"] for k in bench.KINDS] == [1, 0, 1, 0, 0, 1]
    assert st["parallel"]["steps"] == 0
    assert st["ar"]["depth"] == bench.GAP and st["binary"]["depth"] == 5  # ceil(log2(31))
    assert figures["fill"][30]["written"] == 30 and figures["fill"][60]["written"] == 60
    assert figures["fill"][60]["keys"] == 3 and figures["fill"][60]["windows"] == 2  # one per gap
    fill = figures["fill"][60]
    assert fill["dense_keys"] == 60 * 69  # every generated frame, on each of the rig's channels
    assert 0 < fill["reduced_keys"] < fill["dense_keys"]  # Key Reduction keeps a few of them
    f = figures["flops"]
    assert f["counted"] == f["no_attention"]  # the formula's matmuls, as torch counts them
    assert f["per_gap"] > f["no_attention"]
    for v in figures["throughput"].values():
        assert v["batch_vs_alone"] < 1e-5
    assert figures["eager_vs_scripted"] < 1e-5
    assert figures["write"]["identical"]
    it = figures["interactive"]  # quick: this code alone, 60 and 120 frames, a 124-frame refill
    assert "previous" not in it and it["refill_frames"] == 120
    assert it["current"]["refill"]["gaps"] == 4  # the edited key's gaps and the next ones out
    assert set(it["current"]["lone"]) == {"read", "model", "convert", "write", "total"}
    assert it["current"]["peak_big_mib"] > 0 and {"fill_60", "fill_120"} <= set(it["current"])
    cur = it["current"]  # draft beside final, the drag's two gaps, the background's stall
    assert {"lone_draft", "refill_draft", "fill_draft_60", "fill_draft_120"} <= set(cur)
    assert cur["drag_draft"]["gaps"] == 2 and 0 < cur["drag_draft"]["model"]
    for frames in (60, 120):  # final fills through the background path, with progress
        fill = cur[f"fill_{frames}"]
        assert 0 < fill["longest_tick"] <= fill["stall"] < fill["total"]
        assert fill["progress"] >= 2


def test_flops_by_hand():
    cfg = SARConfig(n_joints=2, joint_dim=2, spatial_layers=1, spatial_heads=1, width=4, layers=1, heads=1)
    # encoder: inputs 2*15*2 = 60, block(3, 3, 2) = 24*3*4 + 4*3*3*2 = 360, flatten 2*3*2*4 = 48
    # row terms: target 32 + known joints of the target 2*18*4 = 144, block(1, 5, 4) = 384 + 80,
    # decoder 32 + 2*4*15 = 152
    assert bench.flops_per_token(cfg, 5) == 60 + 360 + 48 + 32 + 144 + 464 + 152
    # 4 rows fed to the steps and a pass of 5 frames, and its mirror image; the generation's row terms for all
    # 5 rows, one more than its steps; the pass reads the 5 frames' encodings (4 fed, the last)
    assert bench.encoder_flops(cfg) == 60 + 360 + 48
    one = 9 * bench.flops_per_token(cfg, 5) - 4 * (60 + 360 + 48) + (32 + 144)
    assert bench.gap_flops(cfg, 5, 4, 1) == 2 * one
    assert bench.gap_flops(cfg, 5, 4, 1, windows=1) == one
    # two frames a step: 3 rows fed (not the last step's two), the row terms of 2 rows unused
    pairs = 8 * bench.flops_per_token(cfg, 5) - 3 * (60 + 360 + 48) + 2 * (32 + 144)
    assert bench.gap_flops(cfg, 5, 3, 1, windows=1) == pairs


def test_bulk_write_and_keyframe_insert_give_identical_curves():
    obj = bench_fill.demo_rig(2, bench.GAP + 1)
    bones = bench.curve_values(obj, 12)
    frames = np.arange(1, 13, dtype=np.float64)
    bulk, naive = bench.empty_copy(obj, "bulk"), bench.empty_copy(obj, "naive")
    bench.write_bulk(bulk, frames, bones)
    bench.write_naive(naive, frames, bones)
    a, b = bench.curve_state(bulk), bench.curve_state(naive)
    assert len(a) == sum(len(bone[3]) for bone in bones) == 69
    assert bench.same_curves(a, b)
    name, _, _, curves, vals = bones[3]
    co = a[curves[1]][1]
    np.testing.assert_array_equal(co[:, 0], frames.astype(np.float32))
    np.testing.assert_array_equal(co[:, 1], vals[:, 1].astype(np.float32))
    pb = naive.pose.bones[name]  # one changed key must break the equality
    getattr(pb, bones[3][1])[1] += 0.5
    pb.keyframe_insert(bones[3][1], index=1, frame=5.0)
    assert not bench.same_curves(a, bench.curve_state(naive))


def test_verdict():
    assert bench_report.verdict(50.0, 100.0) == "MET"
    assert bench_report.verdict(150.0, 100.0) == "MISSED by 1.50x"
    assert bench_report.verdict(25.0, 20.0, below=False) == "MET"
    assert bench_report.verdict(10.0, 20.0, below=False) == "MISSED by 2.00x"
