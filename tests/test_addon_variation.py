"""Variations in Blender: Next Variation refills the gaps (or the selected gap) with the next seed
and keeps the keys, one undo takes it back, the seed is kept on the action so that a file
reopened refills with the same choice, seed 0 is the one fill, and the batch command's --seed
fills the same and refuses a bad seed in one line before it writes anything."""
import re

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, synthetic_bvh, thin  # noqa: E402
from variation_model import latent_model_file  # noqa: E402
import sar_addon  # noqa: E402
from sar_addon import batch  # noqa: E402
from sar_addon.blender import fill, refill, seeds  # noqa: E402
from sar_addon.blender.fcurves import channelbag  # noqa: E402
from sar_addon.core.errors import FillError  # noqa: E402
from sar_addon.core.models import SlerpModel, load_model  # noqa: E402
from sar_addon.ui import variation  # noqa: E402

KEYS = [1, 31, 61, 91]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("variation")
    bvh = synthetic_bvh(d / "clip.bvh", n_frames=91)
    return d / "clip.bvh", latent_model_file(d / "latent.pt", bvh)


@pytest.fixture
def arm(files):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sar_addon.register()
    try:
        obj = import_bvh(files[0])
        thin(obj, KEYS)
        bpy.context.view_layer.objects.active = obj
        bpy.context.scene.sar.model_path = str(files[1])
        bpy.context.scene.sar.use_foot_lock = False
        load_model(files[1]).windows.clear()
        yield obj
    finally:
        sar_addon.unregister()


def same(a, b, frames=None):
    """Whether two curves_co agree bit for bit (on `frames` only, where given)."""
    def cut(co):
        return co if frames is None else co[np.isin(co[:, 0], frames)]
    return a.keys() == b.keys() and all(np.array_equal(cut(a[k]), cut(b[k])) for k in a)


def keyed_values(obj):
    return {k: co[np.isin(co[:, 0], KEYS)] for k, co in curves_co(obj).items()}


def test_next_variation_refills_with_the_next_seed_keeps_the_keys_and_one_undo_takes_it_back(arm):
    keys = keyed_values(arm)
    assert bpy.ops.anim.sar_fill() == {"FINISHED"}
    one = curves_co(arm)
    bpy.ops.ed.undo_push(message="filled")
    assert bpy.ops.anim.sar_next_variation() == {"FINISHED"}
    assert bpy.context.scene.sar.seed == 1
    action = arm.animation_data.action
    assert seeds.stored(action) == {(1, 31): 1, (31, 61): 1, (61, 91): 1}
    assert set(action.keys()) >= {seeds.SEEDS}
    other = curves_co(arm)
    assert not same(other, one) and same(keyed_values(arm), keys)
    name = arm.name
    bpy.ops.ed.undo()
    assert same(curves_co(bpy.data.objects[name]), one)


def undo_names(capfd):
    """The names of the undo steps, oldest first: WindowManager.print_undo_steps prints them
    (Blender's own stdout), the one view of the undo history that bpy gives a script."""
    capfd.readouterr()
    bpy.context.window_manager.print_undo_steps()
    return re.findall(r"name='([^']*)'", capfd.readouterr().out)


def test_the_fill_and_next_variation_name_their_seed_in_one_undo_step_each(arm, capfd, tmp_path):
    s = bpy.context.scene.sar
    bpy.ops.ed.undo_push(message="keys")
    s.seed = 3
    assert bpy.ops.anim.sar_fill() == {"FINISHED"}
    assert undo_names(capfd)[-2:] == ["keys", "Fill with SAR (seed 3)"]  # one step, named
    assert bpy.ops.anim.sar_next_variation() == {"FINISHED"}
    assert undo_names(capfd)[-3:] == ["keys", "Fill with SAR (seed 3)", "Next Variation (seed 4)"]
    s.quality = "DRAFT"
    assert bpy.ops.anim.sar_fill(seed=7) == {"FINISHED"}
    assert undo_names(capfd)[-1] == "Fill with SAR (draft, seed 7)"
    steps = len(undo_names(capfd))
    s.model_path = str(tmp_path / "missing.pt")
    with pytest.raises(RuntimeError, match="missing.pt does not exist"):
        bpy.ops.anim.sar_fill()  # a failed fill pushes no step
    assert len(undo_names(capfd)) == steps
    filled = curves_co(arm)
    name = arm.name
    bpy.ops.ed.undo()  # the draft fill's one step
    bpy.ops.ed.redo()
    assert same(curves_co(bpy.data.objects[name]), filled)


def test_next_variation_of_the_selected_gap_leaves_the_other_gaps_as_they_are(arm):
    assert bpy.ops.anim.sar_fill() == {"FINISHED"}
    one = curves_co(arm)
    for fc in channelbag(arm).fcurves:
        for kp in fc.keyframe_points:
            kp.select_control_point = round(kp.co[0]) in (31, 61)
    assert bpy.ops.anim.sar_next_variation(selected_gap=True) == {"FINISHED"}
    assert seeds.stored(arm.animation_data.action) == {(1, 31): 0, (31, 61): 1, (61, 91): 0}
    now = curves_co(arm)
    assert same(now, one, np.r_[1:31, 62:92]) and not same(now, one, np.arange(32, 61))


def test_seed_0_after_a_variation_is_the_one_fill_again_bit_for_bit(arm, files):
    assert bpy.ops.anim.sar_fill() == {"FINISHED"}
    one = curves_co(arm)
    assert bpy.ops.anim.sar_next_variation() == {"FINISHED"}
    assert bpy.ops.anim.sar_fill(seed=0) == {"FINISHED"}
    assert same(curves_co(arm), one)


def test_the_seed_kept_on_the_action_refills_the_reopened_file_with_the_same_choice(arm, files,
                                                                                     tmp_path):
    assert bpy.ops.anim.sar_fill(seed=3) == {"FINISHED"}
    three = curves_co(arm)
    path, name = tmp_path / "filled.blend", arm.name
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    obj = bpy.data.objects[name]
    action = obj.animation_data.action
    assert seeds.stored(action) == {(1, 31): 3, (31, 61): 3, (61, 91): 3}
    del action[refill.MEMORY]  # every gap filled again, as Live Fill would after an edit
    load_model(files[1]).windows.clear()
    model = load_model(files[1])
    assert refill.refill_action(obj, model=model, foot_lock=False).windows == 3  # stored seeds
    assert same(curves_co(obj), three)


def test_a_failed_next_variation_leaves_the_action_and_its_seeds_as_they_were(arm):
    assert bpy.ops.anim.sar_fill(seed=2) == {"FINISHED"}
    before, stored = curves_co(arm), seeds.stored(arm.animation_data.action)
    with pytest.raises(RuntimeError, match="Fill Selected Gap needs keys selected"):
        for fc in channelbag(arm).fcurves:
            for kp in fc.keyframe_points:
                kp.select_control_point = False
        bpy.ops.anim.sar_next_variation(selected_gap=True)
    with pytest.raises(FillError, match="seed must be a whole number"):
        fill.fill_action(arm, model=SlerpModel(), seed=-1)
    assert same(curves_co(arm), before) and seeds.stored(arm.animation_data.action) == stored
    assert bpy.context.scene.sar.seed == 0


def test_next_variation_as_a_function_counts_the_panel_seed_up(arm, files):
    s = bpy.context.scene.sar
    s.seed = 5
    seed, result = variation.next_variation(arm, s, load_model(files[1]))
    assert seed == 6 == s.seed and result.windows == 3


def test_the_batch_seed_fills_as_the_add_on_and_a_bad_seed_is_one_line(files, tmp_path, capsys):
    src, model = files
    run = lambda out, *more: batch.main([str(src), "--keys", ",".join(map(str, KEYS)),
                                         "--model", str(model), "--no-foot-lock",
                                         "--output", str(out), *more])
    assert run(tmp_path / "zero.blend") == 0 and run(tmp_path / "two.blend", "--seed", "2") == 0
    got = {}
    for name in ("zero", "two"):
        bpy.ops.wm.open_mainfile(filepath=str(tmp_path / f"{name}.blend"))
        obj = next(o for o in bpy.data.objects if o.type == "ARMATURE")
        got[name] = curves_co(obj)
        assert set(seeds.stored(obj.animation_data.action).values()) == {2 if name == "two" else 0}
    assert not same(got["zero"], got["two"])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = import_bvh(src)
    thin(obj, KEYS)
    fill.fill_action(obj, model=load_model(model), seed=2)
    mine = curves_co(obj)  # the batch thins its keys to Bezier first: float rounding apart
    assert mine.keys() == got["two"].keys()
    for k, co in mine.items():  # degrees and centimetres
        np.testing.assert_allclose(co, got["two"][k], rtol=0, atol=1e-3)
    capsys.readouterr()
    for bad in ("-1", "1.5", "x"):
        out = tmp_path / f"bad{bad}.bvh"
        assert run(out, "--seed", bad) == 1
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "--seed" in err and "whole number" in err
        assert not out.exists()
