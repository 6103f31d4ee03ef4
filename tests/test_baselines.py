import math

import numpy as np
import pytest

from model.eval.baselines import BASELINES, linear, slerp, zero_velocity
from sar_addon.core.rotations import aa_to_quat, quat_to_aa


def same_rotation(a, b, atol=1e-12):
    """Component-wise equal up to the q / -q sign, per quaternion."""
    err = np.minimum(np.abs(a - b).max(axis=-1), np.abs(a + b).max(axis=-1))
    return bool((err < atol).all())


def keys(n, frames, b=1):
    known = np.zeros((b, n), dtype=bool)
    known[:, frames] = True
    return known


def random_window(b=2, n=9, j=3, seed=0, dtype=np.float64):
    rng = np.random.default_rng(seed)
    quats = rng.normal(size=(b, n, j, 4)).astype(dtype)  # not unit, any sign: keys must survive as is
    root = rng.normal(size=(b, n, 3)).astype(dtype)
    return quats, root


@pytest.mark.parametrize("name", sorted(BASELINES))
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_known_frames_are_bit_identical(name, dtype):
    quats, root = random_window(dtype=dtype)
    known = np.array([[True, False, False, True, False, False, False, False, True],
                      [False, False, True, False, True, True, False, False, False]])
    q, r = BASELINES[name](quats, root, known)
    assert q.dtype == dtype and r.dtype == dtype
    assert q.shape == quats.shape and r.shape == root.shape
    assert np.array_equal(q[known], quats[known]) and np.array_equal(r[known], root[known])
    assert not np.array_equal(q[~known], quats[~known])


def test_slerp_midpoint_hand_case():
    quats = np.zeros((1, 3, 1, 4))
    quats[0, 0, 0] = [1.0, 0.0, 0.0, 0.0]
    quats[0, 2, 0] = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]  # 90 deg about z
    root = np.zeros((1, 3, 3))
    root[0, 2] = [2.0, 0.0, -4.0]
    q, r = slerp(quats, root, keys(3, [0, 2]))
    c, s = math.cos(math.pi / 8), math.sin(math.pi / 8)  # 45 deg about z
    np.testing.assert_allclose(q[0, 1, 0], [c, 0.0, 0.0, s], atol=1e-12)
    np.testing.assert_allclose(r[0, 1], [1.0, 0.0, -2.0])


def constant_velocity(n, omega=0.5):
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    quats = aa_to_quat(axis * omega * np.arange(n)[:, None])[None, :, None]  # (1, N, 1, 4)
    root = (np.array([0.1, 0.0, 1.2]) + np.arange(n)[:, None] * np.array([0.03, 0.01, -0.02]))[None]
    return quats, root


def test_slerp_reproduces_constant_angular_velocity_over_several_keys():
    # 0.5 rad/frame over 10 frames is 4.5 rad in all, so the keys' quaternions cross hemispheres;
    # each key gap spans under pi, where SLERP's shortest path is the true one
    quats, root = constant_velocity(10)
    for frames in ([0, 5], [0, 4, 9], [1, 3, 6, 9]):
        known = keys(10, frames)
        q, r = slerp(quats, root, known)
        lo, hi = frames[0], frames[-1] + 1
        assert same_rotation(q[:, lo:hi], quats[:, lo:hi])
        np.testing.assert_allclose(r[:, lo:hi], root[:, lo:hi], atol=1e-12)


def test_linear_reproduces_linear_axis_angle_motion():
    a0, a1 = np.array([0.1, 0.2, -0.3]), np.array([0.5, -0.4, 0.9])
    t = np.linspace(0.0, 1.0, 7)[:, None]
    aa = a0 + t * (a1 - a0)  # every angle under pi
    quats = aa_to_quat(aa)[None, :, None]
    root = (t * np.array([1.0, 0.5, -2.0]))[None]
    q, r = linear(quats, root, keys(7, [0, 3, 6]))
    np.testing.assert_allclose(quat_to_aa(q[0, :, 0]), aa, atol=1e-12)
    np.testing.assert_allclose(r, root, atol=1e-12)


def test_zero_velocity_holds_previous_key():
    quats, root = random_window(b=1, n=6)
    known = keys(6, [1, 4])
    q, r = zero_velocity(quats, root, known)
    for frame, source in enumerate([1, 1, 1, 1, 4, 4]):  # frame 0 precedes every key: nearest is 1
        assert np.array_equal(q[0, frame], quats[0, source])
        assert np.array_equal(r[0, frame], root[0, source])


@pytest.mark.parametrize("name", ["slerp", "linear"])
def test_interpolators_hold_outside_the_keys(name):
    quats, root = constant_velocity(7)
    q, r = BASELINES[name](quats, root, keys(7, [2, 4]))
    for frame in (0, 1):
        assert same_rotation(q[0, frame], quats[0, 2], atol=1e-9)
        np.testing.assert_allclose(r[0, frame], root[0, 2])
    for frame in (5, 6):
        assert same_rotation(q[0, frame], quats[0, 4], atol=1e-9)
        np.testing.assert_allclose(r[0, frame], root[0, 4])


def test_single_key_fills_everything_with_it():
    quats, root = constant_velocity(5)
    for fill in BASELINES.values():
        q, r = fill(quats, root, keys(5, [3]))
        assert same_rotation(q[0], np.broadcast_to(quats[0, 3], q[0].shape), atol=1e-9)
        np.testing.assert_allclose(r[0], np.broadcast_to(root[0, 3], r[0].shape))


def test_windows_are_filled_independently():
    quats, root = random_window(b=3, n=8, seed=3)
    known = np.array([[True] + [False] * 6 + [True],
                      [False, True, False, False, True, False, True, False],
                      [False] * 5 + [True, False, False]])
    for fill in BASELINES.values():
        q, r = fill(quats, root, known)
        for b in range(3):
            qb, rb = fill(quats[b:b + 1], root[b:b + 1], known[b:b + 1])
            np.testing.assert_allclose(q[b:b + 1], qb)
            np.testing.assert_allclose(r[b:b + 1], rb)


def test_bad_inputs_raise_clear_errors():
    quats, root = random_window(b=1, n=4)
    with pytest.raises(ValueError, match="at least one known frame"):
        slerp(quats, root, np.zeros((1, 4), dtype=bool))
    with pytest.raises(ValueError, match="known must be a bool array"):
        slerp(quats, root, np.ones((1, 4)))
    with pytest.raises(ValueError, match=r"root must be \(B, N, 3\)"):
        linear(quats, root[:, :3], keys(4, [0]))
    with pytest.raises(ValueError, match=r"quats must be \(B, N, J, 4\)"):
        zero_velocity(quats[..., :3], root, keys(4, [0]))
