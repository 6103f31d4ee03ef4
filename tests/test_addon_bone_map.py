"""The bone mapping as the user edits it: saved on the armature, used by the fill and the CLI."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, synthetic_bvh, thin  # noqa: E402
import sar_addon  # noqa: E402
from sar_addon import batch, fill, mapping, rig, ui  # noqa: E402

KEYS = [1, 31, 61]


@pytest.fixture
def renamed(tmp_path):
    """The synthetic clip's armature with bone names no rule maps ("Bone.007"), registered."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sar_addon.register()
    synthetic_bvh(tmp_path / "clip.bvh")
    arm = import_bvh(tmp_path / "clip.bvh")
    thin(arm, KEYS)
    names = {}
    for i, b in enumerate(list(arm.data.bones)):
        names[b.name] = f"Bone.{i:03d}"
        b.name = names[b.name]
    yield arm, names
    sar_addon.unregister()


def test_auto_map_saves_one_row_per_joint(renamed):
    arm, _ = renamed
    assert mapping.missing_core(rig.bone_map(arm))  # nothing maps by name
    assert bpy.ops.anim.sar_map_bones() == {'FINISHED'}
    rows = arm.data.sar_bone_map
    assert [r.joint for r in rows] == list(mapping.CANONICAL) and not any(r.bone for r in rows)


def test_edited_mapping_drives_the_fill(renamed):
    arm, names = renamed
    with pytest.raises(fill.FillError, match=r"core joint\(s\) Hips, Spine"):
        fill.fill_action(arm, model=fill.SlerpModel())
    rig.store_bone_map(arm.data, {j: names[j] for j in mapping.CANONICAL})
    before = curves_co(arm)
    result = fill.fill_action(arm, model=fill.SlerpModel())
    assert result.bones == 22 and result.keys == KEYS
    after = curves_co(arm)
    for key, co in before.items():
        np.testing.assert_array_equal(after[key][np.isin(after[key][:, 0], KEYS)], co)
    assert ("ARMATURE_DATA", "Bones mapped: 22/22") in ui.status_lines(arm, "")


def test_mapping_is_saved_with_the_file_and_read_by_the_cli(renamed, tmp_path):
    arm, names = renamed
    name = arm.name
    rig.store_bone_map(arm.data, {j: names[j] for j in mapping.CANONICAL})
    arm.data.sar_bone_map[mapping.CANONICAL.index("Toes_L")].bone = ""  # the user unmaps a joint
    path = tmp_path / "rig.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    found = rig.bone_map(bpy.data.objects[name])
    assert len(found) == 21 and "Toes_L" not in found and found["Hips"] == names["Hips"]
    sar_addon.unregister()  # the CLI registers what it needs itself
    try:
        out = tmp_path / "out.blend"
        assert batch.main([str(path), "--method", "slerp", "--output", str(out)]) == 0
    finally:
        sar_addon.register()
    bpy.ops.wm.open_mainfile(filepath=str(out))
    keys = curves_co(bpy.data.objects[name])
    toes = f'pose.bones["{names["Toes_L"]}"].rotation_euler', 0
    hips = f'pose.bones["{names["Hips"]}"].rotation_euler', 0
    assert len(keys[hips]) == 61 and len(keys[toes]) == 3  # the unmapped joint is left alone


@pytest.mark.parametrize("edit, message", [
    (lambda rows: setattr(rows[1], "bone", "NoSuchBone"), "joint Hips is mapped to bone 'NoSuchBone'"),
    (lambda rows: setattr(rows[2], "bone", rows[1].bone), "one bone is mapped to two joints"),
])
def test_bad_saved_mapping_is_refused(renamed, edit, message):
    arm, names = renamed
    rig.store_bone_map(arm.data, {j: names[j] for j in mapping.CANONICAL})
    edit(arm.data.sar_bone_map)
    before = curves_co(arm)
    with pytest.raises(fill.FillError, match=message):
        fill.fill_action(arm, model=fill.SlerpModel())
    assert all(np.array_equal(before[k], v) for k, v in curves_co(arm).items())


def test_bones_map_argument_overrides_the_saved_mapping(renamed):
    arm, names = renamed
    rig.store_bone_map(arm.data, {})  # saved, but empty: nothing mapped
    with pytest.raises(fill.FillError, match=r"core joint\(s\) Hips"):
        fill.fill_action(arm, model=fill.SlerpModel())
    result = fill.fill_action(arm, model=fill.SlerpModel(), bones_map={j: names[j] for j in mapping.CORE})
    assert result.bones == len(mapping.CORE)
