import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from sar_addon.core import rotations as rot

FAST = settings(max_examples=60, deadline=None)

ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]
finite = st.floats(-1.0, 1.0, allow_nan=False)
vec3 = st.tuples(finite, finite, finite).filter(lambda v: np.linalg.norm(v) > 1e-3)
quat = st.tuples(finite, finite, finite, finite).filter(lambda v: np.linalg.norm(v) > 1e-3) \
    .map(lambda v: np.array(v) / np.linalg.norm(v))
unit_t = st.floats(0.0, 1.0)


def _axis(v):
    return np.array(v) / np.linalg.norm(v)


@FAST
@given(quat)
def test_quat_matrix_round_trip(q):
    m = rot.quat_to_matrix(q)
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(m) == pytest.approx(1.0)
    assert rot.quat_angle(rot.matrix_to_quat(m), q) < 1e-6
    v = np.array([0.3, -1.2, 2.0])
    np.testing.assert_allclose(rot.quat_rotate(q, v), m @ v, atol=1e-12)


@FAST
@given(vec3, st.floats(0.0, np.pi))
def test_aa_quat_matrix_6d_round_trips(axis, angle):
    aa = _axis(axis) * angle
    q = rot.aa_to_quat(aa)
    back = rot.quat_to_aa(q)
    if angle < np.pi - 1e-6:  # at pi, axis and -axis are the same rotation
        np.testing.assert_allclose(back, aa, atol=1e-9)
    m = rot.aa_to_matrix(aa)
    np.testing.assert_allclose(rot.aa_to_matrix(rot.matrix_to_aa(m)), m, atol=1e-9)
    np.testing.assert_allclose(rot.sixd_to_matrix(rot.matrix_to_6d(m)), m, atol=1e-12)


@FAST
@given(vec3, st.sampled_from([0.0, 1e-12, 1e-9, 1e-6, 1e-4, 1e-3]))
def test_axis_angle_near_zero_stays_accurate(axis, angle):
    aa = _axis(axis) * angle
    np.testing.assert_allclose(rot.quat_to_aa(rot.aa_to_quat(aa)), aa, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(rot.matrix_to_aa(rot.aa_to_matrix(aa))), angle,
                               rtol=1e-6, atol=1e-12)


@FAST
@given(vec3, st.sampled_from([1e-9, 1e-7, 1e-5, 1e-3]))
def test_axis_angle_near_pi_stays_accurate(axis, gap):
    aa = _axis(axis) * (np.pi - gap)
    back = rot.matrix_to_aa(rot.aa_to_matrix(aa))
    assert abs(np.linalg.norm(back) - (np.pi - gap)) < 1e-7
    np.testing.assert_allclose(np.abs(back @ _axis(axis)), np.pi - gap, atol=1e-6)
    assert rot.quat_angle(rot.aa_to_quat(back), rot.aa_to_quat(aa)) < 1e-6


@FAST
@given(st.sampled_from(ORDERS), st.tuples(*[st.floats(-np.pi, np.pi)] * 3))
def test_euler_round_trip_every_order(order, angles):
    m = rot.euler_to_matrix(angles, order)
    e = rot.matrix_to_euler(m, order)
    assert abs(e[1]) <= np.pi / 2 + 1e-12
    np.testing.assert_allclose(rot.euler_to_matrix(e, order), m, atol=1e-9)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_gimbal_lock_round_trip(order):
    m = rot.euler_to_matrix([0.4, np.pi / 2, -0.9], order)
    np.testing.assert_allclose(rot.euler_to_matrix(rot.matrix_to_euler(m, order), order), m,
                               atol=1e-9)


def test_euler_order_matches_bvh_convention():
    a = np.radians([30.0, 40.0, 50.0])
    expect = rot.aa_to_matrix([0, 0, a[0]]) @ rot.aa_to_matrix([a[1], 0, 0]) \
        @ rot.aa_to_matrix([0, a[2], 0])
    np.testing.assert_allclose(rot.euler_to_matrix(a, "ZXY"), expect, atol=1e-12)


@FAST
@given(quat)
def test_double_cover(q):
    np.testing.assert_allclose(rot.quat_to_matrix(-q), rot.quat_to_matrix(q), atol=1e-12)
    assert rot.quat_angle(q, -q) < 1e-6
    np.testing.assert_allclose(rot.matrix_to_6d(rot.quat_to_matrix(-q)),
                               rot.matrix_to_6d(rot.quat_to_matrix(q)), atol=1e-12)


@FAST
@given(quat, quat)
def test_slerp_endpoints_and_constant_speed(a, b):
    assert rot.quat_angle(rot.quat_slerp(a, b, 0.0), a) < 1e-6
    assert rot.quat_angle(rot.quat_slerp(a, b, 1.0), b) < 1e-6
    t = np.linspace(0, 1, 9)
    path = rot.quat_slerp(a, b, t)  # (9, 4)
    steps = rot.quat_angle(path[1:], path[:-1])
    total = rot.quat_angle(a, b)
    np.testing.assert_allclose(steps, total / 8, atol=1e-6)


@FAST
@given(quat, quat, unit_t)
@example(np.array([0.0, 0, 0, 1]), np.array([0.0, 0, 1, 0]), 0.5)  # a tie: half turns about z, y
def test_slerp_takes_the_short_path(a, b, t):
    np.testing.assert_allclose(rot.quat_to_matrix(rot.quat_slerp(a, -b, t)),
                               rot.quat_to_matrix(rot.quat_slerp(a, b, t)), atol=1e-9)
    assert rot.quat_angle(a, rot.quat_slerp(a, -b, t)) <= rot.quat_angle(a, b) + 1e-6


@FAST
@given(st.lists(quat, min_size=2, max_size=12), st.lists(st.booleans(), min_size=12, max_size=12))
def test_quat_continuity(qs, flips):
    q = np.array(qs) * np.where(flips[:len(qs)], -1.0, 1.0)[:, None]
    c = rot.quat_continuity(q)
    assert np.all(np.sum(c[1:] * c[:-1], axis=-1) >= 0)
    np.testing.assert_allclose(np.abs(c), np.abs(q))
    np.testing.assert_allclose(rot.quat_to_matrix(c), rot.quat_to_matrix(q), atol=1e-12)
    # along another axis too: (J, F, 4) with frames on axis 1
    c2 = rot.quat_continuity(np.stack([q, -q]), axis=1)
    assert np.all(np.sum(c2[:, 1:] * c2[:, :-1], axis=-1) >= 0)


@FAST
@given(st.sampled_from(ORDERS), st.tuples(*[st.floats(-np.pi, np.pi)] * 3),
       st.tuples(*[st.floats(-8.0, 8.0)] * 3))
def test_euler_continuity_same_rotation_nearest_triple(order, angles, reference):
    angles, reference = np.array(angles), np.array(reference)
    out = rot.euler_continuity(angles, reference)
    np.testing.assert_allclose(rot.euler_to_matrix(out, order), rot.euler_to_matrix(angles, order),
                               atol=1e-9)
    # no equivalent triple (+-2pi per angle, either solution) is nearer the reference
    flipped = angles + np.array([np.pi, 0, np.pi])
    flipped[1] = np.pi - angles[1]
    shifts = np.stack(np.meshgrid(*[np.arange(-3, 4)] * 3, indexing="ij"), -1).reshape(-1, 3)
    cands = np.concatenate([angles + 2 * np.pi * shifts, flipped + 2 * np.pi * shifts])
    best = np.min(np.sum((cands - reference) ** 2, axis=-1))
    assert np.sum((out - reference) ** 2) <= best + 1e-9


def test_euler_continuity_unwraps_a_full_turn():
    out = rot.euler_continuity(np.array([-3.1, 0.1, 0.2]), np.array([3.1, 0.1, 0.2]))
    np.testing.assert_allclose(out, [-3.1 + 2 * np.pi, 0.1, 0.2])


def test_euler_continuity_sequence_equals_frame_by_frame():
    rng = np.random.default_rng(4)
    angles = np.cumsum(rng.normal(scale=0.7, size=(40, 5, 3)), axis=0)
    angles = np.mod(angles + np.pi, 2 * np.pi) - np.pi  # wrapped, as matrix_to_euler returns
    ref = rng.normal(size=(5, 3))
    expect, last = np.empty_like(angles), ref
    for f in range(len(angles)):
        expect[f] = last = rot.euler_continuity(angles[f], last)
    assert np.array_equal(rot.euler_continuity_sequence(angles, ref), expect)


def test_continuity_in_runs_equals_each_run_on_its_own():
    rng = np.random.default_rng(7)
    segment = np.repeat(np.arange(5), [5, 0, 1, 9, 3])  # run 1 is empty: its reference is unused
    q = rot.normalize(rng.normal(size=(len(segment), 4))) * rng.choice([-1.0, 1.0], (len(segment), 1))
    qref = rot.normalize(rng.normal(size=(5, 4)))
    angles = np.mod(np.cumsum(rng.normal(scale=0.7, size=(len(segment), 4, 3)), 0) + np.pi,
                    2 * np.pi) - np.pi
    eref = rng.normal(scale=3.0, size=(5, 4, 3))
    got_q = rot.quat_continuity_from(q, qref, segment)
    got_e = rot.euler_continuity_runs(angles, eref, segment)
    for s in range(5):
        at = segment == s
        if not at.any():
            continue
        want_q = rot.quat_continuity(np.concatenate([qref[s:s + 1], q[at]]))[1:]
        np.testing.assert_array_equal(got_q[at], want_q)
        assert np.array_equal(got_e[at], rot.euler_continuity_sequence(angles[at], eref[s]))


@pytest.mark.parametrize("q_shape,v_shape", [((31, 4), (3,)), ((5, 31, 4), (5, 31, 3)),
                                             ((4,), (7, 3)), ((2, 1, 4), (1, 6, 3))])
def test_quat_rotate_and_mul_are_numpys_arithmetic_bit_for_bit(q_shape, v_shape):
    """The rewrites without np.cross and np.moveaxis (for speed) must change no bit."""
    rng = np.random.default_rng(3)
    q, v = rot.normalize(rng.normal(size=q_shape)), rng.normal(size=v_shape)
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    assert np.array_equal(rot.quat_rotate(q, v), v + q[..., :1] * t + np.cross(u, t))
    p = rot.normalize(rng.normal(size=q_shape))
    aw, ax, ay, az = np.moveaxis(q, -1, 0)
    bw, bx, by, bz = np.moveaxis(p, -1, 0)
    ref = np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                    aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)
    assert np.array_equal(rot.quat_mul(q, p), ref)


@pytest.mark.parametrize("angle", [0.3, np.float32(-1.2), np.array([0.3, 2.0], np.float32),
                                   np.arange(3), np.zeros((2, 5))])
def test_axis_matrices_are_the_rotations_about_x_y_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(c), np.zeros_like(c)
    ref = {0: [o, z, z, z, c, -s, z, s, c], 1: [c, z, s, z, o, z, -s, z, c],
           2: [c, -s, z, s, c, z, z, z, o]}
    for axis, rows in ref.items():
        m = np.stack(rows, -1).reshape(np.shape(c) + (3, 3))
        got = rot.axis_matrix(axis, angle)
        assert got.dtype == m.dtype and np.array_equal(got, m)
