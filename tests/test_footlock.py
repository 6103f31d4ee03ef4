"""Foot lock on canonical poses (numpy): two-bone IK keeps the bones and the leg's plane, planted
feet are pinned where the keys put them, swing feet and keys are left alone, no pop."""
import numpy as np
import pytest

from model.tools.canonical import skeleton
from sar_addon.core import footlock, rotations as rot
from sar_addon.core.mapping import CANONICAL
from sar_addon.core.skeleton import forward_kinematics
from sar_addon.core.retarget import STANDING

SK = skeleton()
TOE, FOOT = CANONICAL.index("Toes_L"), CANONICAL.index("Foot_L")
LEG = [CANONICAL.index(n) for n in footlock.LEGS[0][:3] + footlock.LEGS[1][:3]]


def lock(quats, root, known):
    return footlock.lock_feet(quats, root, known, SK, 30)


def standing(frames, sway):
    """Standing still while the hips sway sideways by `sway` (F, 3) metres: the feet skate."""
    quats = np.repeat(STANDING[None], frames, axis=0)
    root = SK.offsets[1] + sway
    return quats, root


def test_two_bone_keeps_lengths_reaches_and_stays_in_the_plane():
    rng = np.random.default_rng(0)
    hip = rng.normal(size=(200, 3))
    knee = hip + rot.normalize(rng.normal(size=(200, 3))) * 0.4
    ankle = knee + rot.normalize(rng.normal(size=(200, 3))) * 0.41
    target = hip + rot.normalize(rng.normal(size=(200, 3))) * rng.uniform(0.05, 1.0, (200, 1))
    toe = ankle + rng.normal(size=(200, 3)) * 0.1
    k2, a2 = footlock.two_bone(hip, knee, ankle, target, toe)
    np.testing.assert_allclose(np.linalg.norm(k2 - hip, axis=-1), 0.4, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(a2 - k2, axis=-1), 0.41, atol=1e-9)
    reach = np.linalg.norm(target - hip, axis=-1)
    clamped = np.clip(reach, 0.01 + 1e-6, 0.81 * (1 - 1e-6))
    ok = clamped == reach
    assert ok.sum() > 150 and (~ok).sum() > 5
    np.testing.assert_allclose(a2[ok], target[ok], atol=1e-6)
    out = hip + rot.normalize(target - hip) * clamped[:, None]  # as far as it goes toward it
    np.testing.assert_allclose(a2[~ok], out[~ok], atol=1e-6)
    normal = np.cross(target - hip, knee - hip)  # the plane of hip, target and the old knee
    np.testing.assert_allclose(np.sum((k2 - hip) * normal, -1), 0, atol=1e-9)
    side = np.sum(np.cross(target - hip, k2 - hip) * normal, -1)
    assert np.all(side >= -1e-12)  # the knee bends to the old knee's side


def test_skating_stance_is_pinned_where_the_keys_put_it():
    f = np.arange(60)
    sway = np.stack([0.06 * np.sin(2 * np.pi * f / 59), 0 * f, 0.03 * np.sin(4 * np.pi * f / 59)], -1)
    quats, root = standing(60, sway)
    known = np.isin(f, [0, 59])
    before = forward_kinematics(quats, root, SK)[1][:, TOE]
    q2, r2 = lock(quats, root, known)
    after = forward_kinematics(q2, r2, SK)[1][:, TOE]
    assert np.abs(before[:, ::2] - before[0, ::2]).max() > 0.05  # it skated by 6 cm
    # within 1 mm of the keys' spot (a standing leg is almost straight: the last bit is out of reach)
    np.testing.assert_allclose(after[:, ::2], np.repeat(before[:1, ::2], 60, 0), atol=1e-3)
    np.testing.assert_array_equal(q2[known], quats[known])  # keys untouched
    np.testing.assert_array_equal(r2, root)
    changed = np.flatnonzero(np.abs(q2 - quats).max(axis=(0, 2)) > 0)
    assert set(changed) <= set(LEG)
    g2, _ = forward_kinematics(q2, r2, SK)
    g1, _ = forward_kinematics(quats, root, SK)
    assert rot.quat_angle(g2[:, FOOT], g1[:, FOOT]).max() < 1e-6  # the foot keeps its world turn


def test_lock_fades_in_and_out_without_a_pop():
    """A foot that lands, skates 12 frames and lifts again: the pin fades over BLEND frames, so
    no frame jumps more than the motion does by itself."""
    f = np.arange(60)
    quats, root = standing(60, np.zeros((60, 3)))
    lift = np.clip(np.abs(f - 30) - 6, 0, None) * 0.02  # down on frames 24..36
    root = root + np.stack([0.01 * (f - 30), lift, 0 * f], -1)  # skating 0.3 m/s
    known = np.isin(f, [0, 59])
    q2, r2 = lock(quats, root, known)
    p1 = forward_kinematics(quats, root, SK)[1][:, TOE]
    p2 = forward_kinematics(q2, r2, SK)[1][:, TOE]
    down = (f >= 24) & (f <= 36)
    assert np.ptp(p2[down, 0]) < 1e-3 < 0.1 < np.ptp(p1[down, 0])  # pinned while down
    assert np.abs(p2[~down & ((f < 24 - footlock.BLEND - 1) | (f > 36 + footlock.BLEND + 1))]
                  - p1[~down & ((f < 24 - footlock.BLEND - 1) | (f > 36 + footlock.BLEND + 1))]).max() == 0
    step1 = np.linalg.norm(np.diff(p1, axis=0), axis=-1).max()
    step2 = np.linalg.norm(np.diff(p2, axis=0), axis=-1).max()
    shift = np.linalg.norm(p2 - p1, axis=-1).max()  # the slide taken up, 8 cm at the ends
    assert shift > 0.05 and step2 <= step1 + 1.5 * shift / (footlock.BLEND + 1)  # spread, no jump
    acc = lambda p: np.linalg.norm(np.diff(p, 2, axis=0), axis=-1).max()
    assert acc(p2) <= acc(p1) + 6 * shift / (footlock.BLEND + 1) ** 2  # a smoothstep's at most


def test_a_lock_takes_the_same_time_at_any_frame_rate():
    """The fade-in test's motion at 120 fps: every fourth frame is the 30 fps lock's, fades
    included (a fade of BLEND frames at 120 fps would be a quarter as long, a snap)."""
    out = []
    for rate in (30, 120):
        f = np.arange(59 * rate // 30 + 1) * 30 / rate  # 30 fps frames
        quats, root = standing(len(f), np.zeros((len(f), 3)))
        lift = np.clip(np.abs(f - 30) - 6, 0, None) * 0.02
        root = root + np.stack([0.01 * (f - 30), lift, 0 * f], -1)
        q2, r2 = footlock.lock_feet(quats, root, np.isin(f, [0, 59]), SK, rate)
        out.append(forward_kinematics(q2, r2, SK)[1][:, TOE])
    assert np.abs(out[1][::4] - out[0]).max() < 0.01 < np.abs(out[0] - out[0][30]).max()


def skating_toe(down):
    """A toe (60, 3) skating along X at 0.3 m/s, on the floor where `down` (60,), else 10 cm up."""
    f = np.arange(60)
    return np.stack([0.01 * f, np.where(down, 0.0, 0.1), 0 * f], -1)


def shift_steps(toe, known):
    """The largest frame-to-frame step of Foot Lock's toe shift, the largest shift, and the
    shift on the keys. The pulls here are long, to make a pop measurable: STRAY is lifted, as
    the fades do not depend on it."""
    shift = footlock.toe_shift(toe, known, 30, stray=np.inf)
    return np.linalg.norm(np.diff(shift, axis=0), axis=-1).max(), np.abs(shift).max(), shift[known]


def test_a_contact_beginning_beside_a_key_is_pinned_without_a_pop_at_the_key():
    """The foot lands one frame after a key and is held where a later key puts it, 29 cm along:
    the shift is taken up over the fade's frames, not between the key and the next frame."""
    f = np.arange(60)
    step, most, on_keys = shift_steps(skating_toe(f > 10), np.isin(f, [0, 10, 40, 59]))
    assert most > 0.2 and np.all(on_keys == 0)
    assert step <= 1.5 * most / (footlock.BLEND + 1)


def test_the_fades_of_two_nearby_contacts_blend_without_a_jump():
    """Two contacts, each holding a key, are 4 frames apart: the pinned toe goes from the first
    key's spot to the second's, 59 cm on, over those frames; no frame takes more than 40 % of
    the way (an even share is 20 %), where taking the stronger pin alone jumped by 65 %."""
    f = np.arange(60)
    toe = skating_toe((f < 25) | (f >= 29))
    pinned = toe + footlock.toe_shift(toe, np.isin(f, [0, 59]), 30, stray=np.inf)
    np.testing.assert_allclose(pinned[f < 25, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(pinned[f >= 29, 0], 0.59, atol=1e-12)
    step = np.diff(pinned[:, 0])
    assert np.all(step >= 0) and step.max() < 0.4 * 0.59


@pytest.mark.parametrize("speed, pinned", [(0.1, True), (0.3, False)])
def test_a_contact_the_pin_would_drag_further_than_a_step_is_left_alone(speed, pinned):
    """Down on frames 10-49 with a key at 30: at 0.1 m/s the toe strays at most 6.7 cm from the
    key's spot, a skate to pin; at 0.3 m/s 20 cm (more than STRAY), a step the fill made."""
    f = np.arange(60)
    toe = np.stack([speed / 30 * f, np.where((f >= 10) & (f < 50), 0.0, 0.1), 0 * f], -1)
    shift = footlock.toe_shift(toe, np.isin(f, [0, 30, 59]), 30)
    reach = np.abs(toe[10:50, 0] - toe[30, 0]).max()
    assert (reach < footlock.STRAY) == pinned
    if pinned:
        np.testing.assert_allclose((toe + shift)[10:50, 0], toe[30, 0], atol=1e-12)
    else:
        assert not shift.any()


def test_swing_feet_are_left_alone():
    f = np.arange(40)
    quats, root = standing(40, np.stack([0.06 * f, 0.0 * f, 0 * f], -1))  # 1.8 m/s: no contact
    q2, _ = lock(quats, root, np.isin(f, [0, 39]))
    np.testing.assert_array_equal(q2, quats)


@pytest.mark.parametrize("speed, expect", [(0.3, True), (1.5, False)])
def test_contacts_by_height_and_speed(speed, expect):
    f = np.arange(20)
    toe = np.stack([speed / 30 * f, 0.01 + 0 * f, 0 * f], -1)
    toe[:, 1] += np.where(f < 10, 0.0, 0.2)  # lifted after frame 9
    c = footlock.contacts(toe, 30)
    assert c[:9].all() == expect and not c[11:].any()


def test_contacts_close_together_are_one_and_short_ones_none():
    mask = np.zeros(40, bool)
    mask[2:8] = mask[9:15] = True  # a one-frame flicker
    mask[20:24] = True             # too short to be planted
    assert footlock.contact_runs(mask, footlock.MIN_CONTACT) == [(2, 15)]


def test_a_pin_out_of_reach_gives_way_instead_of_straightening_the_knee():
    hip, bent = np.zeros((5, 3)), np.tile([0.0, -0.45, 0.2], (5, 1))  # a leg of 0.896 m
    ankle = np.tile([0.0, -0.8, 0.0], (5, 1))
    length = np.linalg.norm(bent - hip, axis=-1) + np.linalg.norm(ankle - bent, axis=-1)
    shift = np.array([[0.01, 0, 0], [0.0, -0.5, 0], [0.0, 0.05, 0], [0.4, 0, 0], [0, 0, 0]])
    got = footlock.within_reach(hip, bent, ankle, shift)
    reach = np.linalg.norm(ankle + got - hip, axis=-1)
    np.testing.assert_array_equal(got[[0, 2, 4]], shift[[0, 2, 4]])  # within reach, or toward the hip
    want = np.linalg.norm(ankle + shift - hip, axis=-1)
    eased = footlock.soft_reach(want, footlock.SOFT * length, footlock.REACH * length)
    np.testing.assert_allclose(reach[[1, 3]], eased[[1, 3]], rtol=1e-9)
    assert np.all(reach[[1, 3]] < footlock.REACH * length[[1, 3]])
    assert np.all(np.sum(got * shift, -1) >= 0) and np.all(np.linalg.norm(got, axis=-1) <= np.linalg.norm(shift, axis=-1))
    # a fill whose own leg is straighter than REACH: the pin may not take the ankle further
    knee = np.array([[0.0, -0.5, 0.05]])  # bones of 0.502 and 0.5 m
    far = np.tile([0.0, -0.999, 0.0], (1, 1))
    out = footlock.within_reach(hip[:1], knee[:1], far, np.array([[0.05, -0.01, 0.0]]))
    assert np.linalg.norm(far + out) <= 0.999 + 1e-12
    # and the scale is continuous in the pose: no pop where the pin starts to give way
    ys = np.linspace(-0.96, -0.999, 200)
    steps = [footlock.within_reach(hip[:1], knee[:1], np.array([[0.0, y, 0.0]]), shift[3:4])[0, 0]
             for y in ys]
    assert np.abs(np.diff(steps)).max() < 0.01


def test_a_pin_pulling_further_and_further_bends_the_knee_less_and_less_without_stopping():
    hip, knee = np.zeros((1, 3)), np.array([[0.0, -0.45, 0.2]])  # a leg of 0.896 m
    ankle = np.array([[0.0, -0.8, 0.0]])
    length = np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee)
    pulls = np.linspace(0.0, 0.4, 401)  # the pinned ankle 0.8 to 1.2 m from the hip
    reach = np.array([np.linalg.norm(ankle + footlock.within_reach(hip, knee, ankle, np.array([[0.0, -y, 0.0]])) - hip)
                      for y in pulls])
    step = np.diff(reach)
    assert np.all(step > 0) and reach.max() < footlock.REACH * length  # no knee held at one angle
    np.testing.assert_allclose(reach[pulls <= footlock.SOFT * length - 0.8], 0.8 + pulls[pulls <= footlock.SOFT * length - 0.8])
    assert np.abs(np.diff(step)).max() < 1e-4  # and no kink where the easing starts (steps 1e-3)


def test_the_distance_to_the_nearest_key_matches_every_key_checked():
    rng = np.random.default_rng(3)
    for _ in range(50):
        keys = np.unique(rng.integers(0, 400, rng.integers(1, 12)))
        frames = rng.integers(-30, 430, 60)
        brute = np.abs(frames[:, None] - keys[None]).min(axis=1)
        np.testing.assert_array_equal(footlock.key_distance(frames, keys), brute)


@pytest.mark.parametrize("drop", [None, 2])
def test_a_toe_the_fill_sinks_below_the_keys_floor_is_lifted_back_onto_it(drop):
    """The body sinks 3 cm between two standing keys, slowly or (`drop`) within two frames of
    each: the toes go under the floor the keys stand on, and Foot Lock bends the knees to keep
    them on it, beside the keys too; the keys and the hips stay as given."""
    f = np.arange(60)
    sink = 0.03 * (np.sin(np.pi * f / 59) ** 2 if drop is None else
                   np.minimum(1.0, np.minimum(f, 59 - f) / drop))
    quats, root = standing(60, np.stack([0 * f, -sink, 0 * f], -1))
    known = np.isin(f, [0, 59])
    floor = forward_kinematics(quats, root, SK)[1][0, TOE, 1]
    q2, r2 = lock(quats, root, known)
    before = forward_kinematics(quats, root, SK)[1][:, TOE, 1]
    after = forward_kinematics(q2, r2, SK)[1][:, TOE, 1]
    assert before.min() < floor - 0.025
    assert after.min() > floor - 1e-3  # beside the keys too, where the spread lift is let go
    np.testing.assert_array_equal(q2[known], quats[known])
    np.testing.assert_array_equal(r2, root)
    assert np.abs(np.diff(after, 2)).max() < 0.01  # spread, no jump


def test_the_keys_floor_is_none_when_the_keys_are_off_the_floor():
    toes = np.zeros((30, 2, 3))
    toes[:, :, 1] = 0.5 * np.abs(np.arange(30) - 15)[:, None] / 15  # a jump: keys at 0 and 29 high
    known = np.isin(np.arange(30), [0, 29])
    assert footlock.key_floor(toes, known) is None
    toes[:, :, 1] = 0.02 * np.sin(np.arange(30))[:, None]  # a 2 cm dip under the keys' floor
    assert footlock.key_floor(toes, known) == pytest.approx(toes[[0, 29], :, 1].min())
    assert footlock.key_floor(toes, np.zeros(30, bool)) is None


def test_a_pin_out_of_reach_gives_way_but_the_lift_onto_the_floor_does_not():
    """A leg nearly straight down (0.78 of its 0.8 m): a 20 cm pull aside is out of its reach,
    a 2 cm lift is not; the pull gives way and the lift is whole."""
    hip, knee, ankle = np.array([[0, 1.0, 0]]), np.array([[0, 0.6, 0.02]]), np.array([[0, 0.22, 0]])
    shift = np.array([[0.2, 0.02, 0.0]])
    target = footlock.ankle_target(hip, knee, ankle, shift)
    assert target[0, 1] == pytest.approx(0.24)  # lifted by the whole 2 cm
    assert 0 < target[0, 0] < 0.2  # pulled, less than asked
    length = np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee)
    assert np.linalg.norm(target - hip) < footlock.REACH * length
    assert footlock.within_reach(hip, knee, ankle, shift)[0, 1] < 0.02  # scaled with the pull
