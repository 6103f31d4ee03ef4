"""The fill in the editors' menus, Fill Selected Gap, the operator reading the scene's settings,
and the panel's status computed once per change: each undone by one undo."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, model_file, synthetic_bvh, thin  # noqa: E402
import sar_addon  # noqa: E402
from sar_addon.ui import menus, panels as ui  # noqa: E402

KEYS = [1, 31, 61, 91]
HEAD = 'pose.bones["Head"].rotation_euler', 0


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("menus")
    bvh = synthetic_bvh(d / "clip.bvh", n_frames=91)
    return d / "clip.bvh", model_file(d / "model.pt", bvh)


@pytest.fixture
def arm(files):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sar_addon.register()
    obj = import_bvh(files[0])
    thin(obj, KEYS)
    bpy.context.scene.sar.model_path = str(files[1])
    yield obj
    sar_addon.unregister()


class Layout:
    """Records what a draw function puts in a layout: [(idname, text, {property: value})]."""

    def __init__(self, log=None):
        self.log = [] if log is None else log

    def operator(self, idname, text="", icon='NONE'):
        props = type("Props", (), {})()
        self.log.append((idname, text, props.__dict__))
        return props

    def __getattr__(self, name):  # separator, prop, label, column ...: nothing to record
        return lambda *a, **k: Layout(self.log)


def entries(menu):
    draw = [f for f in getattr(bpy.types, menu)._dyn_ui_initialize() if f is menus.draw_fill]
    assert len(draw) == 1, f"{menu} lacks the fill"
    layout = Layout()
    draw[0](type("Menu", (), {"layout": layout})(), bpy.context)
    return layout.log


def undoable(call):
    """Run `call` as its own undo step; return the curves after it and after one undo."""
    bpy.ops.ed.undo_push(message="before")
    assert call() == {"FINISHED"}
    after = curves_co(bpy.data.objects["clip"])
    bpy.ops.ed.undo()
    return after, curves_co(bpy.data.objects["clip"])


@pytest.mark.parametrize("menu", menus.MENUS)
def test_each_menu_fills_and_one_undo_restores(arm, menu):
    before = curves_co(arm)
    (fill_id, _, fill_props), (gap_id, gap_text, gap_props), (bones_id, bones_text, bones_props) \
        = entries(menu)
    assert fill_id == gap_id == bones_id == "anim.sar_fill" and not fill_props
    assert gap_text == "Fill Selected Gap" and gap_props == {"selected_gap": True}
    assert bones_text == "Fill Selected Bones" and bones_props == {"selected_bones": True}
    after, undone = undoable(lambda: bpy.ops.anim.sar_fill('EXEC_DEFAULT', True, **fill_props))
    assert len(after[HEAD]) == 91
    assert all(np.array_equal(undone[k], before[k]) for k in before)
    select(bpy.data.objects["clip"], [31, 61])
    before = curves_co(bpy.data.objects["clip"])
    after, undone = undoable(lambda: bpy.ops.anim.sar_fill('EXEC_DEFAULT', True, **gap_props))
    assert sorted(after[HEAD][:, 0]) == [1] + list(range(31, 62)) + [91]
    assert all(np.array_equal(undone[k], before[k]) for k in before)
    clip = bpy.data.objects["clip"]
    for pb in clip.pose.bones:  # the head alone
        (pb if hasattr(pb, "select") else pb.bone).select = pb.name == "Head"  # 5.0: the pose bone
    before = curves_co(clip)
    after, undone = undoable(lambda: bpy.ops.anim.sar_fill('EXEC_DEFAULT', True, **bones_props))
    assert len(after[HEAD]) == 91
    assert all(np.array_equal(after[k], before[k]) for k in before if '"Head"' not in k[0])
    assert all(np.array_equal(undone[k], before[k]) for k in before)


def test_menus_come_and_go_with_the_add_on(arm):
    sar_addon.unregister()
    try:
        for menu in menus.MENUS:
            assert menus.draw_fill not in getattr(bpy.types, menu)._dyn_ui_initialize()
    finally:
        sar_addon.register()


def select(obj, frames):
    from sar_addon.blender.fcurves import channelbag
    for fc in channelbag(obj).fcurves:
        for k in fc.keyframe_points:
            k.select_control_point = round(k.co[0]) in frames


@pytest.mark.parametrize("frames, message", [
    ([31, 61, 91], "exactly two frames, not frames 31, 61, 91"),
    ([], "exactly two frames, not no frame"),
])
def test_selected_gap_refuses_other_selections(arm, frames, message):
    select(arm, frames)
    before = curves_co(arm)
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.anim.sar_fill(selected_gap=True)
    after = curves_co(arm)
    assert all(np.array_equal(after[k], before[k]) for k in before)


def test_selected_gap_of_neighbours(arm):
    from sar_addon.blender.fcurves import channelbag
    fc = channelbag(arm).fcurves.find(HEAD[0], index=HEAD[1])
    fc.keyframe_points.insert(32, 0.1)
    select(arm, [31, 32])
    with pytest.raises(RuntimeError, match="frames 31 and 32 are next to each other"):
        bpy.ops.anim.sar_fill(selected_gap=True)


def test_operator_reads_the_scenes_settings(arm):
    s = bpy.context.scene.sar
    s.use_key_reduction, s.strength_arm_l = True, 0.0
    before = curves_co(arm)
    after, _ = undoable(lambda: bpy.ops.anim.sar_fill('EXEC_DEFAULT', True))
    counts = [len(co) for co in after.values()]  # Key Reduction, from the scene: some keys fitted
    assert max(counts) > 4 and max(counts) < 91 / 4 and len(after[HEAD]) < 91 / 4  # between the four
    hand = 'pose.bones["Hand_L"].rotation_euler', 0
    np.testing.assert_array_equal(after[hand], before[hand])  # strength 0: no keys on the left arm
    after, _ = undoable(lambda: bpy.ops.anim.sar_fill('EXEC_DEFAULT', True, use_key_reduction=False))
    assert len(after[HEAD]) == 91  # a property the caller sets wins over the setting


def test_status_is_computed_once_per_change(arm, monkeypatch):
    calls = []
    real = ui.status_lines
    monkeypatch.setattr(ui, "status_lines", lambda *a: calls.append(a) or real(*a))
    ui.STATUS.clear()
    panel = type("Panel", (), {"layout": Layout()})()
    for _ in range(3):
        ui.VIEW3D_PT_sar.draw(panel, bpy.context)
    assert len(calls) == 1
    bpy.context.scene.sar.model_path = "/nonexistent/model.pt"
    ui.VIEW3D_PT_sar.draw(panel, bpy.context)
    ui.VIEW3D_PT_sar.draw(panel, bpy.context)
    assert len(calls) == 2
    bpy.ops.anim.sar_map_bones()
    ui.VIEW3D_PT_sar.draw(panel, bpy.context)
    mapped = [t for _, t in next(iter(ui.STATUS.values())) if t.startswith("Bones mapped")]
    arm.data.sar_bone_map[3].bone = ""  # Chest unmapped by hand
    ui.VIEW3D_PT_sar.draw(panel, bpy.context)
    assert len(calls) == 4
    now = [t for _, t in next(iter(ui.STATUS.values())) if t.startswith("Bones mapped")]
    assert mapped == ["Bones mapped: 22/22"] and now == ["Bones mapped: 21/22"]
