"""The add-on and the evaluation fill through one pipeline (sar_addon.core.pipeline): a clip filled
by the operator, with the panel's defaults, is keyed exactly as the evaluation's path fills the
same keys (long_sequences.addon_fill, finished as its "SAR + foot lock" row)."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, synthetic_bvh, thin  # noqa: E402
import sar_addon  # noqa: E402
from model.eval import long_sequences as L  # noqa: E402
from model.eval.evaluate import load_model as eval_model  # noqa: E402
from sar_addon.blender import fill  # noqa: E402
from sar_addon.blender.rig import Rig  # noqa: E402
from sar_addon.core import models  # noqa: E402
from sar_addon.core.models import load_model  # noqa: E402

KEYS = np.array([1, 31, 61, 91])


@pytest.fixture
def filled(tmp_path):
    """A synthetic clip thinned to KEYS in a 30 fps scene (the evaluation's rate: a BVH's Frame
    Time, 0.0333333, would set the scene a hair off it), filled by the operator."""
    path = tmp_path / "clip.bvh"
    synthetic_bvh(path, n_frames=KEYS[-1])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sar_addon.register()
    try:
        arm = import_bvh(path)
        thin(arm, KEYS.tolist())
        bpy.context.scene.render.fps, bpy.context.scene.render.fps_base = 30, 1.0
        bpy.context.view_layer.objects.active = arm
        # from cold: windows the add-on's model kept from earlier fills were filled in other
        # batches, which changes them by float rounding (docs/BENCH.md, "Throughput")
        load_model(models.DEFAULT_MODEL).windows.clear()
        assert bpy.ops.anim.sar_fill(keyframes="KEYED", range="KEYS") == {"FINISHED"}
        yield arm
    finally:
        sar_addon.unregister()


def test_the_operator_keys_what_the_evaluation_scores(filled):
    if not models.DEFAULT_MODEL.is_file():
        pytest.skip("sar_addon/sar_model.pt is absent; run `python3 build.py export`")
    arm = filled
    written = curves_co(arm)
    rig = Rig(arm, load_model(models.DEFAULT_MODEL))
    keyed = rig.sample(KEYS.astype(np.float64))  # the keys, which the fill leaves as they are
    q, r = rig.to_canonical(keyed, KEYS)
    # the evaluation's path: the same keys from frame 0, a model loaded as build.py eval does
    model = models.TorchModel(eval_model(models.DEFAULT_MODEL))
    at = KEYS - KEYS[0]
    quats, roots = np.zeros((at[-1] + 1,) + q.shape[1:]), np.zeros((at[-1] + 1, 3))
    quats[at], roots[at] = q, r
    [(fq, fr)] = L.finished(model, *L.addon_fill(model, [quats], [roots], [at],
                                                 models.DEFAULT_GRAPH), foot_lock=True)
    frames, values = fill.to_channels(rig, KEYS, keyed, fq, fr)
    compared = 0
    for bone, vals in zip(rig.bones, values):
        for c, (data_path, index, _, _) in enumerate(bone.curves):
            co = written[data_path, index]
            got = co[np.isin(co[:, 0], frames), 1]
            np.testing.assert_array_equal(got, vals[:, c].astype(np.float32))
            compared += len(got)
    assert len(frames) == KEYS[-1] - KEYS[0] + 1 - len(KEYS)
    assert compared == len(frames) * sum(len(b.curves) for b in rig.bones)
    # the fill is the model's, not the keys' interpolation: Foot Lock and the model moved it
    assert np.abs(values[0] - np.interp(frames, KEYS, keyed[0][:, 0])[:, None]).max() > 1e-3
