import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from model.eval.blender_baseline import blender_default_fill, extracted  # noqa: E402
from sar_addon.blender.fcurves import channelbag  # noqa: E402
from sar_addon.core.bvh import read_bvh  # noqa: E402
from sar_addon.core.rotations import quat_angle  # noqa: E402

MEMBER = "data/dataset-1_bow_active_001.bvh"


@pytest.fixture(scope="module")
def clip(bandai_dir):
    with extracted(bandai_dir / "dataset-1" / "data.zip", MEMBER) as path:
        bvh = read_bvh(path)
        yield path, bvh.rotations, bvh.positions[:, bvh.names.index("Hips")] * 0.01


def smoothstep(u):
    return 3 * u ** 2 - 2 * u ** 3


def test_extracted_is_the_zip_member_and_is_removed(bandai_dir):
    import zipfile
    zip_path = bandai_dir / "dataset-1" / "data.zip"
    with extracted(zip_path, MEMBER) as path:
        with open(path, "rb") as f:
            assert f.read() == zipfile.ZipFile(zip_path).read(MEMBER)
    with pytest.raises(FileNotFoundError):
        open(path)


def test_all_known_reproduces_the_file(clip):
    """Proves the inverse of the importer's bone-space conversion is exact."""
    path, quats, root = clip
    q, r = blender_default_fill(path, [(0, np.ones(len(quats), bool))])
    assert q.shape == (1,) + quats.shape and r.shape == (1,) + root.shape
    assert quat_angle(q[0], quats).max() < 1e-4
    assert np.abs(r[0] - root).max() < 1e-5


def test_two_blender_keys_ease_in_and_out():
    """What pressing I twice gives: auto-clamped Bezier keys with flat handles a third of the
    interval long, so the curve between two keys is smoothstep."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ob = bpy.data.objects.new("o", None)
    for frame, value in ((1, 2.0), (31, 5.0)):
        ob.location.x = value
        ob.keyframe_insert("location", index=0, frame=frame)
    fc = channelbag(ob).fcurves[0]
    a, b = fc.keyframe_points
    assert (a.interpolation, a.handle_right_type, b.handle_left_type) == ("BEZIER", "AUTO_CLAMPED",
                                                                         "AUTO_CLAMPED")
    assert tuple(a.handle_right) == pytest.approx((11.0, 2.0))
    assert tuple(b.handle_left) == pytest.approx((21.0, 5.0))
    frames = np.arange(1, 32)
    got = [fc.evaluate(f) for f in frames]
    np.testing.assert_allclose(got, 2.0 + 3.0 * smoothstep((frames - 1) / 30), atol=1e-5)


def test_bulk_keys_equal_keyframe_insert():
    """The fast path (bulk keys, then explicit Bezier and auto-clamped) gives what the UI gives."""
    from model.eval.blender_baseline import fill_curves, scratch_curves
    bpy.ops.wm.read_factory_settings(use_empty=True)
    keys, values, frames = np.array([1.0, 5, 9, 20]), np.array([0.0, 1, 0.5, 2]), np.arange(0, 23.0)
    ob = bpy.data.objects.new("o", None)
    for frame, value in zip(keys, values):
        ob.location.x = value
        ob.keyframe_insert("location", index=0, frame=frame)
    fc = channelbag(ob).fcurves[0]
    got = fill_curves(scratch_curves(1), keys, values[:, None], frames)[:, 0]
    np.testing.assert_allclose(got, [fc.evaluate(f) for f in frames], atol=1e-7)


def test_first_and_last_known_is_blender_bezier(clip):
    path, quats, root = clip
    start, n = 20, 31
    known = np.zeros(n, bool)
    known[[0, -1]] = True
    q, r = blender_default_fill(path, [(start, known)])
    window = slice(start, start + n)
    assert quat_angle(q[0, known], quats[window][known]).max() < 1e-4
    assert np.abs(r[0, known] - root[window][known]).max() < 1e-5
    # The root is an affine map of the location channels, so it eases exactly like each channel.
    u = np.arange(n) / (n - 1)
    expected = root[start] + (root[start + n - 1] - root[start]) * smoothstep(u)[:, None]
    np.testing.assert_allclose(r[0], expected, atol=1e-5)
    assert np.abs(r[0] - root[window]).max() > 1e-3  # inner frames really are generated
    assert quat_angle(q[0, 1:-1], quats[window][1:-1]).max() > 1e-2


def test_windows_together_equal_windows_alone(clip):
    path, quats, _ = clip
    n = 25
    patterns = [np.arange(n) % 6 == 0, np.isin(np.arange(n), [0, 3, 17, 24]), np.arange(n) == 12]
    windows = [(0, patterns[0]), (7, patterns[1]), (len(quats) - n, patterns[2])]
    q, r = blender_default_fill(path, windows)
    for w, window in enumerate(windows):
        q1, r1 = blender_default_fill(path, [window])
        np.testing.assert_array_equal(r[w], r1[0])
        assert quat_angle(q[w], q1[0]).max() < 1e-6
    # constant extrapolation outside the single key of the last window
    np.testing.assert_allclose(r[2], np.broadcast_to(r[2, 12], r[2].shape), atol=1e-6)


@pytest.mark.parametrize("windows, root_joint, message", [
    ([], "Hips", "windows is empty"),
    ([(0, np.ones(5, bool)), (0, np.ones(6, bool))], "Hips", "one common length"),
    ([(125, np.ones(5, bool))], "Hips", r"window 0 starts at frame 125; with N=5 it must start in \[0, 123\]"),
    ([(0, np.zeros(5, bool))], "Hips", "window 0 has no known frame"),
    ([(0, np.ones(5, bool))], "Pelvis", "root joint 'Pelvis' is not in the BVH"),
])
def test_bad_input_says_what_to_fix(clip, windows, root_joint, message):
    with pytest.raises(ValueError, match=message):
        blender_default_fill(clip[0], windows, root_joint=root_joint)


def test_missing_file():
    with pytest.raises(FileNotFoundError, match="does not exist"):
        blender_default_fill("/nonexistent/clip.bvh", [(0, np.ones(3, bool))])
