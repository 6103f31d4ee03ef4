import zipfile

import numpy as np
import pytest

from sar_addon.core import rotations as rot
from sar_addon.core.bvh import BVHError, format_bvh, parse_bvh, read_bvh, write_bvh

SMALL = """HIERARCHY
ROOT Hips
{
  OFFSET 1 2 3
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Arm
  {
    OFFSET 0 10 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    JOINT Hand
    {
      OFFSET 5 0 0
      CHANNELS 3 Yrotation Xrotation Zrotation
      End Site
      {
        OFFSET 0 2 0
      }
    }
  }
  JOINT Tail {
    OFFSET 0 -1 0
    CHANNELS 6 Zrotation Yrotation Xrotation Xposition Yposition Zposition
  }
}
MOTION
Frames: 2
Frame Time: 0.04
10 20 30 90 0 0 90 0 0 90 90 0 0 0 0 7 8 9
0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 -1 0
"""


def test_parse_small_against_hand_computation():
    b = parse_bvh(SMALL)
    assert b.names == ["Hips", "Arm", "Hand", "Tail"]
    assert b.parents.tolist() == [-1, 0, 1, 0]
    assert b.channels[2] == ("Yrotation", "Xrotation", "Zrotation")
    assert [b.euler_order(j) for j in range(4)] == ["ZXY", "XYZ", "YXZ", "ZYX"]
    np.testing.assert_allclose(b.offsets[1], [0, 10, 0])
    assert list(b.end_sites) == [2]
    np.testing.assert_allclose(b.end_sites[2], [0, 2, 0])
    assert b.frame_time == 0.04
    assert b.rotations.shape == (2, 4, 4) and b.positions.shape == (2, 4, 3)
    h = np.sqrt(0.5)
    np.testing.assert_allclose(b.rotations[0, 0], [h, 0, 0, h], atol=1e-12)  # Z 90
    np.testing.assert_allclose(b.rotations[0, 1], [h, h, 0, 0], atol=1e-12)  # X 90
    # Hand: R = Ry(90) @ Rx(90)
    np.testing.assert_allclose(rot.quat_to_matrix(b.rotations[0, 2]),
                               [[0, 1, 0], [0, 0, -1], [-1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(b.rotations[1], rot.quat_identity((4,)), atol=1e-12)
    np.testing.assert_allclose(b.positions[:, 0], [[10, 20, 30], [0, 0, 0]])
    np.testing.assert_allclose(b.positions[:, 1], [[0, 10, 0], [0, 10, 0]])  # offset
    np.testing.assert_allclose(b.positions[:, 3], [[7, 8, 9], [0, -1, 0]])


def test_write_read_round_trip(tmp_path):
    b = parse_bvh(SMALL)
    rng = np.random.default_rng(0)
    b.rotations = rot.normalize(rng.normal(size=(2, 4, 4)))
    b.positions[:, 0] = rng.uniform(-500, 500, size=(2, 3))
    b.positions[:, 3] = rng.uniform(-5, 5, size=(2, 3))
    write_bvh(tmp_path / "x.bvh", b)
    c = read_bvh(tmp_path / "x.bvh")
    assert c.names == b.names and c.channels == b.channels
    assert c.parents.tolist() == b.parents.tolist() and c.frame_time == b.frame_time
    np.testing.assert_allclose(c.end_sites[2], b.end_sites[2])
    assert rot.quat_angle(b.rotations, c.rotations).max() < 1e-6
    np.testing.assert_allclose(c.positions, b.positions, atol=1e-4)


def test_written_euler_curves_are_continuous():
    b = parse_bvh(SMALL)
    angles = np.radians(np.stack([np.linspace(0, 400, 50)] * 3, axis=-1))  # past a full turn
    b.rotations = np.repeat(rot.matrix_to_quat(rot.euler_to_matrix(angles, "ZXY"))[:, None], 4, 1)
    b.positions = np.repeat(b.positions[:1], 50, axis=0)
    values = np.array([l.split() for l in format_bvh(b).splitlines()[-50:]], float)
    assert np.abs(np.diff(values[:, 3:6], axis=0)).max() < 20


def _break(old, new):
    assert old in SMALL
    return SMALL.replace(old, new, 1)


@pytest.mark.parametrize("text, message", [
    (SMALL.replace("HIERARCHY\n", ""), "t.bvh:1: missing HIERARCHY"),
    (SMALL[:SMALL.index("MOTION")], "t.bvh:24: missing MOTION"),
    (_break("CHANNELS 3 Xrotation", "CHANNELS 2 Xrotation"),
     "t.bvh:9: CHANNELS needs 0 or 3 distinct position and 0 or 3 distinct rotation channels, "
     "found ['Xrotation', 'Yrotation']"),
    (_break("CHANNELS 3 Xrotation Yrotation", "CHANNELS 3 Xrotation Yrotation Yrotation"),
     "t.bvh:9: CHANNELS needs 0 or 3 distinct"),
    (_break("CHANNELS 3 Yrotation", "CHANNELS 3 Wrotation"), "t.bvh:13: unknown channel 'Wrotation'"),
    (_break("CHANNELS 3 Xrotation", "CHANNELS x Xrotation"), "t.bvh:9: CHANNELS count must be an integer, found 'x'"),
    (_break("OFFSET 5 0 0", "OFFSET 5 zero 0"), "t.bvh:12: OFFSET needs 3 numbers, found 'zero'"),
    (_break("JOINT Arm\n  {", "JOINT Arm\n"), "t.bvh:8: expected {, found 'OFFSET'"),
    (_break("  }\n}\nMOTION", "  }\nMOTION"), "t.bvh:24: expected '}' before MOTION"),
    (_break("}\nMOTION", "}\n}\nMOTION"), "t.bvh:25: unexpected '}' after the root joint closed"),
    (_break("0 0 0 7 8 9", "0 0 0 7 8 nine"), "t.bvh:28: non-numeric value 'nine'"),
    (_break("0 0 0 7 8 9", "0 0 0 7 8"), "t.bvh:28: frame has 17 values, the hierarchy declares 18"),
    (_break("Frames: 2", "Frames: 3"), "t.bvh:26: Frames says 3 but 2 frame lines follow"),
    (_break("Frame Time: 0.04", "Frame Time: fast"), "t.bvh:27: Frame Time: needs a number"),
])
def test_errors_name_file_and_line(text, message):
    with pytest.raises(BVHError) as err:
        parse_bvh(text, source="t.bvh")
    assert str(err.value).startswith(message), str(err.value)


def test_read_bvh_names_the_file(tmp_path):
    (tmp_path / "walk.bvh").write_text(_break("OFFSET 5 0 0", "OFFSET 5 0"))
    with pytest.raises(BVHError, match=r"^walk\.bvh:13: OFFSET needs 3 numbers, found 'CHANNELS'"):
        read_bvh(tmp_path / "walk.bvh")


def test_bandai_file(bandai_dir):
    with zipfile.ZipFile(bandai_dir / "dataset-1" / "data.zip") as z:
        name = next(n for n in z.namelist() if n.endswith(".bvh"))
        b = parse_bvh(z.read(name).decode(), source=name)
    assert len(b.names) == 22
    assert b.names[:3] == ["joint_Root", "Hips", "Spine"]
    assert {"Hand_L", "Hand_R", "Toes_L", "Toes_R", "Head"} <= set(b.names)
    assert b.frame_time == pytest.approx(1 / 30, abs=1e-6)
    assert all(c == ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
               for c in b.channels)
    np.testing.assert_allclose(b.positions[:, 0], 0)      # joint_Root does not move
    assert np.ptp(b.positions[:, 1], axis=0).max() > 1    # Hips carries the trajectory
    np.testing.assert_allclose(np.linalg.norm(b.rotations, axis=-1), 1)
    c = parse_bvh(format_bvh(b))
    assert rot.quat_angle(b.rotations, c.rotations).max() < 1e-6
    np.testing.assert_allclose(c.positions, b.positions, atol=1e-4)


@pytest.mark.parametrize("text, message", [
    ("", "t.bvh:1: missing HIERARCHY"),
    (_break("10 20 30", "nan 20 30"), "t.bvh:28: frame 0 (counting from 0), channel Hips Xposition, is nan"),
    (_break("0 0 0 7 8 9", "0 0 0 7 inf 9"), "t.bvh:28: frame 0 (counting from 0), channel Tail Yposition, is inf"),
    (_break("0 0 0 0 -1 0", "0 0 0 0 -1e39 0"), "t.bvh:29: frame 1 (counting from 0), channel Tail Yposition, is -1e+39"),
    (_break("OFFSET 0 10 0", "OFFSET 0 NaN 0"), "t.bvh:8: OFFSET value 'NaN' is not a finite number"),
    (_break("Frame Time: 0.04", "Frame Time: 0"), "t.bvh:27: Frame Time must be a positive number of seconds"),
    (_break("Frame Time: 0.04", "Frame Time: -0.01"), "t.bvh:27: Frame Time must be a positive number"),
    (_break("Frames: 2", "Frames: -2"), "t.bvh:26: Frames must not be negative, found -2"),
    (_break("JOINT Tail", "JOINT Arm"), "t.bvh:20: joint name 'Arm' is used twice"),
    (_break("CHANNELS 3 Xrotation", "CHANNELS \u00b3 Xrotation"), "t.bvh:9: CHANNELS count must be an integer"),
])
def test_more_errors_name_file_and_line(text, message):
    with pytest.raises(BVHError) as err:
        parse_bvh(text, source="t.bvh")
    assert str(err.value).startswith(message), str(err.value)


def test_line_numbers_count_every_newline_style():
    for nl in ("\n", "\r\n", "\r"):
        with pytest.raises(BVHError, match=r"^t\.bvh:12: OFFSET needs 3 numbers"):
            parse_bvh(_break("OFFSET 5 0 0", "OFFSET 5 zero 0").replace("\n", nl), source="t.bvh")
    assert parse_bvh(SMALL.replace("\n", "\r\n")).values.tolist() == parse_bvh(SMALL).values.tolist()


def test_values_keep_the_motion_block_as_read():
    b = parse_bvh(SMALL)
    assert b.values.shape == (2, 18)
    assert b.values[0, :6].tolist() == [10, 20, 30, 90, 0, 0]


def test_binary_and_deeply_nested_files_get_one_line(tmp_path):
    (tmp_path / "bin.bvh").write_bytes(SMALL[:40].encode() + b"\n\xff\xfe\x00garbage")
    with pytest.raises(BVHError, match=r"^bin\.bvh:6: byte 0xff is not text \(UTF-8\)"):
        read_bvh(tmp_path / "bin.bvh")
    deep = "".join(f"JOINT j{i}\n{{\nOFFSET 0 0 0\n" for i in range(2000))
    with pytest.raises(BVHError, match=r"^t\.bvh:\d+: joints nested more than 256 deep"):
        parse_bvh("HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\n" + deep + "MOTION\n", source="t.bvh")
