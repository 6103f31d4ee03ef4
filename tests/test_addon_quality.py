"""The draft tier (issue 40): `--quality final` is the fill as it was, bit for bit, and the
default; `--quality draft` runs one pass of the network (core.quality) and comes back a fill
of the same keys."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import synthetic_bvh  # noqa: E402
from sar_addon import batch  # noqa: E402
from sar_addon.core import quality  # noqa: E402
from sar_addon.core.bvh import read_bvh  # noqa: E402
from sar_addon.core.errors import FillError  # noqa: E402
from sar_addon.core.models import DEFAULT_MODEL  # noqa: E402


def test_choose():
    assert quality.choose("final", "m.pt", "pairs") == ("m.pt", "pairs")
    path, graph = quality.choose("draft", "m.pt", "pairs")
    assert graph == quality.DRAFT_GRAPH == "parallel"
    assert path == ("m.pt" if quality.DRAFT_SOURCE == "sar" else quality.BERT_MODEL)
    with pytest.raises(FillError, match="quality must be one of final, draft, not 'fast'"):
        quality.choose("fast", "m.pt", "pairs")


def test_batch_quality(tmp_path, capsys):
    synthetic_bvh(tmp_path / "clip.bvh", n_frames=61)
    outs = {}
    for q in (None, "final", "draft"):
        out = tmp_path / f"{q}.bvh"
        args = [str(tmp_path / "clip.bvh"), "--key-every", "30", "--model", str(DEFAULT_MODEL),
                "--output", str(out)] + (["--quality", q] if q else [])
        assert batch.main(args) == 0, capsys.readouterr().err
        outs[q] = out.read_bytes()
    assert outs[None] == outs["final"] != outs["draft"]
    final, draft = (read_bvh(tmp_path / f"{q}.bvh") for q in ("final", "draft"))
    assert np.array_equal(final.values[[0, 30, 60]], draft.values[[0, 30, 60]])
    assert np.isfinite(draft.values).all()


def test_fill_with_sar_fills_at_the_panels_quality(tmp_path):
    import sar_addon
    from addon_clip import curves_co, import_bvh, thin
    from sar_addon.blender import fill
    from sar_addon.ui import operators
    synthetic_bvh(tmp_path / "clip.bvh", n_frames=61)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sar_addon.register()
    try:
        s, got = bpy.context.scene.sar, {}

        def armature():
            arm = import_bvh(tmp_path / "clip.bvh")
            thin(arm, [1, 31, 61])
            bpy.context.view_layer.objects.active = arm
            return arm

        assert s.quality == "FINAL"  # the default: SAR as it was
        for q in ("FINAL", "DRAFT"):
            arm, s.quality = armature(), q
            assert bpy.ops.anim.sar_fill() == {"FINISHED"}
            got[q] = curves_co(arm)
        kwargs = operators.fill_kwargs(s)
        del kwargs["keyframes"]
        assert kwargs["graph"] == quality.DRAFT_GRAPH
        arm = armature()
        fill.fill_action(arm, model=operators.fill_model(s), **kwargs)
        want = curves_co(arm)
        assert all(np.array_equal(want[k], v) for k, v in got["DRAFT"].items())
        assert not all(np.array_equal(got["FINAL"][k], v) for k, v in got["DRAFT"].items())
    finally:
        sar_addon.unregister()
