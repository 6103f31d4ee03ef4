"""The bone mapping as the user edits it: saved on the armature, used by the fill and the CLI."""
import re

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import curves_co, import_bvh, synthetic_bvh, thin  # noqa: E402
import sar_addon  # noqa: E402
from sar_addon import batch  # noqa: E402
from sar_addon.blender import fill, rig  # noqa: E402
from sar_addon.core import mapping  # noqa: E402
from sar_addon.core.errors import FillError  # noqa: E402
from sar_addon.core.models import SlerpModel  # noqa: E402
from sar_addon.ui import panels as ui  # noqa: E402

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
    with pytest.raises(FillError, match=r"core joint\(s\) Hips, Spine"):
        fill.fill_action(arm, model=SlerpModel())
    rig.store_bone_map(arm.data, {j: names[j] for j in mapping.CANONICAL})
    before = curves_co(arm)
    result = fill.fill_action(arm, model=SlerpModel())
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
    with pytest.raises(FillError, match=message):
        fill.fill_action(arm, model=SlerpModel())
    assert all(np.array_equal(before[k], v) for k, v in curves_co(arm).items())


def test_bones_map_argument_overrides_the_saved_mapping(renamed):
    arm, names = renamed
    rig.store_bone_map(arm.data, {})  # saved, but empty: nothing mapped
    with pytest.raises(FillError, match=r"core joint\(s\) Hips"):
        fill.fill_action(arm, model=SlerpModel())
    result = fill.fill_action(arm, model=SlerpModel(), bones_map={j: names[j] for j in mapping.CORE})
    assert result.bones == len(mapping.CORE)


def test_auto_map_saves_each_joints_reason_and_an_edit_marks_it(tmp_path):
    """Auto-Map on a rig named in part: the panel's rows say "name" or "structure" beside each
    joint, and a bone picked by hand says "edited"."""
    from addon_rigs import mixamo_armature
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sar_addon.register()
    try:
        obj = mixamo_armature()
        for i, b in enumerate(list(obj.data.bones)):
            if "Left" in b.name:
                b.name = f"bone_{i:03d}"
        assert bpy.ops.anim.sar_map_bones() == {'FINISHED'}
        rows = {r.joint: r for r in obj.data.sar_bone_map}
        assert (rows["Hand_R"].bone, rows["Hand_R"].reason) == ("mixamorig:RightHand", "name")
        assert rows["Hand_L"].reason == "structure" and rows["Hand_L"].bone.startswith("bone_")
        assert rows["joint_Root"].bone == "" and rows["joint_Root"].reason == ""
        assert [r.reason for r in obj.data.sar_bone_map].count("structure") == 8  # the left limbs
        rows["Hand_L"].bone = "mixamorig:RightHand"  # the user picks a bone
        assert rows["Hand_L"].reason == "edited"
        shown = {j: (b, why) for j, b, why in rig.mapping_rows(obj)}
        assert shown["Hand_L"] == ("mixamorig:RightHand", "edited")
        assert shown["UpperArm_R"] == ("mixamorig:RightArm", "name")
        assert shown["joint_Root"][1].startswith("the armature object")
    finally:
        sar_addon.unregister()


def renamed_bvh(tmp_path):
    """A BVH whose joints are named Bone.000...: in the canonical rest no structure reads it."""
    bvh = synthetic_bvh(tmp_path / "clip.bvh")
    names = {n: f"Bone.{i:03d}" for i, n in enumerate(bvh.names)}
    bvh.names = [names[n] for n in bvh.names]
    from sar_addon.core.bvh import write_bvh
    write_bvh(tmp_path / "renamed.bvh", bvh)
    return tmp_path / "renamed.bvh", names


def test_map_file_drives_the_batch_command(tmp_path, capsys):
    import json
    src, names = renamed_bvh(tmp_path)
    out = tmp_path / "out.bvh"
    assert batch.main([str(src), "--keys", "1,31,61", "--method", "slerp", "--output", str(out)]) == 1
    assert "core joint(s) Hips" in capsys.readouterr().err and not out.exists()
    (tmp_path / "map.json").write_text(json.dumps({j: names[j] for j in mapping.CANONICAL}))
    assert batch.main([str(src), "--keys", "1,31,61", "--method", "slerp", "--map",
                       str(tmp_path / "map.json"), "--output", str(out)]) == 0
    from sar_addon.core.bvh import read_bvh
    got, want = read_bvh(out), read_bvh(src)
    assert got.names == want.names
    np.testing.assert_allclose(got.values[[0, 30, 60]], want.values[[0, 30, 60]], atol=1e-4)
    assert np.abs(got.values[1:30] - want.values[1:30]).max() > 1e-3  # filled, not copied


def test_show_map_prints_the_mapping_and_writes_nothing(tmp_path, capsys):
    import json
    src, names = renamed_bvh(tmp_path)
    (tmp_path / "map.json").write_text(json.dumps({"Hips": names["Hips"], "Head": names["Head"]}))
    before = sorted(p.name for p in tmp_path.iterdir())
    assert batch.main([str(src), "--show-map", "--map", str(tmp_path / "map.json")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("bone mapping of 'renamed': 2/22 joints mapped; missing core joint(s) Spine")
    rows = {l.split()[0]: l.split(None, 2)[1:] for l in lines[1:]}
    assert list(rows) == list(mapping.CANONICAL)
    assert rows["Hips"] == [names["Hips"], f"--map {tmp_path / 'map.json'}"]
    assert rows["Spine"] == ["-", "not found"]
    synthetic_bvh(tmp_path / "named.bvh")
    assert batch.main([str(tmp_path / "named.bvh"), "--show-map"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "bone mapping of 'named': 22/22 joints mapped"
    assert all(l.split()[1] == l.split()[0] and l.split()[2] == "name" for l in lines[1:])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(before + ["named.bvh"])


@pytest.mark.parametrize("text, message", [
    ('{"Hips": ', r"is not JSON \(line 1, column 10\): give an object of joint: bone names"),
    ('["Hips"]', "must be one JSON object of joint: bone names"),
    ('{"Hips": 3}', "must be one JSON object of joint: bone names"),
    ('{"Pelvis": "Bone.001"}', "names unknown joint\\(s\\) 'Pelvis'; the joints are joint_Root, Hips"),
    ('{"Hips": "NoSuchBone"}', "maps Hips: 'NoSuchBone', which armature 'renamed' lacks"),
])
def test_bad_map_file_is_one_line_and_nothing_is_written(tmp_path, capsys, text, message):
    src, _ = renamed_bvh(tmp_path)
    (tmp_path / "map.json").write_text(text)
    out = tmp_path / "out.bvh"
    assert batch.main([str(src), "--method", "slerp", "--map", str(tmp_path / "map.json"),
                       "--output", str(out)]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and re.search(message, err), err
    assert not out.exists()


def test_output_is_required_unless_showing_the_map(tmp_path, capsys):
    src, _ = renamed_bvh(tmp_path)
    assert batch.main([str(src), "--method", "slerp"]) == 1
    assert capsys.readouterr().err == ("sar_addon.batch: error: --output is required (or --show-map "
                                       "to print the bone mapping)\n")
