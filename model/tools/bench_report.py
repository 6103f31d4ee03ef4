"""docs/BENCH.md from the figures model/tools/bench.py measured (docs/bench.json).

    python -m model.tools.bench_report [--json docs/bench.json] [--out docs/BENCH.md]

The page is TEMPLATE with its fields filled in: `fields` derives every value and table row from
the JSON, so the text can be reworded, or the page re-rendered, without measuring again.
"""
import argparse
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

TARGETS = {"gap_ms": 30.0, "fill3000_s": 1.0, "write_ratio": 20.0, "mem_mib": 1024.0}
# issue 27's: the model's part of a lone gap; issue 40's: a final refill after one key edit
# (3,000 frames), 30,000 final frames end to end, the main thread's longest stall during a
# 3,000-frame final fill, the draft's update during a drag (end to end and its model stage) and
# 3,000 frames in draft
INTERACTIVE = {"model_ms": 15.0, "refill_ms": 100.0, "fill30000_s": 15.0, "stall_ms": 50.0,
               "drag_ms": 25.0, "drag_model_ms": 10.0, "draft3000_s": 0.5}

TEMPLATE = """\
# SAR Inbetween: speed and memory

Every figure below comes from one run of `python -m model.tools.bench{quick_flag}`{quick_note}.

## Machine

- CPU: {cpu}, {cores} cores at {ghz:.2f} GHz (AVX-512 {avx512}, AVX2 {avx2}, FMA {fma}); load \
average at the end {load:.2f}
- torch {torch} ({threads} intra-op threads, {interop_threads} inter-op), bpy {bpy}, Python {python}
- Model: {model}: {source}. Config: joint_dim {joint_dim}, spatial {spatial_layers}x{spatial_heads} \
heads, width {width}, {layers} temporal blocks x {heads} heads, max_frames {max_frames}; \
{params:,} parameters.

## Targets

| target | figure | verdict |
|---|---|---|
{target_rows}

{interactive}
## Model latency: one {gap}-frame gap (N = {n}, two keys), batch 1, the {graph} graph (the add-on's)

TorchScript `fill`, after warm-up calls; the add-on runs it under \
`torch.jit.optimized_execution(False)`. Eager and scripted outputs differ by {eager_vs_scripted:.1e}.

| executor | median ms | p95 ms | runs |
|---|---|---|---|
{latency_rows}

## Throughput: many gaps in one call (add-on executor)

| batch | gaps / s | ms per call | largest difference of a row from the gap filled alone |
|---|---|---|---|
{throughput_rows}

## Threads: B gaps, mirror-averaged (add-on executor)

One model call on 1 and on 2 torch threads, and the add-on's way: the gaps shared out over 2 workers, each a call of its own on one torch thread (`sar_addon.core.sequence.TorchModel.fill`; a lone gap is one call); median ms:

| gaps | one call, 1 thread | one call, 2 threads | 2 workers |
|---|---|---|---|
{thread_rows}

## Where the time goes, per graph kind (one gap, batch 1)

Timed by calling the eager module's methods in turn (`prepare` = canonical frame + SLERP base, \
`graphs`, `generate` = stages one and two, `smooth`, then back to axis-angle), median ms. Steps: \
one-token network calls (`net.step`); passes: all-frame calls (`net.forward`, the smoothing). DAG \
depth: the longest chain of generated frames, the fewest sequential steps if every frame whose \
dependencies are ready ran in the same step.

| graph | prepare | graphs | generate | smooth | output | steps | passes | DAG depth |
|---|---|---|---|---|---|---|---|---|
{stage_rows}

## The add-on's fill in bpy (fill_action on the demo rig)

Keys every {every} frames (gaps of {gap} frames) with the demo's poses; read = Rig, key sampling \
and canonical conversion; model = `model.fill` calls (one window per gap, gaps of one length \
batched into one call) and Foot Lock (on, the panel's default); convert = model output back to channel values; write = bulk keys. \
Seconds, one run each after a warm-up fill, {threads} torch thread(s) as in every figure but the \
latency table's thread rows. Key Reduction: the same fill with Key Reduction at its default \
tolerance ({kr_degrees:g} degrees, {kr_mm:g} mm), its total seconds and the keys it writes of the dense fill's.

| frames filled | keys | windows | total | read | model | convert | write | Key Reduction | its keys |
|---|---|---|---|---|---|---|---|---|---|
{fill_rows}

## F-curve writes

{write_keys:,} keys on {write_curves} F-curves of the demo rig, into two equal empty actions: the \
add-on's `_write_curve` (keyframe_points.add + foreach_set("co") + update()) against setting each \
pose bone's channels and calling keyframe_insert per bone and frame.

- bulk: {bulk_keys_per_s:,.0f} keys/s; keyframe_insert: {naive_keys_per_s:,.0f} keys/s; ratio \
{write_ratio:.1f}x
- identical F-curves (groups, keys, values, handles, interpolation): {identical}

## Memory and model file

- resident after `import bpy` alone: {rss_bpy_mib:.0f} MiB; peak (getrusage maxrss): \
{peak_mib:.0f} MiB; at the end: {now_mib:.0f} MiB; peak above bpy's own: {above_bpy_mib:.0f} MiB \
(torch, the model and every figure above)
- file: {size_mib:.2f} MiB; torch.jit.load first {load_first_ms:.0f} ms, median \
{load_median_ms:.0f} ms; the add-on's load_model (uncached) {addon_load_ms:.0f} ms

## FLOPs

Per token through the network attending over n frames (LayerNorm, GELU, softmax left out), with J \
joints, spatial width d, T = J + 1 tokens, temporal width w:

    block(t, s, width) = 24 t width^2 + 4 t s width      (qkv, projection, MLP; scores, values)
    encoder = 2 (6J + 3) d + spatial_layers block(T, T, d) + 2 T d w
    token(n) = encoder + 2 w^2 + layers block(1, n, w) + 2 w^2 + 2 w (6J + 3)
    gap = 2 ((fed + passes n) (token(n) - encoder) + n encoder)
                   (the window and its mirror image; fed = the rows through the steps, all
                    but the last step's; each frame encoded once, its passes read it)

- one token at n = {n}: {per_token_mflop:.2f} MFLOP; one {graph} gap (twice {fed} rows in {steps} steps + {passes} \
pass of {n} frames): {per_gap_mflop:.1f} MFLOP; without the attention terms \
{no_attention_mflop:.1f} MFLOP, against {counted_mflop:.1f} MFLOP counted by torch's \
FlopCounterMode on the eager fill (it counts the matmuls but not CPU scaled_dot_product_attention)
- peak: {cores} cores x {ghz:.2f} GHz x {per_cycle} FLOPs/cycle = {peak:.0f} GFLOP/s, assuming \
two FMA units of the widest vector width (AVX-512: 16 fp32 lanes) per core; a Zen 4 EPYC runs \
AVX-512 on 256-bit units, which halves the peak and doubles the share
- at the batch-1 median: {achieved:.2f} GFLOP/s, {achieved_pct:.2f}% of peak; at batch \
{big_batch}: {big_gflops:.1f} GFLOP/s, {big_pct:.1f}% of peak
"""


def verdict(value, target, below=True):
    """MET, or MISSED by how much, for `value` against an upper (below) or lower bound."""
    if (value < target) if below else (value >= target):
        return "MET"
    return f"MISSED by {value / target:.2f}x" if below else f"MISSED by {target / max(value, 1e-12):.2f}x"


def peak_gflops(m):
    """cores x GHz x fp32 FLOPs per cycle, assuming two FMA units of the widest vector width
    (AVX-512: 16 lanes, AVX2: 8) and an FMA counting as two FLOPs."""
    lanes = 16 if m["avx512"] else 8 if m["avx2"] else 4
    per_cycle = 2 * 2 * lanes if m["fma"] else 2 * lanes
    return m["cores"] * m["ghz"] * per_cycle, per_cycle


def fields(fig):
    """Every field of TEMPLATE, from bench.run_all's figures as the JSON holds them."""
    m, cfg, lat, f = fig["machine"], fig["config"], fig["latency"], fig["flops"]
    fill = {int(k): v for k, v in fig["fill"].items()}
    thr = {int(k): v for k, v in fig["throughput"].items()}
    gap, w, mem, st = fig["gap"], fig["write"], fig["memory"], fig["stages"]
    peak, per_cycle = peak_gflops(m)
    big, big_batch = max(fill), max(thr)
    achieved = f["per_gap"] / (lat["add-on executor"]["median_ms"] / 1e3) / 1e9
    big_gflops = thr[big_batch]["gaps_per_s"] * f["per_gap"] / 1e9
    one, many = fill[gap], fill[big]
    yes = lambda b: "yes" if b else "no"
    targets = [
        (f"one {gap}-frame gap end to end (fill_action) < {TARGETS['gap_ms']:.0f} ms",
         f"{1e3 * one['total']:.1f} ms", verdict(1e3 * one["total"], TARGETS["gap_ms"])),
        (f"{big} frames (fill_action) < {TARGETS['fill3000_s']:.0f} s", f"{many['total']:.2f} s",
         verdict(many["total"], TARGETS["fill3000_s"]) if big == 3000 else "not measured (quick)"),
        (f"bulk write >= {TARGETS['write_ratio']:.0f}x keyframe_insert", f"{w['ratio']:.1f}x",
         verdict(w["ratio"], TARGETS["write_ratio"], below=False)),
        (f"memory above bpy's own < {TARGETS['mem_mib']:.0f} MiB", f"{mem['above_bpy_mib']:.0f} MiB",
         verdict(mem["above_bpy_mib"], TARGETS["mem_mib"])),
    ]
    rows = lambda items: "\n".join("| " + " | ".join(map(str, r)) + " |" for r in items)
    quick = fig["size"] == "quick"
    return {
        **cfg, **{k: m[k] for k in ("cpu", "cores", "ghz", "torch", "threads", "interop_threads",
                                    "bpy", "python")},
        "quick_flag": " --quick" if quick else "",
        "quick_note": " (QUICK: tiny sizes, not a benchmark)" if quick else "",
        "avx512": yes(m["avx512"]), "avx2": yes(m["avx2"]), "fma": yes(m["fma"]), "load": m["load"][0],
        "model": fig["model"], "params": fig["file"]["params"],
        "source": "the shipped model" if fig["model_source"] == "file" else
        "an untrained model of the shipped size (no sar_addon/sar_model.pt); timings equal a "
        "trained model's, the weights do not enter them",
        "gap": gap, "n": gap + 2, "every": gap + 1, "eager_vs_scripted": fig["eager_vs_scripted"],
        "target_rows": rows(targets),
        "latency_rows": rows((k, f"{v['median_ms']:.1f}", f"{v['p95_ms']:.1f}", v["reps"])
                             for k, v in lat.items()),
        "thread_rows": rows((b, f"{v['1']:.1f}", f"{v['2']:.1f}",
                             f"{v['workers']:.1f}" if "workers" in v else "-")
                            for b, v in fig.get("threads", {}).items()),
        "throughput_rows": rows((b, f"{v['gaps_per_s']:.0f}", f"{v['ms_per_call']:.0f}",
                                 f"{v['batch_vs_alone']:.1e}") for b, v in thr.items()),
        "stage_rows": rows((k, f"{v['prepare']:.2f}", f"{v['graphs']:.2f}", f"{v['generate']:.1f}",
                            f"{v['smooth']:.2f}", f"{v['output']:.2f}", v["steps"], v["passes"],
                            v["depth"] or "-") for k, v in st.items()),
        "fill_rows": rows((v["written"], v["keys"], v["windows"], f"{v['total']:.3f}",
                           f"{v['read']:.3f}", f"{v['model']:.3f}", f"{v['convert']:.3f}",
                           f"{v['write']:.3f}", f"{v['reduced_total']:.3f}",
                           f"{v['reduced_keys']} of {v['dense_keys']}") for v in fill.values()),
        "kr_degrees": one["tolerance"][0], "kr_mm": one["tolerance"][1],
        "write_keys": w["keys"], "write_curves": w["curves"], "bulk_keys_per_s": w["bulk_keys_per_s"],
        "naive_keys_per_s": w["naive_keys_per_s"], "write_ratio": w["ratio"],
        "identical": "yes" if w["identical"] else "NO",
        "rss_bpy_mib": fig["rss_bpy_mib"], **mem, "size_mib": fig["file"]["size_mib"],
        "load_first_ms": 1e3 * fig["file"]["load_first_s"],
        "load_median_ms": 1e3 * fig["file"]["load_median_s"],
        "addon_load_ms": 1e3 * fig["file"]["addon_load_s"],
        "per_token_mflop": f["per_token"] / 1e6, "per_gap_mflop": f["per_gap"] / 1e6,
        "no_attention_mflop": f["no_attention"] / 1e6, "counted_mflop": f["counted"] / 1e6,
        "graph": fig["graph"], "steps": st[fig["graph"]]["steps"],
        "passes": st[fig["graph"]]["passes"], "fed": f["fed"],
        "peak": peak, "per_cycle": per_cycle, "achieved": achieved,
        "achieved_pct": 100 * achieved / peak, "big_batch": big_batch, "big_gflops": big_gflops,
        "big_pct": 100 * big_gflops / peak,
    }


def interactive_figures(rf, small, big):
    """The interactive table's rows, final then draft, for a refill of `rf` frames and fills of
    `small` and `big` frames: each (figure, key path into bench_fill's figures, format, target
    or None, whether the target's size was measured)."""
    ms = lambda v: f"{1e3 * v:.1f} ms"
    sec = lambda v: f"{v:.2f} s"
    return [  # (figure, key path, format, target in the figure's unit or None, at the full sizes)
        (f"final: one {GAP_FRAMES}-frame gap, end to end", ("lone", "total"), ms,
         TARGETS["gap_ms"] / 1e3, True),
        ("final: its model stage (model calls, Foot Lock, holds)", ("lone", "model"), ms,
         INTERACTIVE["model_ms"] / 1e3, True),
        (f"final: refill after one key edit, {rf} frames", ("refill", "total"), ms,
         INTERACTIVE["refill_ms"] / 1e3, rf == 3000),
        (f"final: {small} frames, end to end", (f"fill_{small}", "total"), sec,
         TARGETS["fill3000_s"], small == 3000),
        (f"final: the main thread's longest stall during {small} frames", (f"fill_{small}", "stall"),
         ms, INTERACTIVE["stall_ms"] / 1e3, small == 3000),
        (f"final: {big} frames, end to end", (f"fill_{big}", "total"), sec,
         INTERACTIVE["fill30000_s"], big == 30000),
        (f"final: peak memory above bpy's, {big} frames", ("peak_big_mib",),
         lambda v: f"{v:.0f} MiB", TARGETS["mem_mib"], big == 30000),
        (f"draft: one {GAP_FRAMES}-frame gap, end to end", ("lone_draft", "total"), ms, None, True),
        ("draft: its model stage", ("lone_draft", "model"), ms, None, True),
        (f"draft: refill after one key edit, {rf} frames", ("refill_draft", "total"), ms, None, True),
        ("draft: update during a drag (the two gaps beside the key), end to end",
         ("drag_draft", "total"), ms, INTERACTIVE["drag_ms"] / 1e3, rf == 3000),
        ("draft: the drag update's model stage", ("drag_draft", "model"), ms,
         INTERACTIVE["drag_model_ms"] / 1e3, rf == 3000),
        (f"draft: {small} frames, end to end", (f"fill_draft_{small}", "total"), sec,
         INTERACTIVE["draft3000_s"], small == 3000),
        (f"draft: {big} frames, end to end", (f"fill_draft_{big}", "total"), sec, None, True),
    ]


def interactive(fig):
    """The section of bench_fill's figures: this code beside the previous release's, measured in
    the same run, with issue 27's and issue 40's targets; empty without them (older JSON)."""
    it = fig.get("interactive")
    if not it:
        return ""
    cur, prev = it["current"], it.get("previous")
    sizes = [int(k[5:]) for k in cur if k.startswith("fill_") and k[5:].isdigit()]
    big, small = max(sizes), min(sizes)
    ms = lambda v: f"{1e3 * v:.1f} ms"
    figs = interactive_figures(it["refill_frames"], small, big)
    get = lambda d, path: d.get(path[0]) if len(path) == 1 else d.get(path[0], {}).get(path[1])
    rows = []
    for name, path, fmt, target, full in figs:
        now, then = get(cur, path), get(prev, path) if prev else None
        if now is None:
            continue
        rows.append((name, fmt(now), fmt(then) if then is not None else
                     "not in that release" if prev else "not measured (quick)",
                     fmt(target) if target else "-",
                     "-" if not target else verdict(now, target) if full else "not measured (quick)"))
    stages = []
    for what, key in (("one gap", "lone"), ("refill", "refill"), (f"{small} frames", f"fill_{small}"),
                      (f"{big} frames", f"fill_{big}"), ("one gap, draft", "lone_draft"),
                      ("refill, draft", "refill_draft"), (f"{small} frames, draft", f"fill_draft_{small}"),
                      (f"{big} frames, draft", f"fill_draft_{big}")):
        then = prev.get(key, {}) if prev else {}
        for stage in ("check", "read", "model", "convert", "write"):
            if stage in cur.get(key, {}) or stage in then:
                stages.append((what, stage, ms(cur[key].get(stage, 0.0)),
                               ms(then[stage]) if stage in then else "-"))
    table = lambda head, items: "\n".join(
        ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        + ["| " + " | ".join(map(str, r)) + " |" for r in items])
    refill_prev = (f" The previous release has no refill: its figure is a fill of the whole "
                   f"action again ({prev['refill']['gaps']:.0f} gaps)."
                   if prev and prev["refill"]["gaps"] != cur["refill"]["gaps"] else "")
    background = (f" Final fills of {small} frames and more run through the background path "
                  f"(background.FillJob, its model on a worker thread, ticked every "
                  f"{1e3 * cur.get('tick', 0.0):.0f} ms as the operator's timer ticks it; "
                  f"{cur[f'fill_{small}'].get('progress', 0):.0f} progress shares seen on the main "
                  f"thread during {small} frames); the longest stall is the longest time between "
                  f"two ticks' starts beyond that interval, and a fill on the main thread stalls "
                  f"it from start to end." if "tick" in cur else "")
    draft = (" Draft: the one-pass fill (core.quality); its update during a drag moves the key "
             "in the middle of the refill's action again and drafts the gaps beside it in place "
             "(draft.fill_beside), and its model stage is that of the same two gaps through "
             "fill_action." if "drag_draft" in cur else "")
    return (f"## Interactive fill: this code beside the previous release ({it['previous_commit']})\n\n"
            f"`model/tools/bench_fill.py`, run by the bench: the add-on's fill_action in bpy on the "
            f"demo rig, a key every {GAP_FRAMES + 1} frames, Foot Lock on; each code with its own "
            f"model file, in processes of their own (peak memory is each process's own), the "
            f"previous release checked out into a temporary git worktree. The two codes take "
            f"turns over {it.get('rounds', 1)} rounds of processes, and each figure but 30,000 "
            f"frames is its code's fastest round (this VM's speed drifts). One gap: median of "
            f"fills; refill: refill_action after one key's arm rotation is changed, "
            f"{cur['refill']['gaps']:.0f} gaps filled (the key's two and the next ones out, "
            f"whose second pass reads them), median over edits.{refill_prev}{background}{draft}\n\n"
            + table(("figure", "this code", "previous release", "target", "verdict"), rows)
            + "\n\nPer stage (check: refill's look at what changed; model: the model's calls, "
            "Foot Lock and holds):\n\n"
            + table(("fill", "stage", "this code", "previous release"), stages) + "\n")


GAP_FRAMES = 30


def key_reduction(fig):
    """The section of bench_keys' figures (none in figures measured before it)."""
    k = fig.get("key_reduction")
    if k is None:
        return ""
    return (f"\n## Key Reduction where the animator sees it\n\n`model/tools/bench_keys.py`, run "
            f"by the bench: the demo rig filled with Foot Lock, densely and then with Key Reduction "
            f"at its default, each mapped bone's head read from Blender's own pose on every filled "
            f"frame. Joints from the dense fill: {k['max_cm']:.2f} cm at most, {k['mean_cm']:.2f} "
            f"cm on average; {k['keys_per_filled_frame']:.3f} keys per channel and filled frame; "
            f"the reduced fill {k['seconds']:.2f} s.\n")


def render(fig):
    return TEMPLATE.format(**fields(fig), interactive=interactive(fig)) + key_reduction(fig)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m model.tools.bench_report", description=__doc__.split("\n")[0])
    p.add_argument("--json", type=Path, default=ROOT / "docs" / "bench.json")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "BENCH.md")
    args = p.parse_args(argv)
    if not args.json.is_file():
        raise SystemExit(f"bench_report: no figures at {args.json}; measure them with "
                         f"`python3 build.py bench`")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(render(json.loads(args.json.read_text())))
    print(f"model.tools.bench_report: wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
