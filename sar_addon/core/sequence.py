"""Fill whole sequences between their keys with a model: the windowing that the add-on and
`build.py eval` share, in numpy (torch is imported only to load a TorchScript model).

Each gap between two keys is one model window, and every window of one length runs in one
batch. Then each gap is filled again (`around`) in a window that also holds AROUND frames of
that first fill on either side of it, the neighbouring keys among them, as known frames: the
model, trained on context after a gap as well as before it, takes the speed into and out of
the gap from its neighbours, so the motion carries through each key. The middle of each gap,
away from its keys, eases back onto the first fill (MIDDLE), which was the more accurate there.
The cuts that lost to it (key windows, span windows, chained context) live in
model/eval/ablation_windows.py, for their rows in docs/RESULTS.md.

A fill can be asked for some gaps only (`only`): every gap's first pass runs, the second pass
of those gaps alone, which gives them what a fill of every gap gives them. The add-on's fill of
a range asks for the gaps inside it, and its context gaps beside it keep their first fill.
"""
import hashlib
import warnings
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from . import mapping
from . import rotations as rot

AROUND = 5     # frames of the first fill known on either side of a gap in its second pass
BATCH = 128    # windows per model call: a 30,000-frame clip's 1,000 gaps at once cost 0.4 GB more
WINDOWS = 2048  # windows' fills a TorchModel keeps (TorchModel.fill): 2,000 gaps, 50 MB at most
GRAPHS = ("pipeline", "pipeline_nosmooth", "pairs", "binary", "ar")  # the SAR graph kinds, everywhere
# what a fill runs unless told: the pipeline's order two frames a step, half its sequential
# steps for the same accuracy (docs/MODEL.md, run v21)
DEFAULT_GRAPH = "pairs"
DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "sar_model.pt"  # the model the extension ships
ANGLE_LIMIT = 4 * np.pi  # radians of axis-angle; the model's own output stays within pi
ROOT_REACH = 10.0        # metres a filled hip may stray beyond its window's known hips
# where a gap keeps its second pass: within MIDDLE[0] model frames of a key, eased onto the
# first fill over the next MIDDLE[1] (_middle). The second pass carries the motion through the
# keys; in the middle of a gap the first fill was the more accurate (docs/MODEL.md)
MIDDLE = (3, 16)


class FillError(ValueError):
    """A fill that cannot go ahead; the message says why and what to do."""


class TorchModel:
    """The TorchScript SAR model behind the numpy interface of `fill_chains`."""

    def __init__(self, module, path=""):
        self.module, self.path = module, str(path)
        schema = str(getattr(module.fill, "schema", ""))  # older files have no `mirrored`
        self.unmirrored = "mirrored" in schema
        try:
            self.joint_names = tuple(module.joint_names)
            self.parents = tuple(int(p) for p in module.parent_list)
            self.offsets = np.asarray(module.offsets, dtype=np.float64)  # (J, 3) metres
            self.max_frames = int(module.max_frames)
            self.version = str(module.version)
            self.fps = float(module.fps)
        except (AttributeError, RuntimeError) as e:
            raise FillError(f"model file {self.path} lacks the SAR interface ({e}); "
                            f"export it with `python3 build.py export`") from None
        self.graph_kinds = tuple(getattr(module, "graph_kinds", ()))  # older files lack it
        self.per_joint = bool(getattr(module, "known_per_joint", False))  # and this
        self.sides = hasattr(module, "fill_side")  # and this
        self.windows = OrderedDict()  # the last WINDOWS windows' fills, by their inputs

    def fill(self, rotations, root, known, graph, spacing=8, mirrored=True):
        """`mirrored` is the module's own default; a model file older than it takes no such
        argument and always runs mirror-averaged. A window filled before, with the same inputs
        and options, is not filled again: a refill's first pass reads the gaps beside the
        edited key, which the fill before it filled already."""
        ids = [hashlib.sha1(b"".join([rotations[i].tobytes(), root[i].tobytes(),
                                      known[i].tobytes(), repr((rotations.shape[1:],
                                      known.shape[1:], graph, spacing, mirrored)).encode()])
                            ).digest() for i in range(len(rotations))]
        todo = [i for i, k in enumerate(ids) if k not in self.windows]
        if todo:
            r, t = self._run(rotations[todo], root[todo], known[todo], graph, spacing, mirrored)
            for j, i in enumerate(todo):
                self.windows[ids[i]] = (r[j].copy(), t[j].copy())  # not views of the call's batch
        for k in ids:
            self.windows.move_to_end(k)
        out = [self.windows[k] for k in ids]
        while len(self.windows) > WINDOWS:
            self.windows.popitem(last=False)
        return np.stack([o[0] for o in out]), np.stack([o[1] for o in out])

    def _run(self, rotations, root, known, graph, spacing, mirrored):
        """The model's fill of every window (the arrays contiguous).

        The windows are shared out over as many workers as torch has threads, each a model
        call of its own on one torch thread. A generation is a chain of small sequential steps:
        a second torch thread cannot split their ops (they are too small, and it slowed the
        calls down), but a second worker runs another share of the windows side by side
        (docs/BENCH.md, "Threads"); a lone window's two halves of the mirror average
        (`fill_side`) run side by side the same way. Which windows share a call changes a fill
        by float rounding alone (docs/BENCH.md, "Throughput")."""
        import torch
        extra = [] if mirrored or not self.unmirrored else [False]
        inputs = [torch.from_numpy(a) for a in (rotations, root, known)]

        def run(part):
            with torch.jit.optimized_execution(False):  # the profiling passes cost seconds per call
                out = self.module.fill(*(a[part] for a in inputs), graph, spacing, *extra)
            return out[0].numpy(), out[1].numpy()

        def side(k):
            with torch.jit.optimized_execution(False):
                return self.module.fill_side(*inputs, graph, spacing, k)

        threads = torch.get_num_threads()
        halves = (mirrored and len(rotations) == 1 and threads > 1 and self.sides
                  and rotations.shape[1] <= self.max_frames)
        torch.set_num_threads(1)
        try:
            if halves:
                (q, r), (mq, mr) = _workers(2).map(side, (0, 1))
                out = self.module.join_sides(*inputs, q, r, mq, mr)
                return out[0].numpy(), out[1].numpy()
            cuts = np.linspace(0, len(rotations), min(threads, len(rotations)) + 1).round().astype(int)
            parts = [slice(a, b) for a, b in zip(cuts[:-1], cuts[1:])]
            outs = [run(parts[0])] if len(parts) == 1 else list(_workers(len(parts)).map(run, parts))
        finally:
            torch.set_num_threads(threads)
        return np.concatenate([o[0] for o in outs]), np.concatenate([o[1] for o in outs])


_POOL = {}  # the workers of TorchModel.fill ("size", "pool"), kept: a new thread's first model
# call costs more than the next ones


def _workers(n):
    """A thread pool of at least n workers, made once (and again should more be asked for)."""
    if _POOL.get("size", 0) < n:
        if "pool" in _POOL:
            _POOL["pool"].shutdown(wait=False)
        _POOL.update(size=n, pool=ThreadPoolExecutor(n, thread_name_prefix="sar-fill"))
    return _POOL["pool"]


class SlerpModel:
    """SLERP of local rotations and linear root between keys; needs no model file."""
    joint_names, parents, offsets, version = mapping.CANONICAL, mapping.CANONICAL_PARENTS, None, "slerp"
    fps = None  # SLERP has no frame rate of its own: it runs on the scene's frames
    path = ""

    def __init__(self, max_frames=10_000):
        self.max_frames = max_frames

    def fill(self, rotations, root, known, graph, spacing=8, mirrored=True):
        """known (B, N), or (B, N, J + 1) per joint and the root last: each joint between its
        own known frames."""
        quats = rot.aa_to_quat(rotations)  # (B, N, J, 4)
        joints = rotations.shape[2]
        known = per_joint(known, joints)
        n = known.shape[1]
        at = np.arange(n)[None, :, None]
        prev = np.maximum.accumulate(np.where(known, at, -1), axis=1)  # (B, N, J + 1)
        nxt = np.minimum.accumulate(np.where(known, at, n)[:, ::-1], axis=1)[:, ::-1]
        inside = (prev >= 0) & (nxt < n)  # between two of its known frames (or on one)
        prev, nxt = np.where(inside, prev, at), np.where(inside, nxt, at)
        t = (at - prev) / np.maximum(nxt - prev, 1)
        q = rot.quat_slerp(np.take_along_axis(quats, prev[..., :-1, None], 1),
                           np.take_along_axis(quats, nxt[..., :-1, None], 1), t[..., :-1])
        r0 = np.take_along_axis(root, prev[..., -1:], 1)
        r = r0 + (np.take_along_axis(root, nxt[..., -1:], 1) - r0) * t[..., -1:]
        out_q = np.where(inside[..., :-1, None], q, quats)
        out_r = np.where(inside[..., -1:], r, root)
        aa = rot.quat_to_aa(out_q).astype(np.float32)
        return (np.where(known[..., :-1, None], rotations, aa),
                np.where(known[..., -1:], root, out_r.astype(np.float32)))


def per_joint(known, joints):
    """known (B, N), one flag a frame, as (B, N, J + 1), one a joint and the root's position
    last; (B, N, J + 1) as it is (the model's own rule, model/net/network.py)."""
    known = np.asarray(known, dtype=bool)
    return np.repeat(known[..., None], joints + 1, -1) if known.ndim == 2 else known


_MODELS = {}  # path -> (mtime, TorchModel)


def load_torchscript(path):
    """The TorchScript module at `path`, on the CPU, without torch's deprecation warning for
    TorchScript (a user cannot act on it)."""
    import torch
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        return torch.jit.load(str(path), map_location="cpu")


def load_model(path):
    """The TorchScript model at `path`, cached until the file changes."""
    path = Path(path)
    try:
        import torch  # noqa: F401  (is PyTorch there at all)
    except ImportError:
        raise FillError("PyTorch is not installed in Blender's Python; install torch "
                        "(see the add-on's README) and restart Blender") from None
    if not path.is_file():
        raise FillError(f"model file {path} does not exist; set the model path in the SAR panel")
    mtime = path.stat().st_mtime
    if path in _MODELS and _MODELS[path][0] == mtime:
        return _MODELS[path][1]
    try:
        module = load_torchscript(path)
    except Exception as e:  # torch raises RuntimeError, pickle and zip errors for corrupt files
        raise FillError(f"model file {path} is not a TorchScript model ({type(e).__name__}); "
                        f"re-download or re-export it") from None
    model = TorchModel(module, path)
    if model.joint_names != mapping.CANONICAL:
        raise FillError(f"model file {path} is for joints {model.joint_names[:3]}..., not the "
                        f"canonical skeleton; use a SAR Inbetween model")
    _MODELS[path] = (mtime, model)
    return model


def model_grid(keys, ratio):
    """Each key's frame on the model's time grid (model frames since the first key), or an error
    naming the first two keys that would land on one model frame."""
    keys = np.asarray(keys)
    # half up, not to even: keys a model frame apart or more never share one
    at = np.floor((keys - keys[0]) * ratio + 0.5).astype(int)
    close = np.flatnonzero(np.diff(at) < 1)
    if len(close):
        a, b = keys[close[0]], keys[close[0] + 1]
        raise FillError(f"keys at frames {a} and {b} are closer than one model frame; "
                        f"remove one of them")
    return at


def _checked(model, rotations, root, root_in, known, expect, where):
    """The model's output as float64, or an error that names the model file as the cause:
    the shape asked for (`expect`, (B, n, J)), finite, angles within ANGLE_LIMIT and hips
    within ROOT_REACH of each window's known hips (root_in (B, n, 3) where known (B, n))."""
    rotations, root = np.asarray(rotations), np.asarray(root)
    name = f"model file {model.path}" if model.path else "the model"
    if rotations.shape != expect + (3,) or root.shape != expect[:2] + (3,):
        raise FillError(f"{name} returned shapes {rotations.shape} and {root.shape} for {where}, "
                        f"not {expect + (3,)} and {expect[:2] + (3,)}; re-export it")
    rotations, root = rotations.astype(np.float64), root.astype(np.float64)
    known = known if known.ndim == 2 else known[..., -1]  # where the hips' position is known
    for what, x in (("rotations", rotations), ("hip positions", root)):
        if not np.isfinite(x).all():
            raise FillError(f"{name} returned NaN or infinite {what} for {where}; re-export it")
    angle = np.linalg.norm(rotations, axis=-1).max()
    k = known[..., None]
    lo = np.where(k, root_in, np.inf).min(axis=1, keepdims=True)
    hi = np.where(k, root_in, -np.inf).max(axis=1, keepdims=True)
    stray = np.maximum(lo - root, root - hi).max()
    if angle > ANGLE_LIMIT or stray > ROOT_REACH:
        what = f"a rotation of {angle:.3g} rad" if angle > ANGLE_LIMIT else \
            f"a hip {stray:.3g} m away from every key"
        raise FillError(f"{name} returned {what} for {where}, far outside any pose; re-export it")
    return rotations, root


def _trimmed(lo, hi, a, b, too_long):
    """The span lo..hi around a..b shortened while `too_long(lo, hi)`, one step at a time from the
    side that reaches further past a..b (the end at a tie), never into a..b itself."""
    while too_long(lo, hi) and (lo < a or hi > b):
        if hi - b >= a - lo and hi > b:
            hi -= 1
        else:
            lo += 1
    return lo, hi


def _around_window(at, g, around, max_frames):
    """The second pass's window of gap g: (first frame, known rows from it, the gap's key rows),
    with up to `around` frames of the first fill known on either side (fewer at the chain's ends
    or where the window would exceed max_frames); None where not one fits."""
    a, b = int(at[g]), int(at[g + 1])
    lo, hi = _trimmed(max(0, a - around), min(int(at[-1]), b + around), a, b,
                      lambda lo, hi: hi - lo >= max_frames)
    if (lo, hi) == (a, b) or hi - lo >= max_frames:
        return None
    return lo, tuple(range(a - lo + 1)) + tuple(range(b - lo, hi - lo + 1)), (a - lo, b - lo)


def call(model, source, members, graph, spacing, mirrored=True, joints=None):
    """One model call over windows of one length (chain, first frame, known rows from it): the
    checked rotations (B, n, J, 3) and root (B, n, 3). `source` holds each chain's frames;
    `joints`, where given, each chain's knowledge per joint (M, J + 1) besides the known rows
    (partly known frames), or None for a chain without."""
    n = members[0][2][-1] + 1
    known = np.zeros((len(members), n), dtype=bool)
    for j, (_, _, rows) in enumerate(members):
        known[j, list(rows)] = True
    if joints is not None and any(joints[c] is not None for c, _, _ in members):
        if not getattr(model, "per_joint", True):
            raise FillError(f"model file {model.path} ({model.version}) takes whole-pose keys "
                            f"only, and some bones are keyed alone; re-export it (python3 "
                            f"build.py export --file ...) or key whole poses")
        known = per_joint(known, source[members[0][0]][0].shape[1])
        for j, (c, s, _) in enumerate(members):
            if joints[c] is not None:
                known[j] |= joints[c][s:s + n]
    r_in = np.stack([source[c][0][s:s + n] for c, s, _ in members])
    t_in = np.stack([source[c][1][s:s + n] for c, s, _ in members])
    where = f"a window of {n} frames"
    try:
        r_out, t_out = model.fill(r_in, t_in, known, graph, spacing, mirrored)
    except Exception as e:
        raise FillError(f"the model failed on {where}: {e}") from None
    return _checked(model, r_out, t_out, t_in, known, r_in.shape[:3], where)


def batches(windows):
    """Model calls for `windows` [(chain, first frame, known rows, gap's key rows)]: one per
    window length (a call holds windows of different known rows), at most BATCH windows each,
    windows with the same known rows side by side (the model builds each graph once)."""
    by_length = {}
    for w in sorted(windows, key=lambda w: (w[2][-1], w[2], w[0], w[1])):
        by_length.setdefault(w[2][-1], []).append(w)
    return [ws[i:i + BATCH] for ws in by_length.values() for i in range(0, len(ws), BATCH)]


def second_windows(chains, around=AROUND, max_frames=None):
    """{(chain, gap): second-pass window (first frame, known rows, gap's key rows)} of every gap
    that gets one."""
    out = {}
    for c, (_, _, at) in enumerate(chains):
        for g in range(len(at) - 1):
            if at[g + 1] - at[g] > 1 and around > 0:
                w = _around_window(at, g, around, max_frames)
                if w is not None:
                    out[c, g] = w
    return out


def fill_chains(model, chains, *, graph=DEFAULT_GRAPH, spacing=8, around=AROUND, only=None,
                progress=None):
    """Fill each chain's gaps; `chains` are (rotations (K, J, 3) axis-angle, root (K, 3), at (K,)
    model frames of the keys, from 0, increasing), and optionally a fourth item, the chain's
    partly known frames between its keys: (at (P,), rotations (P, J, 3), root (P, 3), known
    (P, J + 1)), which the model generates around their known joints (docs/MODEL.md, "Per-joint
    keys").

    Returns per chain the rotations (M, J, 3) and root (M, 3) of model frames 0..at[-1], keys as
    given. Each gap is a window of its own; with `around`, a second pass fills each gap again
    with up to `around` frames of the first pass's fill known on either side (_around_window),
    every gap from the same first fill, and keeps it near the keys (_middle). `only` (per chain,
    gap indices g: at[g]..at[g + 1]) fills those gaps as a fill of every gap would, and the
    others with their first fill alone (the context that a fill of a range shows Foot Lock
    beside it). `progress` gets the share of windows done.
    """
    if graph not in GRAPHS + ("parallel",):
        raise FillError(f"graph must be one of {', '.join(GRAPHS)}, not {graph!r}")
    outs, joints = [], []
    for aa, root, at, *partial in chains:
        r = np.zeros((at[-1] + 1,) + aa.shape[1:], dtype=np.float32)
        t = np.zeros((at[-1] + 1, 3), dtype=np.float32)
        r[at], t[at] = aa, root
        k = None
        if partial:
            (pat, paa, proot, pknown), = partial
            r[pat], t[pat] = paa, proot
            k = np.zeros((at[-1] + 1, aa.shape[1] + 1), dtype=bool)
            k[pat] = pknown
        outs.append((r, t))
        joints.append(k)
    chains = [c[:3] for c in chains]
    gaps = {(c, g) for c, (_, _, at) in enumerate(chains) for g in range(len(at) - 1)
            if at[g + 1] - at[g] > 1}  # keys on neighbouring frames leave no gap
    want = gaps if only is None else gaps & {(c, g) for c, gs in enumerate(only) for g in gs}
    again = second_windows(chains, around, model.max_frames)
    again = {cg: w for cg, w in again.items() if cg in want}
    total, done = len(gaps) + len(again), 0

    def run(windows, source):
        nonlocal done
        for members in batches(windows):
            r_out, t_out = call(model, source, [m[:3] for m in members], graph, spacing,
                                joints=joints)
            for j, (c, s, _, (a, b)) in enumerate(members):
                outs[c][0][s + a + 1:s + b] = r_out[j, a + 1:b]
                outs[c][1][s + a + 1:s + b] = t_out[j, a + 1:b]
            done += len(members)
            if progress is not None:
                progress(done / total)

    windows = []
    for c, g in gaps:
        a, b = int(chains[c][2][g]), int(chains[c][2][g + 1])
        windows.append((c, a, (0, b - a), (0, b - a)))
    run(windows, outs)
    if again:
        first = [(r.copy(), t.copy()) for r, t in outs]
        run([(c, *w) for (c, _), w in again.items()], first)
        for c, g in again:
            _middle(outs[c], first[c], int(chains[c][2][g]), int(chains[c][2][g + 1]))
    return [(r.astype(np.float64), t.astype(np.float64)) for r, t in outs]


def _middle(out, first, a, b):
    """Gap a..b of a chain's second-pass fill `out` (rotations, root), its middle eased onto the
    first fill `first`: the second pass's frames within MIDDLE[0] model frames of a key, the
    first fill's from MIDDLE[0] + MIDDLE[1] frames in, a smoothstep between (SLERP, lerp)."""
    t = np.arange(a + 1, b)
    x = (np.minimum(t - a, b - t) - MIDDLE[0]) / MIDDLE[1]
    t, x = t[x > 0], np.minimum(x[x > 0], 1.0)  # the frames near the keys stay as they are
    w = (x * x * (3.0 - 2.0 * x))[:, None]
    q = rot.quat_slerp(rot.aa_to_quat(out[0][t]), rot.aa_to_quat(first[0][t]), w)
    out[0][t] = rot.quat_to_aa(q)
    out[1][t] = out[1][t] + (first[1][t] - out[1][t]) * w


def resample(rotations, root, u):
    """A chain's output on the model grid, (M, J, 3) and (M, 3), at model times `u` (n,): SLERP
    and lerp between the two nearest model frames. Returns quats (n, J, 4) and root (n, 3)."""
    return resample_quats(rot.aa_to_quat(rotations), root, u)


def resample_quats(quats, root, u):
    """`resample` of a motion in quaternions (M, J, 4), also the training's and the slow-motion
    check's way of playing a motion slower."""
    u = np.asarray(u, dtype=np.float64)
    i0 = np.clip(np.floor(u).astype(int), 0, max(len(root) - 2, 0))
    i1 = np.minimum(i0 + 1, len(root) - 1)
    w = np.clip(u - i0, 0.0, 1.0)
    return (rot.quat_slerp(quats[i0], quats[i1], w[:, None]),
            root[i0] + (root[i1] - root[i0]) * w[:, None])
