"""The report of `build.py eval`: docs/RESULTS.md rendered from results.json, section by section,
and its pictures. Every sentence that judges SAR is worked out from the figures here."""
from pathlib import Path

import numpy as np

from model.eval import figures
from model.eval.frame_rates import JERK_RANGE, RATES
from model.eval.holds import DRIFT_LIMIT_MM, HOLD_EVERY
from model.eval.long_sequences import FIGURE_JOINTS
from model.eval.partial_keys import render_partial
from sar_addon.core.sequence import AROUND

BEZIER = "Blender default (auto-clamped Bezier)"
LAFAN_ROWS = {"Zero velocity": "Zero-velocity", "SLERP": "Interp (SLERP)", "SAR (ours)": "SAR (ours)",
              "BERT-like (full attention)": "BERT-like (full attention)"}  # LaFAN1's rows, its names


def _f(x, fmt):
    return "n/a" if x is None else format(x, fmt)


def write_figures(out, rows, setting, strip, clip, start):
    """The bar chart, the error-by-frame curves and one window's stick figures; their captions."""
    title = f"gap {setting.gap}, known first and last frame"
    figures.metric_bars(out / "eval_bars.png", rows, f"Test split, {title}")
    figures.error_curves(out / "eval_error_by_frame.png",
                         {m: r["mpjpe_by_frame"] for m, r in rows.items()},
                         f"Error at each frame of the gap ({title})")
    n = setting.n
    figures.stick_strip(out / "eval_strip.png", strip, np.arange(n), [0, n - 1],
                        f"{clip}, frames {start}-{start + n - 1}: side view in the first frame's "
                        "facing (blue left, red right limbs)", every=3)
    return {"bars": "eval_bars.png", "error_by_frame": "eval_error_by_frame.png",
            "strip": "eval_strip.png", "strip_window": f"{clip} from frame {start}",
            "setting": setting.key}


def write_long_figure(out, fig):
    """Joint heights over one long test clip: capture, SAR as the add-on fills by default (with
    foot lock) and Blender's default."""
    shown = {m: fig["methods"][m] for m in ("SAR + foot lock", "Blender default (auto-clamped Bezier)")
             if m in fig["methods"]}
    figures.height_curves(out / "long_heights.png", fig["truth"], shown, fig["keys"], FIGURE_JOINTS,
                          f"{fig['clip']}, {fig['frames']} frames, a key every "
                          f"{fig['keys'][1] - fig['keys'][0]} frames")
    return {"file": "long_heights.png", "clip": fig["clip"], "frames": fig["frames"]}


def write_variations_figure(out, var):
    """Stick figures of 4 seeds of one gap beside the capture, from the first data set that drew
    one; each set's figure data is taken out of the report (its positions are the picture's)."""
    drawn = [v.pop("figure", None) for v in var.values()]
    fig = next((f for f in drawn if f), None)
    if fig is None:
        return None
    a, b = fig["keys"]
    figures.stick_strip(out / "variations.png", {k: np.array(v) for k, v in fig["positions"].items()},
                        np.arange(a, b + 1), [a, b], f"{fig['clip']}, frames {a}-{b}: the capture "
                        "and seeds 0-3 of the gap (side view; blue left, red right limbs)", every=4)
    return {"file": "variations.png", "clip": fig["clip"], "keys": fig["keys"]}


def render_long(long):
    """The long-sequence section of RESULTS.md."""
    lines = ["", "## Long sequences: the animator's case", "",
             "Whole test clips with a key every K frames, filled the way the add-on fills a sequence "
             f"(`sar_addon/core/sequence.py`: one window per gap, then each gap again with {AROUND} frames of "
             "that fill known on either side, the neighbouring keys among them). Four other cuts "
             "have rows of their own: \"each gap alone, no second pass\" leaves the second pass "
             "out; \"key windows, no second pass\" is the cut before it (for each key between two "
             "gaps a window of both, SAR's smoothing stage over their fills, faded in near the "
             "key); "
             "\"the previous frames as context\" gives each window the 9 frames filled before its "
             "gap as known context, filling the gaps in order; \"3 gaps per window\" gives it the "
             "gaps on either side and keeps the middle one (with a key every 60 frames three gaps "
             "exceed the model's 96-frame window, so there it is the plain fill). "
             "Jerk ratio and key hitch are the fill's over the capture's (1 is the capture's own); "
             "the pop rate is the share of generated frames jerking more than the capture does on 99 % "
             "of them (the capture's own: 1 %). Foot skating on the ground truth's contacts; " + FEET]
    for k, v in long.items():
        lines += _long_table(f"A key every {k} frames ({v['clips']} clips, {v['frames']} frames)",
                             v["results"])
    return lines


def _long_table(heading, rows, npss=True):
    """A long-sequence table (NPSS's column where the gaps are of one length) and the capture's
    feet under it."""
    lines = ["", f"### {heading}", "",
             "| Method | MPJPE (m) |" + (" NPSS |" if npss else "") + " Jerk ratio | Pop rate | "
             "Key hitch | Foot skating (m/s) | Skating, own contacts (m/s) | Skating on the floor "
             f"(m/s) | {FEET_COLUMNS} |",
             "|---|---|" + ("---|" if npss else "") + "---|---|---|---|---|---|---|---|---|"]
    for m, r in rows.items():
        lines.append(f"| {m} | {_f(r['mpjpe'], '.4f')} | " + (f"{_f(r['npss'], '.4f')} | " if npss else "")
                     + f"{_f(r['jerk_ratio'], '.2f')} | {_f(r['pop_rate'] and 100 * r['pop_rate'], '.1f')} % | "
                     f"{_f(r['key_hitch'], '.2f')} | {_f(r['foot_skating'], '.3f')} | "
                     f"{_f(r['skating_own'], '.3f')} | {floor_cells(r)} |")
    return lines + ["", _capture_feet(rows)]


def render_extremes(ext):
    """The keys-at-the-extremes section of RESULTS.md, with a sentence on SAR against Bezier."""
    lines = ["", "## Keys at the motion's extremes", "",
             "Whole test clips keyed where an animator would pose them: at the motion's extremes, "
             "each next key the frame 0.5 to 1.5 K after the last where the limbs (relative to "
             "the hips) and the hips move slowest (`model/eval/extremes.py`), so the gaps are "
             "uneven and the keys lie where Blender's auto-clamped handles are flat. Filled and "
             "scored as the long sequences above (no NPSS: it compares gaps of one length); " + FEET]
    for k, v in ext.items():
        lo, mid, hi = v["gaps"]
        lines += _long_table(f"Keys about every {k} frames ({v['clips']} clips, {v['frames']} "
                             f"frames; gaps {lo} to {hi}, median {mid:g})", v["results"], npss=False)
        lines += ["", plainly(v["results"])]
    return lines


FEET = ("skating on the floor is the toes' speed while within 2.5 cm of the floor the keys stand on "
        "(the capture's, one reference for every row), toes below the floor the deepest dip under "
        "it (cm) and the share of generated frames with a toe more than 1 cm under it; floating "
        "toes are the share of the capture's toe contacts (its toe within 2.5 cm of that floor) "
        "where the fill's toe is 2.5 cm or more above it, and the fill's mean toe height there "
        "(cm); steps are the share of the capture's toe lifts (over 3 cm) that the fill also has "
        "within 4 frames (recall) and the share of the fill's lifts that the capture has "
        "(precision), on the walks (docs/METRICS.md).")
FEET_COLUMNS = "Toes below the floor | Floating toes | Steps (recall / precision)"


def _pct(x, fmt=".1f"):
    """A share in per cent; n/a where it is undefined (None or NaN: nothing to count)."""
    return _f(None if x is None or x != x else 100 * x, fmt)


def _of(share, count):
    """"80 % of 5", or "n/a of 0" where there is nothing to count."""
    cell = _pct(share, ".0f")
    return f"{cell} % of {count}" if cell != "n/a" else f"n/a of {count}"


def floor_cells(r):
    """The cells: skating on the floor | toes below it | floating toes | steps, recall and
    precision (of how many)."""
    steps = "" if not r.get("steps_count") else _of(r["steps"], r["steps_count"])
    if steps and "steps_lifts" in r:
        steps += " / " + _of(r["steps_precision"], r["steps_lifts"])
    floating = "n/a" if r.get("floating_share") is None else \
        f"{_pct(r['floating_share'])} %, {_pct(r['floating_height'])} cm"
    return (f"{_f(r.get('skating_floor'), '.3f')} | {_pct(r.get('below_depth'))} cm, "
            f"{_pct(r.get('below_share'))} % | {floating} | {steps}")


def _capture_feet(rows):
    r = next(iter(rows.values()))
    return (f"Motion capture's own feet there: skating {_f(r['foot_skating_gt'], '.3f')} m/s on its "
            f"contacts, {_f(r['skating_own_gt'], '.3f')} m/s by the own-contact rule, "
            f"{_f(r.get('skating_floor_gt'), '.3f')} m/s on the floor; deepest toe "
            f"{_f(r.get('below_depth_gt') and 100 * r['below_depth_gt'], '.1f')} cm below it, "
            f"{_f(r.get('below_share_gt') and 100 * r['below_share_gt'], '.1f')} % of frames over 1 cm"
            + ("" if r.get("floating_height_gt") is None else
               f"; toes {_pct(r['floating_height_gt'])} cm over it on its contacts") + ".")


def _versus(rows, method, base=BEZIER):
    """"0.93 x" (method's MPJPE over base's), or None without both."""
    a, b = rows.get(method, {}).get("mpjpe"), rows.get(base, {}).get("mpjpe")
    return None if a is None or not b else a / b


def render_other(other):
    """The other-libraries section of RESULTS.md, each table with a sentence on whether SAR is
    ahead of Blender's default there."""
    return ["", "## Other libraries and rigs", "", CARRIED] + library_tables(other)


CARRIED = ("Whole clips of libraries the Bandai model was not trained on, with a key every K frames, "
           "filled as in the long-sequence setting. The clips are carried to the canonical skeleton as "
           "training carries them (`model/train/libraries.py`: the add-on's bone mapping and rest "
           "alignment, 30 fps, the Bandai floor); Blender's default interpolates each file's own rig "
           "and is carried the same way. x Bezier is the MPJPE over Blender default's. " + FEET)


def library_tables(entries):
    """A table per library and K of {label: {"skipped" or K: {"clips", "frames", "results"}}},
    each with the capture's feet and a sentence on SAR against Bezier."""
    lines = []
    for label, entry in entries.items():
        if "skipped" in entry:
            lines += ["", f"### {label}", "", f"Skipped: {entry['skipped']}."]
            continue
        for k, v in ((k, v) for k, v in entry.items() if isinstance(v, dict)):
            rows = v["results"]
            lines += ["", f"### {label}: a key every {k} frames ({v['clips']} clips, {v['frames']} frames)",
                      "", "| Method | MPJPE (m) | x Bezier | NPSS | Jerk ratio | Foot skating (m/s) | "
                      f"Skating on the floor (m/s) | {FEET_COLUMNS} |",
                      "|---|---|---|---|---|---|---|---|---|---|"]
            for m, r in rows.items():
                lines.append(f"| {m} | {_f(r['mpjpe'], '.4f')} | {_f(_versus(rows, m), '.2f')} | "
                             f"{_f(r['npss'], '.4f')} | {_f(r['jerk_ratio'], '.2f')} | "
                             f"{_f(r['foot_skating'], '.3f')} | {floor_cells(r)} |")
            lines += ["", _capture_feet(rows), "", plainly(rows) + _behind(rows)] + by_clip(v)
    return lines


def _behind(rows, key="mpjpe", ours="SAR (ours)"):
    """" SAR is not ahead of ...", naming every row (not SAR's own) whose `key` is below SAR's,
    or "" where none is."""
    mine = rows.get(ours, {}).get(key)
    if mine is None:
        return ""
    ahead = [f"{m} ({r[key]:.4f} against {mine:.4f})" for m, r in rows.items()
             if not m.startswith("SAR") and r.get(key) is not None and r[key] < mine]
    return f" SAR is not ahead of {', '.join(ahead)} on {key.upper()} here." if ahead else ""


def render_sparse(sparse):
    """The keys-far-apart section of RESULTS.md."""
    return ["", "## Keys far apart: a key every 120 and 240 frames", "",
            "The Bandai test clips long enough for two keys 240 frames (8 s) apart, one set of "
            "clips for both rows, and the CMU dance test split (carried as in \"Other libraries\" "
            "below), with a key every 120 and every 240 frames, filled as in the long-sequence "
            "setting; each gap is longer than the model's window, which the model fills as the "
            "add-on does. x Bezier is the MPJPE over Blender default's. " + FEET] + library_tables(sparse)


def render_hdm05(hdm05):
    """The HDM05 section of RESULTS.md."""
    return (["", "## HDM05", "",
             "HDM05's test split (`../shared/data/hdm05/hdm05.zip`: short actions on CMU-style "
             "names at 30 fps, split by subject and action), whole clips with a key every K frames, "
             "filled as in the long-sequence setting. The clips are carried to the canonical "
             "skeleton as training carries them (`model/train/libraries.py`); Blender's default "
             "interpolates each file's own rig and is carried the same way. x Bezier is the MPJPE "
             "over Blender default's; steps are counted on its hops, jogs and sneaks. " + FEET]
            + library_tables(hdm05))


def render_rates(rates):
    """The 60 fps section of RESULTS.md: each method at 30 and 60 fps on the same clips, keys at
    the same times."""
    lines = ["", "## 60 fps scenes", "",
             "The add-on fills a 60 fps scene on the model's 30 fps grid and resamples its frames to "
             "the scene's (`sar_addon/core/sequence.py`, a Catmull-Rom cubic between model frames); "
             "each method here fills the same clips at 30 and at 60 fps, keys at the same times, "
             "and is scored against the capture at that rate. The CMU dance clips are captured at "
             "120 fps and carried to each rate; the Bandai clips are captured at 30, so their 60 fps "
             "capture is the 30 fps one through the same cubic: the Bandai rows test the pipeline at "
             "60 fps, the dance rows also what the cubic misses between model frames. 60 / 30 is the "
             "MPJPE at 60 fps over that at 30 (no worse: at most 1); jerk ratio nearest 1 "
             f"({JERK_RANGE[0]:g} to {JERK_RANGE[1]:g} is the target)."]
    for label, entry in rates.items():
        if "skipped" in entry:
            lines += ["", f"### {label}", "", f"Skipped: {entry['skipped']}."]
            continue
        low, high = (entry.get(str(fps)) or {} for fps in RATES)
        for (k, a), (k60, b) in zip(low.items(), high.items()):
            lines += ["", f"### {label}: a key every {int(k) / RATES[0]:g} s ({k} frames at "
                      f"{RATES[0]} fps, {k60} at {RATES[1]}; {b['clips']} clips, {b['frames']} "
                      f"frames at {RATES[1]})", "",
                      "| Method | MPJPE 30 fps (m) | MPJPE 60 fps (m) | 60 / 30 | x Bezier at 60 | "
                      "Jerk ratio 30 | Jerk ratio 60 | Pop rate 60 | Key hitch 60 |",
                      "|---|---|---|---|---|---|---|---|---|"]
            for m, r in b["results"].items():
                r30 = a["results"].get(m, {})
                lines.append(f"| {m} | {_f(r30.get('mpjpe'), '.4f')} | {_f(r['mpjpe'], '.4f')} | "
                             f"{_f(_ratio(r['mpjpe'], r30.get('mpjpe')), '.2f')} | "
                             f"{_f(_versus(b['results'], m), '.2f')} | "
                             f"{_f(r30.get('jerk_ratio'), '.2f')} | {_f(r['jerk_ratio'], '.2f')} | "
                             f"{_pct(r['pop_rate'])} % | {_f(r['key_hitch'], '.2f')} |")
            lines += ["", plainly(b["results"]) + _behind(b["results"]) + _at_rate(a, b)]
    return lines


def _ratio(a, b):
    return None if a is None or not b else a / b


def _at_rate(low, high, method="SAR + foot lock"):
    """" At 60 fps SAR + foot lock's jerk ratio is ... (within or outside JERK_RANGE) and its
    MPJPE ... x its 30 fps one (no worse or worse)", or "" without its rows."""
    r, r30 = high["results"].get(method), low["results"].get(method)
    if r is None or r30 is None:
        return ""
    jerk, worse = r["jerk_ratio"], _ratio(r["mpjpe"], r30["mpjpe"])
    inside = "within" if JERK_RANGE[0] <= jerk <= JERK_RANGE[1] else "outside"
    return (f" At {RATES[1]} fps {method}'s jerk ratio is {jerk:.2f} ({inside} "
            f"{JERK_RANGE[0]:g} to {JERK_RANGE[1]:g}) and its MPJPE {worse:.2f} x its {RATES[0]} "
            f"fps one ({'no worse' if worse <= 1 else 'worse'}).")


def by_clip(entry):
    """A line on SAR's MPJPE over Bezier's on each clip, where the run measured them."""
    clips = entry.get("mpjpe_by_clip")
    bezier = clips and clips.get(BEZIER)
    if not bezier:
        return []
    parts = [f"{m} " + ", ".join(f"{Path(c).stem} {_f(v / bezier[c], '.2f')}" for c, v in
                                 clips[m].items()) for m in ("SAR (ours)", "SAR + foot lock")
             if m in clips]
    return ["", "Per clip, MPJPE over Bezier's: " + "; ".join(parts) + "."] if parts else []


def plainly(rows):
    """One honest sentence on SAR against Bezier and the BERT-like baseline."""
    sar, bert = _versus(rows, "SAR (ours)"), _versus(rows, "BERT-like (full attention)")
    if sar is None:
        return "SAR's rows are missing (no model file)."
    word = "ahead of" if sar < 1 else "not ahead of"
    out = f"SAR is {word} Blender's default here: its MPJPE is {sar:.2f} x Bezier's"
    if bert is not None:
        out += f" and {sar / bert:.2f} x the BERT-like baseline's"
    lock = _versus(rows, "SAR + foot lock")
    return out + (f"; with foot lock {lock:.2f} x." if lock is not None else ".")


def render_holds(holds):
    """The holds section of RESULTS.md."""
    lines = ["", "## Holds", "",
             f"In each clip with a key every {HOLD_EVERY} frames, the pose of the middle key is keyed "
             f"again {HOLD_EVERY} frames later (a hold), the clip going on as captured after it. Drift "
             "is the largest distance any joint moves from the held pose between the two keys (mm); "
             f"a hold an animator trusts stays within {DRIFT_LIMIT_MM:g} mm. MPJPE is over the "
             "frames outside the hold: the gaps beside it keep their motion."]
    for label, v in holds.items():
        lines += ["", f"### {label} ({v['clips']} clips, one hold each)", "",
                  "| Method | Largest drift (mm) | Mean drift (mm) | Holds over "
                  f"{DRIFT_LIMIT_MM:g} mm | MPJPE elsewhere (m) |", "|---|---|---|---|---|"]
        for m, r in v["results"].items():
            lines.append(f"| {m} | {r['drift_max_mm']:.1f} | {r['drift_mean_mm']:.1f} | "
                         f"{100 * r['over_limit']:.0f} % | {r['mpjpe']:.4f} |")
    return lines


def _span(values, fmt):
    """"lo to hi" of the values that are there (a metric with nothing to score is None)."""
    got = [x for x in values if x is not None and x == x]
    return f"{min(got):{fmt}} to {max(got):{fmt}}" if got else "n/a"


def render_variations(var):
    """The variations section of RESULTS.md: per data set, a row per variation source, with the
    issue's targets (issue 41) said plainly."""
    lines = ["", "## Variations", "",
             "Other fills of the same keys, one seed each (`sar_addon/core/variation.py`): 8 seeds "
             f"(0 is the one fill), a key every 30 frames (gaps of 29), each seed filled and "
             "finished by the add-on's pipeline (`model/eval/variations.py`). Variety is the mean "
             "body-joint distance between every two seeds on the generated frames; against seed 0, "
             "each seed's MPJPE from seed 0's fill (the mean of seeds 1-7); the worst seed's MPJPE "
             "over seed 0's; best of 8 is the lowest error of the 8 seeds gap by gap, over seed "
             "0's; jerk ratio and skating on the floor span seeds 0-7 (docs/METRICS.md). Targets: "
             "variety at least 5 cm, every seed's MPJPE at most 1.15 x seed 0's, jerk ratio 0.8 to "
             "1.3, best of 8 at most 0.8 x seed 0's."]
    for label, v in var.items():
        if "skipped" in v:
            lines += ["", f"{label}: skipped, {v['skipped']}."]
            continue
        lines += ["", f"### {label} ({v['clips']} clips, {v['frames']} frames, {v['gaps']} gaps)", "",
                  "| Source | Variety (m) | Seed 0 MPJPE (m) | From seed 0 (m) | Worst / seed 0 "
                  "| Best of 8 / seed 0 | Jerk ratio | Skating on the floor (m/s) |",
                  "|---|---|---|---|---|---|---|---|"]
        for m, r in v["results"].items():
            worst = max(r["mpjpe"][1:]) / r["mpjpe"][0]
            name = f"{m} (shipped)" if m == v["shipped"] else m
            lines.append(f"| {name} | {r['variety']:.4f} | {r['mpjpe'][0]:.4f} | "
                         f"{np.mean(r['vs_seed0'][1:]):.4f} | {worst:.2f} | "
                         f"{r['best_of'] / r['seed0_gaps']:.2f} | "
                         f"{_span(r['jerk_ratio'], '.2f')} | "
                         f"{_span(r['skating_floor'], '.3f')} |")
        best = max(v["results"].items(), key=lambda kv: kv[1]["variety"])
        met = best[1]["variety"] >= 0.05
        lines += ["", f"The most varied source, {best[0]}, gives {100 * best[1]['variety']:.1f} cm "
                      f"between seeds: {'at or above' if met else 'short of'} the 5 cm target."]
    return lines


def noted(report, section, lines):
    """A section's lines with, under its heading, the command that scored it where another run
    than the page's made it (merged)."""
    command = report.get("commands", {}).get(section, report["command"])
    if command == report["command"]:
        return lines
    at = next(i for i, line in enumerate(lines) if line.startswith("## ")) + 1 if lines else 0
    seconds = report["timings"].get(f"{section}_s")
    note = (f"*This section comes from `{command}`" + (f" ({seconds:,.0f} s)" if seconds else "")
            + ".*")
    return lines[:at] + ["", note] + lines[at:]


def render(report):
    """RESULTS.md from results.json's content."""
    others = set(report.get("commands", {}).values()) - {report["command"]}
    lines = ["# Results", "",
             f"Every number here comes from `{report['command']}` (`model/eval/evaluate.py`)"
             + (", or the command a section names (with `--merge`)," if others else ",")
             + " which also",
             "writes `results.json` beside this file; rerun that command to regenerate both. Metrics are defined in",
             "`docs/METRICS.md` and are computed on generated frames only.", "",
             f"Data: `{report['data']}`, split `{report['split']}`: {report['clips']} clips, "
             f"{report['frames']} frames; windows every {report['stride']} frames inside each clip."
             + (f" Limited to the first {report['limit']} clips." if report["limit"] else ""), ""]
    for kind, info in report["models"].items():
        lines.append(f"- Model `{info['path']}` ({kind}): version {info['version']}, "
                     f"{info['bytes'] / 2**20:.2f} MiB, sha256 {info['sha256']}.")
    lines += [f"- Skipped {s}." for s in report["skipped"]]
    if report.get("long"):
        lines += noted(report, "long", render_long(report["long"]))
        fig = report.get("figures", {}).get("long")
        if fig:
            lines += ["", f"Heights of the hips, the left hand and the right toes over "
                          f"{fig['clip']} ({fig['frames']} frames): motion capture, SAR and "
                          "Blender's default.", "", f"![Joint heights over a long clip]({fig['file']})"]
    picture = report.get("figures", {}).get("variations")
    for section, draw in (("extremes", render_extremes), ("sparse", render_sparse),
                          ("other", render_other), ("hdm05", render_hdm05), ("fps60", render_rates),
                          ("holds", render_holds), ("partial", render_partial),
                          ("variations", render_variations)):
        if report.get(section):
            lines += noted(report, section, draw(report[section]))
        if section == "variations" and report.get(section) and picture:
            lines += ["", f"The capture and 4 seeds of one gap of {picture['clip']} (frames "
                          f"{picture['keys'][0]}-{picture['keys'][1]}; the gap whose variety "
                          "between the 4 is the median):", "",
                      f"![4 seeds of one gap]({picture['file']})"]
    t1 = [s for s in report["settings"] if s["table"] == "table1"]
    if t1:
        lines += noted(report, "tables", ["", "## Paper's Table 1 layout"]) + ["",
                  "Known: the first " + ("frame" if t1[0]["context"] == 1 else f"{t1[0]['context']} frames")
                  + " and the last; MPJAE and MPJPE over the body joints (Hips and below). Neighbour L2 is "
                  "prediction minus ground truth (nearer 0 is better); foot skating is the prediction's "
                  "foot speed on the ground truth's contact frames (the ground truth's own is in the caption)."]
        for s in t1:
            anyr = next(iter(s["results"].values()))
            lines += ["", f"### Gap {s['gap']} (N = {s['frames']} frames, {s['windows']} windows)", "",
                      "| Method | MPJAE (rad) | MPJPE (m) | Neighbour L2 (m) | NPSS | Foot skating (m/s) "
                      "| Jerk ratio | Pop rate |",
                      "|---|---|---|---|---|---|---|---|"]
            for m, r in s["results"].items():
                lines.append(f"| {m} | {_f(r['mpjae'], '.4f')} | {_f(r['mpjpe'], '.4f')} | "
                             f"{_f(r['neighbour_l2'], '+.4f')} | {_f(r['npss'], '.4f')} | "
                             f"{_f(r['foot_skating'], '.3f')} | {_f(r['jerk_ratio'], '.2f')} | "
                             f"{_f(100 * r['pop_rate'], '.1f')} % |")
            lines += ["", f"Ground truth's foot skating: {_f(anyr['foot_skating_gt'], '.3f')} m/s on "
                          f"{anyr['foot_contacts']} contacts."]
    lf = [s for s in report["settings"] if s["table"] == "lafan"]
    if lf:
        head = [f"{name} {s['gap']}" for name in ("L2Q", "L2P", "NPSS") for s in lf]
        lines += ["", "## LaFAN1 setting", "",
                  f"Known: the first {lf[0]['context']} frames and the last; columns are metric and "
                  "transition length. L2P is z-scored with statistics of training windows in each "
                  "window's canonical frame (root at the origin at the last context frame, facing +Z); "
                  "windows: " + ", ".join(f"{s['windows']} ({s['gap']})" for s in lf) + ".", "",
                  "| Method | " + " | ".join(head) + " |", "|---|" + "---|" * len(head)]
        for m in lf[0]["results"]:
            vals = [_f(s["results"][m][k], ".4f" if k == "npss" else ".3f")
                    for k in ("l2q", "l2p", "npss") for s in lf]
            lines.append(f"| {LAFAN_ROWS.get(m, m)} | " + " | ".join(vals) + " |")
        head = [f"{name} {s['gap']}" for name in ("Jerk", "Pops %", "Hitch") for s in lf]
        lines += ["", "Smoothness in the same setting: jerk ratio, pop rate and the key hitch at the "
                  "last context frame, where the transition starts.", "",
                  "| Method | " + " | ".join(head) + " |", "|---|" + "---|" * len(head)]
        for m in lf[0]["results"]:
            r = [s["results"][m] for s in lf]
            vals = ([_f(x["jerk_ratio"], ".2f") for x in r] + [_f(100 * x["pop_rate"], ".1f") for x in r]
                    + [_f(x["key_hitch"], ".2f") for x in r])
            lines.append(f"| {LAFAN_ROWS.get(m, m)} | " + " | ".join(vals) + " |")
    fig = report.get("figures")
    if fig and "bars" in fig:
        lines += ["", "## Pictures", "", f"Setting `{fig['setting']}` of the test split.", "",
                  f"![MPJPE and NPSS per method]({fig['bars']})", "",
                  "Error grows away from the keyframes:", "",
                  f"![MPJPE at each frame of the gap]({fig['error_by_frame']})", "",
                  f"One test window ({fig['strip_window']}, the one whose root travels furthest): "
                  "ground truth, SAR, SLERP and Blender's default, keys titled in red:", "",
                  f"![Stick figures of one test window]({fig['strip']})"]
    t = report["timings"]
    lines += ["", "## Timings", "", f"Total {t['total_s']:.1f} s (L2P statistics {t['position_stats_s']:.1f} s, "
              f"scoring {t['scoring_s']:.1f} s, long sequences {t['long_s']:.1f} s, keys at the extremes "
              f"{t.get('extremes_s', 0.0):.1f} s, other libraries "
              f"{t.get('other_s', 0.0):.1f} s, holds {t.get('holds_s', 0.0):.1f} s, partial keys "
              f"{t.get('partial_s', 0.0):.1f} s, keys far apart {t.get('sparse_s', 0.0):.1f} s, "
              f"HDM05 {t.get('hdm05_s', 0.0):.1f} s, 60 fps {t.get('fps60_s', 0.0):.1f} s). Filling the windows, per method over all settings "
              "(Blender's includes importing each clip once):", "",
              "| Method | Seconds | Windows | ms per window |", "|---|---|---|---|"]
    for m, v in t["methods"].items():
        lines.append(f"| {m} | {v['seconds']:.2f} | {v['windows']} | {v['ms_per_window']:.2f} |")
    return "\n".join(lines) + "\n"
