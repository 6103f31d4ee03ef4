"""The eval's keys far apart, HDM05 and 60 fps sections: the 60 fps capture and files built from
the 30 fps ones, the report's tables rendered from a small results dict, and each section run on a
clip or two of ../shared (skipped where it is absent)."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_libraries import CANON, canonical_bvh, canonical_clip  # noqa: E402

from model.eval import frame_rates as F  # noqa: E402
from model.eval import report as R  # noqa: E402
from model.eval.other_libraries import HDM05, ROWS  # noqa: E402
from sar_addon.core.bvh import format_bvh, parse_bvh  # noqa: E402


def test_a_file_at_twice_its_rate_has_its_frames_on_the_even_ones():
    q, r = canonical_clip(7, 0)
    text = format_bvh(canonical_bvh(q, r))
    one, two = parse_bvh(text), parse_bvh(F.repeated(text, 2))
    assert len(two.rotations) == 13 and two.frame_time == pytest.approx(one.frame_time / 2)
    assert np.array_equal(two.values[::2], one.values)
    assert np.array_equal(two.values[1::2], one.values[:-1])  # what the keys never read


def test_the_60_fps_capture_keeps_the_30_fps_frames_and_is_smooth_between():
    q, r = canonical_clip(31, 1)
    clips = F.motion_set(["a"], [(q, r)], CANON)
    up = F.upsampled(clips, 60)
    uq, ur = up.clip(0)
    assert len(ur) == 61 and np.array_equal(ur[::2], r) and np.array_equal(uq[::2], q)
    lerp = (r[:-1] + r[1:]) / 2
    assert np.abs(ur[1::2] - lerp).max() < 0.01  # near the straight line between frames
    assert F.keys_at(30) == (15, 30) and F.keys_at(60) == (30, 60)


def row(mpjpe, jerk=1.0):
    return {"mpjpe": mpjpe, "jerk_ratio": jerk, "pop_rate": 0.01, "key_hitch": 1.1}


def rates_entry(sar60, jerk60):
    at = {"30": {"15": {"clips": 2, "frames": 100, "results": {
        m: row(v) for m, v in zip(ROWS, (0.10, 0.08, 0.07, 0.06, 0.06))}}},
        "60": {"30": {"clips": 2, "frames": 199, "results": {
            m: row(v, jerk60) for m, v in zip(ROWS, (0.10, 0.08, 0.07, sar60, sar60))}}}}
    return {"source": "x", "split": "test", **at}


def test_the_60_fps_table_says_where_sar_is_not_ahead_and_worse_than_at_30():
    lines = R.render_rates({"dance": rates_entry(0.075, 1.45), "gone": {"skipped": "x is absent"}})
    table = [line for line in lines if line.startswith("| SAR + foot lock")]
    assert table == ["| SAR + foot lock | 0.0600 | 0.0750 | 1.25 | 0.75 | 1.00 | 1.45 | 1.0 % | 1.10 |"]
    plain = lines[lines.index(table[0]) + 2]
    assert "SAR is not ahead of BERT-like (full attention) (0.0700 against 0.0750)" in plain
    assert plain.endswith("At 60 fps SAR + foot lock's jerk ratio is 1.45 (outside 0.8 to 1.3) "
                          "and its MPJPE 1.25 x its 30 fps one (worse).")
    assert "### dance: a key every 0.5 s (15 frames at 30 fps, 30 at 60; 2 clips, 199 frames at 60)" in lines
    assert "Skipped: x is absent." in lines
    good = R.render_rates({"dance": rates_entry(0.055, 1.0)})
    assert good[-1].endswith("jerk ratio is 1.00 (within 0.8 to 1.3) and its MPJPE 0.92 x its 30 "
                             "fps one (no worse).") and "not ahead" not in good[-1]


def test_the_library_tables_show_step_precision_and_floating_toes():
    r = dict(row(0.05), npss=0.1, foot_skating=0.2, skating_floor=0.1, below_depth=0.02,
             below_share=0.05, floating_share=0.25, floating_height=0.031, steps=0.5,
             steps_count=10, steps_precision=0.8, steps_lifts=5, foot_skating_gt=0.1,
             skating_own_gt=0.1, floating_height_gt=0.006)
    rows = {R.BEZIER: dict(r, mpjpe=0.1), "SAR (ours)": r}
    lines = R.render_sparse({"lib": {"source": "x", "split": "test", "120": {
        "clips": 1, "frames": 300, "results": rows}}})
    assert any("Floating toes | Steps (recall / precision) |" in line for line in lines)
    assert "| SAR (ours) | 0.0500 | 0.50 | 0.1000 | 1.00 | 0.200 | 0.100 | 2.0 cm, 5.0 % | " \
           "25.0 %, 3.1 cm | 50 % of 10 / 80 % of 5 |" in lines
    assert any(line.endswith("toes 0.6 cm over it on its contacts.") for line in lines)
    glide = R.floor_cells(dict(r, steps_precision=float("nan"), steps_lifts=0))
    assert glide.endswith("50 % of 10 / n/a of 0")
    assert R.render_hdm05({})[1] == "## HDM05"


@pytest.fixture(scope="module")
def sections(bandai_dir, tmp_path_factory):
    """hdm05, sparse and fps60 on one clip each, with the shipped model files."""
    pytest.importorskip("bpy")
    pytest.importorskip("torch")
    if not Path(HDM05["HDM05, test split"][0]).exists():
        pytest.skip("../shared/data/hdm05 is absent")
    from model.eval import evaluate as E
    out = tmp_path_factory.mktemp("sections")
    E.main(["--section", "hdm05", "--section", "sparse", "--section", "fps60", "--limit", "1",
            "--out", str(out)])
    return json.loads((out / "results.json").read_text()), (out / "RESULTS.md").read_text()


def test_each_new_section_scores_every_row(sections):
    res, page = sections
    assert res["sections"] == ["sparse", "hdm05", "fps60"]
    hdm = res["hdm05"]["HDM05, test split"]["15"]["results"]
    assert list(hdm) == list(ROWS) and all("steps_precision" in r for r in hdm.values())
    for entry in res["sparse"].values():
        for k in ("120", "240"):
            assert list(entry[k]["results"]) == list(ROWS)
    for entry in res["fps60"].values():
        assert list(entry["30"]) == ["15", "30"] and list(entry["60"]) == ["30", "60"]
        assert all(r["floating_contacts"] >= 0 for r in entry["60"]["30"]["results"].values())
    for heading in ("## Keys far apart", "## HDM05", "## 60 fps scenes"):
        assert heading in page
