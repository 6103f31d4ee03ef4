"""The batch command with --previous: given an earlier output of the same BVH input, only the gaps
whose keys (or the keys beside them) changed are filled again; every other frame's line is the
earlier output's, byte for byte, and the refilled gaps are what a full run gives them."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import model_file, synthetic_bvh  # noqa: E402
from sar_addon import batch  # noqa: E402
from sar_addon.core.bvh import split_lines  # noqa: E402
from sar_addon.core.errors import FillError  # noqa: E402


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    d = tmp_path_factory.mktemp("previous")
    bvh = synthetic_bvh(d / "clip.bvh", n_frames=71)
    return d / "clip.bvh", model_file(d / "model.pt", bvh, base="spline")


def rows(path):
    lines = split_lines(path.read_text())
    m = next(i for i, l in enumerate(lines) if l.strip() == "MOTION")
    return [l for l in lines[m + 3:] if l.split()]


def edited_input(src, dst, frame):
    """The input with one channel of Blender frame `frame` (a key) changed by 10 degrees."""
    lines = split_lines(src.read_text())
    m = next(i for i, l in enumerate(lines) if l.strip() == "MOTION")
    i = [j for j in range(m + 3, len(lines)) if lines[j].split()][frame - 1]
    vals = lines[i].split()
    vals[10] = f"{float(vals[10]) + 10.0:.6f}"
    lines[i] = " ".join(vals) + "\n"
    dst.write_text("".join(lines))
    return dst


def test_only_the_gaps_that_read_a_changed_key_are_filled_again(clip, tmp_path, capsys):
    src, model = clip
    run = lambda inp, out, *more: batch.main([str(inp), "--key-every", "10", "--model", str(model),
                                              "--no-foot-lock", "--output", str(out), *more])
    assert run(src, tmp_path / "first.bvh") == 0
    edited = edited_input(src, tmp_path / "edited.bvh", 31)  # keys 1, 11, ..., 71: the 4th
    capsys.readouterr()
    assert run(edited, tmp_path / "again.bvh", "--previous", str(tmp_path / "first.bvh")) == 0
    assert "3 of 7 gaps as --previous has them" in capsys.readouterr().out
    assert run(edited, tmp_path / "full.bvh") == 0
    first, again, full = (rows(tmp_path / f"{n}.bvh") for n in ("first", "again", "full"))
    frames = range(1, 72)
    redone = set(range(12, 51))  # 11..21, 21..31, 31..41, 41..51: those that read frame 31
    for f in frames:
        if f in redone or f == 31:
            a = np.array(again[f - 1].split(), float)
            np.testing.assert_allclose(a, np.array(full[f - 1].split(), float), atol=2e-6)
        else:
            assert again[f - 1] == first[f - 1]  # byte for byte
    assert any(again[f - 1] != first[f - 1] for f in redone)


def test_a_previous_output_of_another_clip_is_refused(clip, tmp_path):
    src, model = clip
    other = tmp_path / "other.bvh"
    synthetic_bvh(other, n_frames=50)
    with pytest.raises(FillError) as e:
        batch.run(batch.parse_args([str(src), "--key-every", "10", "--previous", str(other),
                                    "--output", str(tmp_path / "out.bvh")]))
    assert "is not an output of" in str(e.value) and "frame count differs" in str(e.value)
