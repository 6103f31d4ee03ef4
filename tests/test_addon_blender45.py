"""Where Blender 4.5 and 5.0 differ: F-curve creation and actions made with the 4.5 legacy API.

`build.py test` runs these (with every add-on test) on bpy 5.0 and on bpy 4.5 LTS.
"""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, synthetic_bvh, thin  # noqa: E402
from sar_addon.blender import fill  # noqa: E402
from sar_addon.blender.fcurves import channelbag  # noqa: E402
from sar_addon.core.models import SlerpModel  # noqa: E402

HEAD_Y = ('pose.bones["Head"].rotation_euler', 1)


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    path = tmp_path_factory.mktemp("compat") / "clip.bvh"
    synthetic_bvh(path)
    return path


@pytest.fixture
def arm(clip):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = import_bvh(clip)
    thin(obj, [1, 31, 61])
    return obj


def test_fill_creates_a_missing_curve_in_its_bones_group(arm):
    """4.5's channelbag `fcurves.new` has no group_name: the add-on sets the group itself."""
    cbag = channelbag(arm)
    cbag.fcurves.remove(cbag.fcurves.find(HEAD_Y[0], index=HEAD_Y[1]))
    held = arm.pose.bones["Head"].rotation_euler[1]  # the unkeyed channel's value
    fill.fill_action(arm, model=SlerpModel())
    fc = channelbag(arm).fcurves.find(HEAD_Y[0], index=HEAD_Y[1])
    assert fc is not None and fc.group.name == "Head"
    co = curves_co(arm)[HEAD_Y]
    assert co[:, 0].tolist() == list(range(1, 62))
    np.testing.assert_allclose(co[[0, 30, 60], 1], held, atol=1e-6)


@pytest.mark.skipif("fcurves" not in bpy.types.Action.bl_rna.properties,
                    reason="Blender 5 has no legacy Action.fcurves")
def test_action_made_with_the_legacy_api_fills_like_a_layered_one(arm):
    """In 4.5, `action.fcurves.new` puts curves in a layered action's "Legacy Slot"."""
    src = channelbag(arm)
    legacy = bpy.data.actions.new("legacy")
    for fc in src.fcurves:
        new = legacy.fcurves.new(fc.data_path, index=fc.array_index, action_group=fc.group.name)
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        new.keyframe_points.add(len(co) // 2)
        new.keyframe_points.foreach_set("co", co)
        new.update()
    fill.fill_action(arm, model=SlerpModel())
    want = curves_co(arm)
    arm.animation_data.action = legacy
    assert arm.animation_data.action_slot is not None
    fill.fill_action(arm, model=SlerpModel())
    got = curves_co(arm)
    assert got.keys() == want.keys()
    for key in want:
        np.testing.assert_array_equal(got[key], want[key])
