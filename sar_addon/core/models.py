"""The models a fill runs, behind one numpy interface (`fill(rotations, root, known, graph,
spacing)`): the TorchScript SAR model file (the README's "Model interface") and SLERP, which needs
no file. torch is imported only to load and run a model file.
"""
import hashlib
import warnings
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from . import mapping
from . import rotations as rot
from .errors import FillError

WINDOWS = 2048  # windows' fills a TorchModel keeps (TorchModel.fill): 2,000 gaps, 50 MB at most
GRAPHS = ("pipeline", "pipeline_nosmooth", "pairs", "binary", "ar")  # the SAR graph kinds, everywhere
ABLATIONS = ("pipeline_nosmooth",)  # kinds a model file takes for the evaluation's rows alone
FILL_GRAPHS = tuple(g for g in GRAPHS if g not in ABLATIONS)  # the orders a user fills by
KINDS = GRAPHS + ("parallel",)  # every graph a model file fills on: the SAR kinds, one pass
# what a fill runs unless told: the pipeline's order two frames a step, half its sequential
# steps for the same accuracy (docs/MODEL.md, run v21)
DEFAULT_GRAPH = "pairs"
DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "sar_model.pt"  # the model the extension ships


class TorchModel:
    """The TorchScript SAR model behind the numpy interface of `fill_chains`."""

    def __init__(self, module, path=""):
        self.module, self.path = module, str(path)
        schema = str(getattr(module.fill, "schema", ""))  # without `mirrored`: always averaged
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
        self.graph_kinds = tuple(getattr(module, "graph_kinds", ()))  # () where a file names none
        self.per_joint = bool(getattr(module, "known_per_joint", False))  # per-joint knowledge
        self.sides = hasattr(module, "fill_side")  # a half of the mirror average alone
        self.latent = int(getattr(module, "latent", 0))  # the variation code's width (0: none)
        self.windows = OrderedDict()  # the last WINDOWS windows' fills, by their inputs

    def fill(self, rotations, root, known, graph, spacing=8, mirrored=True, z=None):
        """`mirrored` is the module's own default; a model file whose fill takes no such
        argument always runs mirror-averaged. `z` (B, latent) float32: each window's
        variation code, for a model with one. A window filled before, with the same inputs
        and options, is not filled again: a refill's first pass reads the gaps beside the
        edited key, which the fill before it filled already."""
        if z is not None and not self.latent:
            raise FillError(f"model file {self.path} ({self.version}) has no variation code; "
                            f"leave z out")
        ids = [hashlib.sha1(b"".join([rotations[i].tobytes(), root[i].tobytes(),
                                      known[i].tobytes(), repr((rotations.shape[1:],
                                      known.shape[1:], graph, spacing, mirrored)).encode()]
                                     + ([] if z is None else [z[i].tobytes()]))
                            ).digest() for i in range(len(rotations))]
        todo = [i for i, k in enumerate(ids) if k not in self.windows]
        if todo:
            r, t = self._run(rotations[todo], root[todo], known[todo], graph, spacing, mirrored,
                             None if z is None else z[todo])
            for j, i in enumerate(todo):
                self.windows[ids[i]] = (r[j].copy(), t[j].copy())  # not views of the call's batch
        for k in ids:
            self.windows.move_to_end(k)
        out = [self.windows[k] for k in ids]
        while len(self.windows) > WINDOWS:
            self.windows.popitem(last=False)
        return np.stack([o[0] for o in out]), np.stack([o[1] for o in out])

    def _run(self, rotations, root, known, graph, spacing, mirrored, z=None):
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
        code = None if z is None else torch.from_numpy(np.ascontiguousarray(z, dtype=np.float32))
        if code is not None:
            extra = [mirrored]  # z comes after mirrored
        inputs = [torch.from_numpy(a) for a in (rotations, root, known)]

        def run(part):
            with torch.jit.optimized_execution(False):  # the profiling passes cost seconds per call
                tail = extra + ([] if code is None else [code[part]])
                out = self.module.fill(*(a[part] for a in inputs), graph, spacing, *tail)
            return out[0].numpy(), out[1].numpy()

        def side(k):
            with torch.jit.optimized_execution(False):
                return self.module.fill_side(*inputs, graph, spacing, k,
                                             *([] if code is None else [code]))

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
    latent = 0  # one fill for given keys: a seed draws its order, which SLERP ignores
    fps = None  # SLERP has no frame rate of its own: it runs on the scene's frames
    path = ""

    def __init__(self, max_frames=10_000):
        self.max_frames = max_frames

    def fill(self, rotations, root, known, graph, spacing=8, mirrored=True, z=None):
        """known (B, N), or (B, N, J + 1) per joint and the root last: each joint between its
        own known frames (one fill: `z` changes nothing)."""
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


def forget(path):
    """Drop the model cached for `path`, so that the next load_model reads the file again (a
    cold load, as model/tools/bench times it)."""
    _MODELS.pop(Path(path), None)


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
