"""core.joint_keys: a joint known on a partly known frame is met without a one-frame step."""
import numpy as np

from sar_addon.core import rotations as rot
from sar_addon.core.joint_keys import meet_joint_keys

J = 5


def motion(n=41):
    t = np.arange(n)[:, None, None] / 30
    aa = 0.4 * np.sin(2 * np.pi * t * np.array([0.5, 0.7, 0.9, 1.1, 1.3])[None, :, None] + np.arange(3))
    return rot.aa_to_quat(aa), np.c_[np.arange(n) * 0.03, np.full(n, 0.9), np.zeros(n)]


def test_a_joint_given_on_a_partly_known_frame_is_met_smoothly():
    q, r = motion()
    given = rot.quat_mul(q[20, 2], rot.aa_to_quat(np.array([0.0, 0.25, 0.0])))
    q[20, 2] = given  # the model kept the key; its neighbours went where it would have put it
    r[20] = r[20] + [0, 0.05, 0]
    known = np.zeros((1, J + 1), bool)
    known[0, [2, J]] = True
    mq, mr = meet_joint_keys(q, r, np.array([0, 40]), np.array([20]), known)
    assert np.array_equal(mq[20, 2], given) and np.array_equal(mr[20], r[20])
    step = lambda x: np.abs(np.diff(x, n=2, axis=0)).max()
    angle = np.array([rot.quat_angle(a, b) for a, b in zip(mq[1:, 2], mq[:-1, 2])])
    before = np.array([rot.quat_angle(a, b) for a, b in zip(q[1:, 2], q[:-1, 2])])
    assert np.diff(angle).__abs__().max() < 0.1 * np.diff(before).__abs__().max()
    assert step(mr[:, 1]) < 0.1 * step(r[:, 1])
    others = [0, 1, 3, 4]
    np.testing.assert_array_equal(mq[:, others], q[:, others])  # joints not given: as they were
    np.testing.assert_array_equal(mq[[0, 40]], q[[0, 40]])     # and the whole keys
