"""BVH out as it came in (issue 10, item 4): the input's text with only the filled frames' lines
rewritten, in the file's own axes, units and channel order."""
import zipfile
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import import_bvh, model_file, slerp_reference, synthetic_bvh  # noqa: E402
from sar_addon import batch  # noqa: E402
from sar_addon.blender import bvh_out  # noqa: E402
from sar_addon.core import rotations as rot  # noqa: E402
from sar_addon.core.bvh import format_bvh, parse_bvh, read_bvh, split_lines  # noqa: E402
from test_bvh import SMALL  # noqa: E402

CMU = Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu"


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    d = tmp_path_factory.mktemp("bvh_out")
    bvh = synthetic_bvh(d / "clip.bvh", n_frames=95)
    return d / "clip.bvh", bvh, model_file(d / "model.pt", bvh)


def small_clip(path, frames=40, seed=1):
    """SMALL's hierarchy (rotation orders ZXY, XYZ, YXZ, ZYX; a child joint with position channels,
    one without an End Site) with smooth random motion."""
    b = parse_bvh(SMALL)
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2, frames)[:, None, None]
    aa = rng.uniform(0.3, 0.9, (1, 4, 3)) * np.sin(3 * t + rng.uniform(0, 6, (1, 4, 3)))
    b.rotations = rot.aa_to_quat(aa)
    b.positions = np.repeat(b.positions[:1], frames, axis=0)
    b.positions[:, 0] += 20 * np.sin(t[:, 0] + np.arange(3))
    b.positions[:, 3] += 2 * np.cos(t[:, 0] * 2 + np.arange(3))
    path.write_text(format_bvh(b))
    return read_bvh(path)


def motion(path):
    lines = split_lines(Path(path).read_bytes().decode())
    m = next(i for i, l in enumerate(lines) if l.strip() == "MOTION")
    return "".join(lines[:m + 3]), [l for l in lines[m + 3:] if l.split()]


@pytest.mark.parametrize("which", ["synthetic", "small"])
def test_conversion_gives_back_the_files_values(clip, tmp_path, which):
    path = clip[0] if which == "synthetic" else tmp_path / "small.bvh"
    bvh = read_bvh(path) if which == "synthetic" else small_clip(path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = import_bvh(path)
    frames = np.arange(1, len(bvh.values) + 1)
    for shift in (0.0, 50.0):  # the reference only picks among equivalent Euler triples
        got = bvh_out.channel_values(obj, bvh, frames, bvh.values + shift)
        np.testing.assert_allclose(got, bvh.values, atol=1e-4)


def test_every_frame_kept_gives_back_the_input_byte_for_byte(clip, tmp_path, capsys):
    crlf = tmp_path / "crlf.bvh"
    crlf.write_bytes(clip[0].read_bytes().replace(b"\n", b"\r\n"))
    for src in (clip[0], crlf):
        out = tmp_path / f"out-{src.name}"
        assert batch.main([str(src), "--key-every", "1", "--method", "bezier", "--output", str(out)]) == 0
        assert out.read_bytes() == src.read_bytes()
        np.testing.assert_allclose(read_bvh(out).values, read_bvh(src).values, atol=1e-4)


def test_filled_bvh_keeps_header_and_kept_frames_and_fills_in_file_axes(clip, tmp_path):
    path, bvh, model = clip
    out = tmp_path / "out.bvh"
    assert batch.main([str(path), "--key-every", "30", "--method", "sar", "--model", str(model),
                       "--output", str(out)]) == 0
    head_in, rows_in = motion(path)
    head_out, rows_out = motion(out)
    assert head_out == head_in and len(rows_out) == len(rows_in) == 95
    keys = [0, 30, 60, 90]  # file frames; Blender frames 1, 31, 61, 91
    same = [f for f in range(95) if rows_out[f] == rows_in[f]]
    assert same == keys + [91, 92, 93, 94]
    got = read_bvh(out)
    rq, rr = slerp_reference(bvh.rotations, bvh.positions[:, 1], keys)  # the untrained model is SLERP
    assert rot.quat_angle(got.rotations[:91], rq[:91]).max() < 1e-3
    np.testing.assert_allclose(got.positions[:91, 1], rr[:91], atol=1e-2)  # centimetres
    np.testing.assert_allclose(got.positions[:, 2:], bvh.positions[:, 2:], atol=1e-4)  # offsets


@pytest.mark.skipif(not CMU.is_dir(), reason="../shared/data/cmu is absent")
def test_cmu_clip_keeps_its_header_byte_for_byte(tmp_path):
    src = CMU / "131_02.bvh"
    out = tmp_path / "out.bvh"
    assert batch.main([str(src), "--key-every", "60", "--method", "bezier", "--output", str(out)]) == 0
    head_in, rows_in = motion(src)
    head_out, rows_out = motion(out)
    assert head_out == head_in and len(rows_out) == len(rows_in)
    keys = set(range(0, 1201, 60))
    assert all(rows_out[f] == rows_in[f] for f in range(len(rows_in)) if f in keys or f > 1200)
    assert all(rows_out[f] != rows_in[f] for f in range(1, 1200) if f not in keys)
    assert np.isfinite(read_bvh(out).values).all()


def test_bandai_clip_round_trip(bandai_dir, tmp_path):
    with zipfile.ZipFile(bandai_dir / "dataset-1" / "data.zip") as z:
        name = next(n for n in z.namelist() if n.endswith(".bvh"))
        src = tmp_path / "bandai.bvh"
        src.write_bytes(z.read(name))
    out = tmp_path / "out.bvh"
    assert batch.main([str(src), "--key-every", "1", "--method", "bezier", "--output", str(out)]) == 0
    assert out.read_bytes() == src.read_bytes()
    bvh = read_bvh(src)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = import_bvh(src)
    got = bvh_out.channel_values(obj, bvh, np.arange(1, len(bvh.values) + 1), bvh.values)
    again = parse_bvh("".join(motion(src)[0]) + "".join(" ".join(f"{v:.6f}" for v in r) + "\n" for r in got))
    # Blender keeps float32 Euler angles: near gimbal lock single angles move, the rotation does not
    assert np.degrees(rot.quat_angle(again.rotations, bvh.rotations).max()) < 1e-4
    np.testing.assert_allclose(again.positions, bvh.positions, atol=1e-4)


@pytest.mark.parametrize("which", ["synthetic", "small"])
def test_bulk_import_matches_blenders_importer(clip, tmp_path, which):
    from addon_clip import curves_co
    from sar_addon.blender import bvh_in
    from sar_addon.core.bvh import read_text
    path = clip[0] if which == "synthetic" else tmp_path / "small.bvh"
    bvh = read_bvh(path) if which == "synthetic" else small_clip(path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ref = import_bvh(path)
    want, fps = curves_co(ref), bpy.context.scene.render.fps
    modes = {b.name: b.rotation_mode for b in ref.pose.bones}
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = bvh_in.import_bvh(path, read_text(path), bvh)
    got = curves_co(obj)
    assert got.keys() == want.keys() and bpy.context.scene.render.fps == fps
    assert {b.name: b.rotation_mode for b in obj.pose.bones} == modes
    for key in want:
        assert got[key][:, 0].tolist() == want[key][:, 0].tolist() == list(range(1, len(bvh.values) + 1))
        np.testing.assert_allclose(got[key][:, 1], want[key][:, 1], atol=1e-4 if "location" in key[0] else 1e-5)
    assert {k.interpolation for fc in fill_channelbag(obj).fcurves for k in fc.keyframe_points} == {"LINEAR"}
    frames = np.arange(1, len(bvh.values) + 1)
    np.testing.assert_allclose(bvh_out.channel_values(obj, bvh, frames, bvh.values), bvh.values, atol=1e-4)


def fill_channelbag(obj):
    from sar_addon.blender.fcurves import channelbag
    return channelbag(obj)
