"""CMU motion capture through the batch command: the two clips in tests/fixtures/cmu (another
rig than the training data's: 120 fps, 31 joints, zero-length hip, spine, neck and collar joints)
fill with the SAR model, keys every 60 frames, and are scored against the original under the
project's own BVH reader and forward kinematics, beside Blender's Bezier interpolation."""
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytest.importorskip("torch")

from model.eval.bvh_gaps import errors, kept_and_filled  # noqa: E402
from sar_addon import batch  # noqa: E402
from sar_addon.core.bvh import read_bvh  # noqa: E402

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "cmu"
CLIPS = ("131_02", "131_03")
EVERY = 60


@pytest.fixture(scope="module")
def filled(tmp_path_factory):
    """{(clip, method): (input BVH, output BVH)}, each run once through batch.main."""
    out, tmp = {}, tmp_path_factory.mktemp("cmu")
    for clip in CLIPS:
        src = FIXTURES / f"{clip}.bvh"
        for method in ("sar", "bezier"):
            dst = tmp / f"{clip}_{method}.bvh"
            code = batch.main([str(src), "--key-every", str(EVERY), "--method", method,
                               "--output", str(dst)])
            out[clip, method] = code, read_bvh(src), read_bvh(dst) if dst.exists() else None
    return out


def mpjpe(clip, method, filled):
    _, src, dst = filled[clip, method]  # file frames (Blender frame 1 is file frame 0)
    return errors(src, dst, EVERY).mean()


@pytest.mark.parametrize("clip", CLIPS)
def test_cmu_clip_fills_with_sar(clip, filled):
    code, src, dst = filled[clip, "sar"]
    assert code == 0 and dst is not None
    assert dst.names == src.names and dst.values.shape == src.values.shape
    assert np.isfinite(dst.values).all()
    keep, _ = kept_and_filled(len(src.values), EVERY)
    np.testing.assert_allclose(dst.values[keep], src.values[keep], atol=1e-4)  # the keys, as given
    between = np.setdiff1d(np.arange(keep[-1]), keep)
    assert np.abs(dst.values[between] - src.values[between]).max() > 1.0  # filled, not copied


@pytest.mark.parametrize("clip", CLIPS)
def test_sar_beats_bezier(clip, filled):
    sar, bezier = mpjpe(clip, "sar", filled), mpjpe(clip, "bezier", filled)
    print(f"{clip}: MPJPE SAR {sar:.4f}, Bezier {bezier:.4f} (file units)")
    assert sar < bezier
