"""Holds (core.holds): a gap strays from its keys' interpolation no further than its keys differ."""
import numpy as np

from model.tools.canonical import skeleton
from sar_addon.core import rotations as rot
from sar_addon.core.holds import limit_holds
from sar_addon.core.skeleton import forward_kinematics

SK = skeleton()


def wavy(n=61, seed=0, amp=0.5, speed=0.5):
    """Poses with every joint swinging through the gaps, the hips moving at `speed` m/s."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None, None] / 30
    aa = amp * np.sin(2 * np.pi * t * rng.uniform(0.5, 1.5, (1, 22, 3)) + rng.uniform(0, 6, (1, 22, 3)))
    aa[:, 0] = 0.0  # joint_Root stays put, as in the data: the hips carry the motion
    root = np.c_[speed * t[:, 0, 0], 0.9 + 0.02 * np.sin(9 * t[:, 0, 0]), 0 * t[:, 0, 0]]
    return rot.aa_to_quat(aa), root


def limited(q, r, known):
    return limit_holds(q, r, known, SK)


def positions(q, r):
    return forward_kinematics(q, r, SK)[1]


def test_two_equal_keys_give_the_key_pose_on_every_frame_between():
    q, r = wavy()
    q[30], r[30] = q[0], r[0]  # a hold from 0 to 30, the gap after it moving
    known = np.isin(np.arange(61), [0, 30, 60])
    lq, lr = limited(q, r, known)
    p, lp = positions(q, r), positions(lq, lr)
    assert np.linalg.norm(p[1:30] - p[0], axis=-1).max() > 0.05  # the fill moved in the hold
    assert np.linalg.norm(lp[1:30] - p[0], axis=-1).max() < 1e-6
    np.testing.assert_array_equal(lq[31:], q[31:])  # the moving gap is left as it was
    np.testing.assert_array_equal(lq[known], q[known])


def test_near_equal_keys_move_no_further_than_the_keys_differ():
    q, r = wavy(seed=1)
    q[30] = rot.quat_mul(q[0], rot.aa_to_quat(np.full((22, 3), 0.003)))
    r[30] = r[0] + [0.002, 0, 0]
    known = np.isin(np.arange(61), [0, 30, 60])
    lq, lr = limited(q, r, known)
    p, lp = positions(q, r), positions(lq, lr)
    reach = np.linalg.norm(p[30] - p[0], axis=-1).max()
    w = np.arange(1, 30)[:, None] / 30
    sq = rot.quat_slerp(q[0], q[30], np.repeat(w, 22, 1))
    sp = positions(sq, r[0] + w * (r[30] - r[0]))
    stray = np.linalg.norm(lp[1:30] - sp, axis=-1).max()
    assert 0.9 * reach < stray <= reach  # as much of the fill as the keys allow, no more
    assert reach < 0.05 < np.linalg.norm(p[1:30] - sp, axis=-1).max()


def test_keys_far_apart_keep_their_fill():
    q, r = wavy(seed=2, amp=0.3, speed=4.0)  # a sprint: the keys are metres apart
    known = np.isin(np.arange(61), [0, 20, 40, 60])
    lq, lr = limited(q, r, known)
    np.testing.assert_array_equal(lq, q)
    np.testing.assert_array_equal(lr, r)


def test_keys_further_apart_than_a_hold_keep_their_fill():
    """Keys 2 s apart that come back near one pose, but further than HOLD at some joint, are a
    motion that returns (a swing), not a hold: the model's fill is kept."""
    from sar_addon.core.holds import HOLD
    q, r = wavy(seed=3)
    q[30] = rot.quat_mul(q[0], rot.aa_to_quat(np.full((22, 3), 0.02)))
    r[30] = r[0]
    known = np.isin(np.arange(61), [0, 30, 60])
    p = positions(q, r)
    assert HOLD < np.linalg.norm(p[30] - p[0], axis=-1).max() < 5 * HOLD
    lq, lr = limited(q, r, known)
    np.testing.assert_array_equal(lq, q)
    np.testing.assert_array_equal(lr, r)
