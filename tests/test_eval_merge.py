"""build.py eval --merge: a run of some sections keeps the others of the page it updates, made
with the same model files, and the page names the command behind each section."""
import json

import pytest

from model.eval.evaluate import merged
from model.eval.report import noted


def report(command, sections, sha="a", seconds=1.0):
    r = {"command": command, "models": {"sar": {"sha256": sha}}, "sections": sections,
         "settings": [{"key": "gap 29"}] if "tables" in sections else [],
         "timings": {"total_s": 9.0, "position_stats_s": 1.0, "scoring_s": 2.0, "methods": {}},
         "figures": {"bars": "bars.png"} if "tables" in sections else {}}
    for s in sections:
        r["timings"][f"{s}_s"] = seconds
        if s != "tables":
            r[s] = {"made by": command}
    return r


def test_a_merged_run_replaces_its_sections_and_keeps_the_others(tmp_path):
    path = tmp_path / "results.json"
    path.write_text(json.dumps(report("eval", ["tables", "long", "other"])))
    out = merged(path, report("eval --section long", ["long"], seconds=5.0))
    assert out["long"] == {"made by": "eval --section long"} and out["timings"]["long_s"] == 5.0
    assert out["other"] == {"made by": "eval"} and out["settings"] == [{"key": "gap 29"}]
    assert out["commands"] == {"tables": "eval", "long": "eval --section long", "other": "eval"}
    assert out["command"] == "eval" and out["figures"] == {"bars": "bars.png"}
    assert merged(tmp_path / "none.json", report("x", ["long"]))["command"] == "x"  # nothing yet
    with pytest.raises(SystemExit, match="other model files"):
        merged(path, report("eval --section long", ["long"], sha="b"))


def test_a_section_from_another_run_names_its_command_under_its_heading():
    page = dict(report("eval", ["long"]), commands={"long": "eval --section long --limit 5"})
    lines = ["", "## Long sequences", "", "| table |"]
    assert noted(page, "long", lines) == ["", "## Long sequences", "",
                                           "*This section comes from `eval --section long "
                                           "--limit 5` (1 s).*", "", "| table |"]
    assert noted(dict(page, commands={"long": "eval"}), "long", lines) == lines
