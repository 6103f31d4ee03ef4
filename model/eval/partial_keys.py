"""Keys on some bones only (issue 28), scored: whole test clips with a whole-pose key every
KEY_EVERY frames and, between those, joints known apart from the rest of the pose, three ways:

- staggered: in each gap one body part (mapping.PARTS, picked at random) keyed on 1 to 3 frames
  of its own (an animator offsetting the arms from the legs); an arm or a leg keyed so is a pin
  to the add-on (pins.pin_targets), aimed where the poses shown put its end, and so it is here;
- pin: in each gap one foot or hand (pins.LIMBS: the limb's three joints) keyed on one frame,
  its end joint's target where the capture has it then;
- upper body: the spine and both arms known on every frame, the legs and the root (the hips'
  rotation and position) filled with them, as an animator keeping mocap arms over new legs.

Every method gets the same knowledge; the add-on's rows are filled and finished by its pipeline
(sar_addon.core.pipeline). Part of `build.py eval` (`--section partial`); docs/RESULTS.md, "Keys
on some bones only".
"""
import contextlib
import zlib
from dataclasses import dataclass

import numpy as np

from model.eval import long_sequences as L
from model.eval import metrics as M
from sar_addon.core import pipeline
from sar_addon.core.mapping import PARTS
from sar_addon.core.models import DEFAULT_GRAPH, SlerpModel, TorchModel
from sar_addon.core.pins import LIMBS, pin_targets
from sar_addon.core.skeleton import forward_kinematics

KEY_EVERY = 30
MARGIN = 3            # a staggered key or a pin lies at least this many frames from a whole key
STAGGERED = (1, 3)    # staggered keys per gap, fewest and most
UPPER = ("spine", "arm_l", "arm_r")  # the root is not upper body: it is filled with the legs
SEED = "sar-partial-keys-v1"
PER_JOINT_TERMS = ("net.cond.", "net.encoder.joint_known")  # SARNet.condition, joint_known
BEZIER = "Blender default (Bezier of each part's own keys)"
# Row label -> (model kind, graph, knowledge, finishing); None for Blender's own interpolation.
# "full" is the add-on before per-joint keys: every keyed frame a whole key, the bones not keyed
# there as Blender's curves show them; "per joint" gives each joint its own keys; "keys only"
# drops the partly known frames (what per-joint knowledge adds over the whole keys alone).
# Finishing "no pins" leaves meet_pins out, in the settings with pins only.
ROWS = {
    BEZIER: None,
    "SLERP (each part's own keys)": ("slerp", "pipeline", "per joint", ""),
    "SAR, full-pose keys (before issue 28)": ("sar", DEFAULT_GRAPH, "full", ""),
    "SAR, full-pose keys + foot lock": ("sar", DEFAULT_GRAPH, "full", "foot lock"),
    "SAR, per-joint keys": ("sar", DEFAULT_GRAPH, "per joint", ""),
    "SAR, per-joint keys + foot lock": ("sar", DEFAULT_GRAPH, "per joint", "foot lock"),
    "SAR, per-joint keys, pins not met": ("sar", DEFAULT_GRAPH, "per joint", "no pins"),
    "SAR, whole keys only (the others dropped)": ("sar", DEFAULT_GRAPH, "keys only", ""),
    "BERT-like, per-joint keys": ("bert", "parallel", "per joint", ""),
}


@dataclass
class Case:
    """One clip's knowledge in one setting."""
    keys: np.ndarray     # (K,) whole-pose keys, frames from 0
    frames: np.ndarray   # (P,) partly known frames, between the keys
    known: np.ndarray    # (P, J + 1) the joints known there, the root's position last
    pins: list           # [(frame, end joint, target (3,))]: the setting's, or the add-on's

    def mask(self, n):
        """(n, J + 1) what is known on each of n frames: the keys whole."""
        out = np.zeros((n, self.known.shape[1]), dtype=bool)
        out[self.keys] = True
        out[self.frames] |= self.known
        return out


def part_columns(names, part):
    """The known columns of a body part: its joints, and the root's position for the root."""
    cols = [list(names).index(j) for j in PARTS[part]]
    return cols + ([len(names)] if part == "root" else [])


def _inner(k0, k1):
    return np.arange(k0 + MARGIN, k1 - MARGIN + 1)


def staggered(keys, names, pos, rng):
    """(a) In each gap a random part known on 1 to 3 frames of its own."""
    rows = []
    for k0, k1 in zip(keys[:-1], keys[1:]):
        inner = _inner(k0, k1)
        part = list(PARTS)[rng.integers(len(PARTS))]
        count = min(len(inner), rng.integers(STAGGERED[0], STAGGERED[1] + 1))
        rows += [(f, part_columns(names, part)) for f in np.sort(rng.choice(inner, count, False))]
    return _case(keys, names, rows, [])


def pinned(keys, names, pos, rng):
    """(b) In each gap one foot or hand keyed on one frame, a pin: its limb's joints known, its
    end joint's target where the capture's is."""
    rows, pins = [], []
    for k0, k1 in zip(keys[:-1], keys[1:]):
        end = list(LIMBS)[rng.integers(len(LIMBS))]
        f = int(rng.choice(_inner(k0, k1)))
        rows.append((f, [list(names).index(j) for j in LIMBS[end]]))
        pins.append((f, end, pos[f, list(names).index(end)]))
    return _case(keys, names, rows, pins)


def upper_body(keys, names, pos, rng):
    """(c) The spine and arms known on every frame between the keys."""
    cols = [c for p in UPPER for c in part_columns(names, p)]
    frames = np.setdiff1d(np.arange(keys[-1] + 1), keys)
    return _case(keys, names, [(f, cols) for f in frames], [])


def _case(keys, names, rows, pins):
    known = np.zeros((len(rows), len(names) + 1), dtype=bool)
    for i, (_, cols) in enumerate(rows):
        known[i, cols] = True
    return Case(np.asarray(keys), np.array([f for f, _ in rows], dtype=int), known, pins)


SETTINGS = {"staggered": staggered, "pin": pinned, "upper body": upper_body}
ADDON_PINS = ("staggered",)  # the settings whose pins are the add-on's own reading of the keys
DESCRIBE = {
    "staggered": "(a) staggered keys: in each gap one body part, at random, keyed on 1 to 3 frames "
                 f"of its own, at least {MARGIN} frames from the whole keys; an arm or a leg keyed "
                 "so is a pin to the add-on, aimed where Blender's curves put its end",
    "pin": "(b) pins: in each gap one foot or hand (its upper limb, lower limb and end joint) "
           "keyed on one frame, the end joint's target where the capture has it",
    "upper body": "(c) the upper body (spine, neck, head, both arms) known on every frame; the "
                  "legs and the root (the hips' rotation and position) filled, as Fill Selected "
                  "Bones fills them (no pins)",
}


def rng_for(name, setting):
    """The same random knowledge for a clip whatever else is evaluated (--limit, other sections)."""
    return np.random.default_rng(zlib.crc32(f"{SEED}/{setting}/{name}".encode()))


def shown(quats, root, bezier, mask):
    """The poses an animator sees with those keys: the capture's joints where known, Blender's
    curves elsewhere (what the add-on reads on a partly known frame, and what it took as the
    whole pose there before per-joint keys)."""
    j = quats.shape[1]
    return (np.where(mask[:, :j, None], quats, bezier[0]),
            np.where(mask[:, j:], root, bezier[1]))


def addon_pins(skeleton, case, quats, root):
    """The pins the add-on finds among a case's partly known frames (pins.pin_targets: a limb
    keyed where the hips are not), aimed where the shown poses (quats, root (n, ...)) put
    its end."""
    f = case.frames
    return pin_targets(skeleton, f, quats[f], root[f], case.known)


def clips_of(shown_poses, cases, knowledge, pins=True):
    """The pipeline's clips of the shown poses [(quats (n, J, 4), root (n, 3))] with `knowledge`
    "per joint" (each case's partly known frames given per joint, its pins met unless not
    `pins`), "full" (each keyed frame a whole key) or "keys only" (the whole keys alone)."""
    out = []
    for (q, r), c in zip(shown_poses, cases):
        if knowledge == "per joint":
            f = c.frames
            out.append(pipeline.Clip(c.keys, q[c.keys], r[c.keys],
                                     pipeline.Partial(f, q[f], r[f], c.known),
                                     pins=c.pins if pins else ()))
        else:
            at = np.union1d(c.keys, c.frames) if knowledge == "full" else c.keys
            out.append(pipeline.Clip(at, q[at], r[at]))
    return out


def mpjpe_generated(pred, gt, mask, body):
    """(sum of position errors, count) over the generated joints: body joints whose rotation is
    not known on that frame (pred, gt (n, J, 3), mask (n, J + 1))."""
    gen = ~mask[:, :pred.shape[1]]
    gen[:, np.setdiff1d(np.arange(pred.shape[1]), body)] = False
    d = np.linalg.norm(pred - gt, axis=-1)[gen]
    return float(d.sum()), int(d.size)


def pin_errors(pos, case, names):
    """The distance (m) of each pin's end joint from its target on the pin's frame."""
    return [float(np.linalg.norm(pos[f, list(names).index(end)] - target))
            for f, end, target in case.pins]


def bezier_fills(test, sources, root_joint, masks):
    """Blender's interpolation of each clip's keys, every joint between its own: masks {setting:
    [(n, J + 1)] per clip} -> {setting: [(quats, root)]}, importing each clip once."""
    from model.eval.blender_baseline import blender_default_fill, extracted
    out = {s: [] for s in masks}
    for c, name in enumerate(test.names):
        path, member = sources[name]
        with extracted(path, member) if member else contextlib.nullcontext(str(path)) as f:
            q, r = blender_default_fill(f, [(0, m[c]) for m in masks.values()], root_joint)
        for i, s in enumerate(masks):
            out[s].append((q[i], r[i]))
    return out


def evaluate_partial(test, sources, models, skeleton, log=print, bezier=None, rows=ROWS):
    """{"key_every", "clips", "frames", "settings": {setting: {"partial_frames", "pins",
    "generated", "results": {row: {"mpjpe", "jerk_ratio", "pin_mean", "pin_max"}}}}}.

    `models` maps "sar"/"bert" to TorchScript modules (missing ones skip their rows); `sources`
    maps clip names to BVH files for Blender's curves, unless `bezier` gives them ({setting:
    [(quats, root)] per clip, frames 0..last key})."""
    names = list(skeleton.names)
    lengths = np.diff(test.starts)
    clips = [c for c in range(len(test.names)) if L.clip_keys(lengths[c], KEY_EVERY) is not None]
    keys = [L.clip_keys(lengths[c], KEY_EVERY) for c in clips]
    truth = [tuple(np.asarray(x[:k[-1] + 1], dtype=np.float64) for x in test.clip(c))
             for c, k in zip(clips, keys)]
    gt_pos = [forward_kinematics(q, r, skeleton)[1] for q, r in truth]
    cases = {s: [make(k, names, p, rng_for(test.names[c], s))
                 for c, k, p in zip(clips, keys, gt_pos)] for s, make in SETTINGS.items()}
    masks = {s: [cs.mask(len(p)) for cs, p in zip(cases[s], gt_pos)] for s in SETTINGS}
    frames = int(sum(len(p) for p in gt_pos))
    log(f"evaluate: keys on some bones only: {len(clips)} clips, {frames} frames", flush=True)
    report = {"key_every": KEY_EVERY, "clips": len(clips), "frames": frames, "settings": {},
              "models": {k: {"version": str(m.version), "per_joint_terms": per_joint_terms(m)}
                         for k, m in models.items()}}
    if not clips:
        return report
    if bezier is None:
        bezier = bezier_fills(test.subset([test.names[c] for c in clips]), sources,
                              names[skeleton.root], masks)
    wrapped = {k: TorchModel(m) for k, m in models.items()}
    wrapped["slerp"] = SlerpModel()
    n = max(len(p) for p in gt_pos)
    whole = L.padded_known([len(p) for p in gt_pos], keys, n)
    gt_padded = L.padded(gt_pos, n)
    fills = {}
    for s in SETTINGS:
        seen = [shown(q, r, b, m) for (q, r), b, m in zip(truth, bezier[s], masks[s])]
        if s in ADDON_PINS:
            for c, (q, r) in zip(cases[s], seen):
                c.pins = addon_pins(skeleton, c, q, r)
        fills = {k: v for k, v in fills.items() if k[2] == "keys only"}  # the same in each
        results = {}
        for label, how in rows.items():
            if how is None:
                filled = seen
            elif how[0] in wrapped and (how[3] != "no pins" or any(c.pins for c in cases[s])):
                kind, graph, knowledge, finishing = how
                if how[:3] not in fills:
                    log(f"evaluate: {s}: {kind} ({knowledge})", flush=True)
                    fills[how[:3]] = pipeline.generate(wrapped[kind],
                                                       clips_of(seen, cases[s], knowledge),
                                                       fps=M.FPS, graph=graph)
                clips = clips_of(seen, cases[s], knowledge, finishing != "no pins")
                filled = [pipeline.finish(wrapped[kind], c, q, r, fps=M.FPS,
                                          foot_lock=finishing == "foot lock")
                          for c, (q, r) in zip(clips, fills[how[:3]])]
            else:
                continue
            pos = [forward_kinematics(q, r, skeleton)[1] for q, r in filled]
            err = np.sum([mpjpe_generated(p, g, m, skeleton.body)
                          for p, g, m in zip(pos, gt_pos, masks[s])], axis=0)
            pins = [e for p, c in zip(pos, cases[s]) for e in pin_errors(p, c, names)]
            results[label] = {"mpjpe": err[0] / err[1],
                              "jerk_ratio": M.jerk_ratio(L.padded(pos, n), gt_padded, whole),
                              "pin_mean": float(np.mean(pins)) if pins else None,
                              "pin_max": float(np.max(pins)) if pins else None}
        report["settings"][s] = {
            "partial_frames": int(sum(len(c.frames) for c in cases[s])),
            "pins": int(sum(len(c.pins) for c in cases[s])),
            "generated": int(sum(mpjpe_generated(g, g, m, skeleton.body)[1]
                                 for g, m in zip(gt_pos, masks[s]))),
            "results": results}
    return report


def per_joint_terms(module):
    """The largest weight of the terms through which a model sees a partly known frame's own
    joints (docs/MODEL.md, "Per-joint keys"): 0 where they are untrained, None where it has none."""
    import torch
    with torch.no_grad():
        w = [p.abs().max().item() for n, p in module.named_parameters()
             if n.startswith(PER_JOINT_TERMS)]
    return max(w) if w else None


def _f(x, fmt):
    return "n/a" if x is None else format(x, fmt)


def render_partial(report):
    """The section of RESULTS.md, with a plain paragraph on where per-joint knowledge stands."""
    if not report["clips"]:
        return ["", "## Keys on some bones only", "", f"Skipped: no clip of the split has two "
                f"keys {report['key_every']} frames apart."]
    lines = ["", "## Keys on some bones only", "",
             f"Whole test clips with a whole-pose key every {report['key_every']} frames "
             f"({report['clips']} clips, {report['frames']} frames) and, between those keys, some "
             "joints known apart from the rest (issue 28); the knowledge is drawn at random per "
             "clip, the same for every method. MPJPE is over the generated joints only: the body "
             "joints whose rotation is not known on that frame. Jerk ratio as in the long "
             "sequences (over the frames that are not whole keys). Pin error: how far the pinned "
             "end joint (ankle or wrist) is from its target on the pin's frame (in (a) the add-on's "
             "target, where Blender's curves put the end; in (b) the capture's). "
             "Bezier and SLERP interpolate each joint between its own keys (Bezier: Blender's "
             "auto-clamped curves, keyed per bone). \"Full-pose keys\" is the add-on before "
             "per-joint keys: every keyed frame a whole key, the bones not keyed there taken "
             "from Blender's curves at that frame, no pins. \"Per-joint keys\" gives the model "
             "each joint's own keys (docs/MODEL.md, \"Per-joint keys\"), and the add-on's pins "
             "(core.pins.meet_pins: the hips shifted so the end joint meets its target); the "
             "SAR and BERT-like rows are finished as fill_action finishes them (the limit on "
             "holds; Foot Lock where the row says so). SLERP and Bezier get no pins, as in the "
             "add-on. \"Pins not met\" leaves meet_pins out (the model's own fill with the limb "
             "known); \"whole keys only\" drops the partly known frames, so the distance from "
             "it is what the extra keys are worth to the model."
             + (f" Scored on the first {report['limit']} clips of the split: `python3 build.py "
                f"eval --section partial --limit {report['limit']}`."
                if report.get("limit") else "")]
    for s, v in report["settings"].items():
        rows = v["results"]
        lines += ["", f"### {DESCRIBE[s]}", "",
                  f"{v['partial_frames']} partly known frames, {v['generated']} generated "
                  f"joint-frames scored" + (f", {v['pins']} pins." if v["pins"] else "."), "",
                  "| Method | MPJPE, generated joints (m) | x Bezier | Jerk ratio | "
                  "Pin error mean / max (m) |", "|---|---|---|---|---|"]
        base = rows.get(BEZIER, {}).get("mpjpe")
        for m, r in rows.items():
            pin = "n/a" if r["pin_mean"] is None else f"{r['pin_mean']:.4f} / {r['pin_max']:.4f}"
            lines.append(f"| {m} | {r['mpjpe']:.4f} | {_f(base and r['mpjpe'] / base, '.2f')} | "
                         f"{r['jerk_ratio']:.2f} | {pin} |")
        lines += ["", plainly(s, rows)]
    lines += ["", untrained(report.get("models", {}))]
    return lines


def untrained(models):
    """Whether the models' per-joint terms were trained, in words."""
    zero = [m["version"] for m in models.values() if m["per_joint_terms"] == 0]
    if not zero:
        return "The models' per-joint terms are trained (non-zero)."
    return (f"The per-joint terms of {' and '.join(zero)} are zero: these weights were trained "
            "before per-joint keys. They see a partly known frame's joints as its tokens (a lone "
            "one generated first, as a level-1 keyframe) and get them back as given, and the "
            "add-on eases each joint onto its keys; nothing in the weights has learnt to use "
            "them. Two runs that trained the terms (sar-v16 with the whole network, sar-v17 "
            "with the terms alone) did no better here and are not shipped (docs/MODEL.md); "
            "score such files with `--section partial --sar FILE --bert FILE`.")


def plainly(setting, rows):
    """One honest sentence per setting: per-joint SAR against full-pose SAR and Bezier, each
    with Foot Lock as the add-on fills by default where the rows have it."""
    lock = "SAR, per-joint keys + foot lock" in rows
    per = rows.get("SAR, per-joint keys + foot lock" if lock else "SAR, per-joint keys")
    full = rows.get("SAR, full-pose keys + foot lock" if lock else
                    "SAR, full-pose keys (before issue 28)")
    if per is None:
        return "SAR's rows are missing (no model file)."
    out = []
    for name, r in (("full-pose SAR", full), ("Bezier", rows.get(BEZIER))):
        if r is not None:
            word = "below" if per["mpjpe"] < r["mpjpe"] else "not below"
            out.append(f"{word} {name}'s ({per['mpjpe']:.4f} against {r['mpjpe']:.4f} m)")
    text = (f"SAR with per-joint keys{' and Foot Lock' if lock else ''} has an MPJPE "
            + " and ".join(out) + ".")
    if per["pin_max"] is not None:
        word = "within" if per["pin_max"] <= 0.01 else "not within"
        text += f" Its pinned ends are {word} 1 cm of their targets (max {per['pin_max']:.4f} m)."
    alone = rows.get("SAR, whole keys only (the others dropped)")
    plain = rows.get("SAR, per-joint keys")
    if alone is not None and plain is not None:
        text += (f" Without Foot Lock, per-joint keys give {plain['mpjpe']:.4f} m against "
                 f"{alone['mpjpe']:.4f} m from the whole keys alone "
                 f"({plain['mpjpe'] / alone['mpjpe']:.2f} x), a jerk ratio of "
                 f"{plain['jerk_ratio']:.2f} against {alone['jerk_ratio']:.2f}.")
    unmet = rows.get("SAR, per-joint keys, pins not met")
    if unmet is not None and plain is not None:
        why = ("these pins are the add-on's reading of a staggered arm or leg key, aimed where "
               "Blender's curves put its end, so they pull the body toward Blender's curves"
               if setting in ADDON_PINS else "a miss that comes from the spine's or the "
               "shoulders' turn moves the whole body")
        text += (f" Meeting the pins (the hips shifted by the whole miss, "
                 f"{unmet['pin_mean']:.3f} m on average) takes the MPJPE from "
                 f"{unmet['mpjpe']:.4f} to {plain['mpjpe']:.4f} m: {why}.")
    if setting == "upper body":
        text += (" Full-pose SAR keys every frame here, so it generates nothing: its legs are "
                 "Blender's curves (the add-on before per-joint keys refused such a fill, keys "
                 "on consecutive frames).")
    return text
