"""A held-out Bandai clip thinned to keys every 30 frames, filled through the operator and the batch
command line, scored like `build.py eval`, and checked against eval's own code on the same windows.

`python3 build.py test tests/test_addon_bandai.py -s` prints the table quoted in the issue notes.
"""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import operator_filled  # noqa: E402
from model.eval import metrics  # noqa: E402
from model.eval.baselines import slerp  # noqa: E402
from model.eval.blender_baseline import blender_default_fill, extracted  # noqa: E402
from model.train.data import split_names  # noqa: E402
from model.eval.evaluate import clip_sources, load_model as eval_model  # noqa: E402
from model.eval.long_sequences import addon_fill, finished  # noqa: E402
from sar_addon.blender.rig import Rig  # noqa: E402
from sar_addon.core import models  # noqa: E402
from sar_addon.core.bvh import read_bvh, write_bvh  # noqa: E402
from sar_addon.core.models import load_model  # noqa: E402
from sar_addon.core.skeleton import Skeleton, forward_kinematics  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "sar_addon" / "sar_model.pt"
FRAMES = 121  # clip frames 0..120, keys at 0, 30, 60, 90, 120 (Blender frames 1, 31, ...)
KEYS = list(range(1, FRAMES + 1, 30))


@pytest.fixture(scope="module")
def clips(bandai_dir, tmp_path_factory):
    """Six test-split clips long enough for five keys, drawn with a fixed seed, cut to FRAMES."""
    if not MODEL.is_file():
        pytest.skip("sar_addon/sar_model.pt is absent; run `python3 build.py export`")
    sources = clip_sources(bandai_dir)
    names = sorted(split_names(list(sources))["test"])
    out, folder = [], tmp_path_factory.mktemp("bandai")
    for i in np.random.default_rng(0).permutation(len(names)):
        zip_path, member = sources[names[i]]
        with extracted(zip_path, member) as tmp:
            bvh = read_bvh(tmp)
        if len(bvh.rotations) >= FRAMES:  # cut to FRAMES, so that no key lies beyond the last one
            bvh.rotations, bvh.positions = bvh.rotations[:FRAMES], bvh.positions[:FRAMES]
            path = folder / Path(member).name
            write_bvh(path, bvh)
            out.append((names[i], path, read_bvh(path)))
        if len(out) == 6:
            return out
    pytest.skip("too few test clips are long enough")


def score(bvh, quats, root):
    """MPJPE (m) of the generated frames over the body joints, against the clip itself."""
    sk = Skeleton.from_bvh(bvh)
    known = np.zeros((1, FRAMES), bool)
    known[0, [k - 1 for k in KEYS]] = True
    gt = forward_kinematics(bvh.rotations[None, :FRAMES], bvh.positions[None, :FRAMES, sk.root] * 0.01, sk)[1]
    pos = forward_kinematics(quats[None], root[None], sk)[1]
    return metrics.mpjpe(pos, gt, known, sk.body)


def read_back(obj):
    rig = Rig(obj, load_model(MODEL))
    return rig.pose(np.arange(1, FRAMES + 1, dtype=np.float64))


def eval_path(path, bvh):
    """The same fills through build.py eval's code: addon_fill finished as its "SAR + foot
    lock" row (the add-on's default: Foot Lock, then the limit on holds), SLERP,
    blender_default_fill."""
    sk = Skeleton.from_bvh(bvh)
    q, r = bvh.rotations[None, :FRAMES], bvh.positions[None, :FRAMES, sk.root] * 0.01
    known = np.zeros((1, FRAMES), bool)
    known[0, [k - 1 for k in KEYS]] = True
    model = models.TorchModel(eval_model(MODEL))
    [sar] = finished(model, *addon_fill(model, q, r, [np.array(KEYS) - 1], "pipeline"), True)
    return {"sar": sar, "slerp": tuple(a[0] for a in slerp(q, r, known)),
            "bezier": tuple(a[0] for a in blender_default_fill(path, [(0, known[0])]))}


def operator_fill(path):
    with operator_filled(path, KEYS) as arm:
        return read_back(arm)


def test_sar_beats_blenders_default_through_the_operator(clips):
    rows = []
    for name, path, bvh in clips:
        ref = eval_path(path, bvh)
        rows.append((score(bvh, *operator_fill(path)), score(bvh, *ref["slerp"]),
                     score(bvh, *ref["bezier"]), score(bvh, *ref["sar"])))
        print(f"\n{name}: SAR {rows[-1][0]:.4f} (eval's code {rows[-1][3]:.4f}), "
              f"SLERP {rows[-1][1]:.4f}, Blender default {rows[-1][2]:.4f}", end="")
    sar, slerp_, bezier, sar_eval = np.mean(rows, axis=0)
    print(f"\nmean MPJPE (m) over {len(rows)} clips, keys every 30 frames: SAR {sar:.4f}, "
          f"SLERP {slerp_:.4f}, Blender default {bezier:.4f}")
    assert sar == pytest.approx(sar_eval, abs=5e-4)  # the add-on computes what eval computes
    assert sar < bezier


def test_the_batch_command_line_agrees_with_eval(clips, tmp_path):
    name, path, bvh = clips[0]
    ref = {m: score(bvh, *qr) for m, qr in eval_path(path, bvh).items()}
    for method in ("sar", "slerp", "bezier"):
        out = tmp_path / f"{method}.blend"
        subprocess.run([sys.executable, "-m", "sar_addon.batch", str(path), "--key-every", "30",
                        "--frames", f"1:{FRAMES}", "--method", method, "--output", str(out)],
                       cwd=ROOT, check=True, capture_output=True)
        bpy.ops.wm.open_mainfile(filepath=str(out))
        arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
        got = score(bvh, *read_back(arm))
        print(f"\n{name} through the CLI: {method} {got:.4f} (eval's code {ref[method]:.4f})", end="")
        assert got == pytest.approx(ref[method], abs=5e-4), method
