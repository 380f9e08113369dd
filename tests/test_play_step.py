"""The arm behind the motors and the step through the joint play (``vsd.control.play_step``)
against a play operator simulated cycle by cycle, as the simulated robot's gears are
(``simulators.physics.play``): the tracker's bounds hold the true arm, the landing
prediction is the operator's, and a step solved for the play lands on its aim."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from simulators.physics.play import typical_joint_map
from vsd.control.joint_play import JointPlayError, JointPlayModel
from vsd.control.play_step import (
    ArmTracker,
    StandBand,
    equal_within,
    landing,
    motor_target,
    ramp_corners,
    step_through_play,
)

# the simulated robot's shoulder and elbow carry X and Z together, the base Y
MAP = typical_joint_map()[:3, :3]
RATE = np.full(3, 0.02)  # mm a cycle: the built-in cell's rate limit


def _play(half_width=0.05, joint_map=MAP) -> JointPlayModel:
    return JointPlayModel(("X", "Y", "Z"), ("A1", "A2", "A3"), joint_map, np.full(3, half_width))


def _operator(arm: np.ndarray, q: np.ndarray, h: np.ndarray) -> np.ndarray:
    return np.clip(arm, q - h, q + h)


def _ramp(play: JointPlayModel, arm, start, target, rate=RATE):
    """The link's ramp (``CorrectionGuard.next_cycle``: every DOF by its rate a cycle on its
    own) with the operator applied at every cycle: (arm at the end, motor poses)."""
    x, poses = np.asarray(start, float), []
    while np.any(x != target):
        x = x + np.clip(target - x, -rate, rate)
        poses.append(x)
        arm = _operator(arm, play.joint_map @ x, play.half_width)
    return arm, poses


def _tracked(play: JointPlayModel, start, arm) -> ArmTracker:
    """A tracker that knows the arm: fed the way that took the arm there."""
    tracker = ArmTracker(play)
    tracker.follow(0.0, start)
    lo, hi = tracker.bounds
    assert np.all(lo <= arm) and np.all(arm <= hi)
    return tracker


floats = st.floats(-0.3, 0.3, allow_nan=False)
poses = st.lists(floats, min_size=3, max_size=3).map(np.array)
share = st.floats(-1.0, 1.0, allow_nan=False)
maps = st.sampled_from(
    [MAP, np.eye(3), np.array([[1.0, 0.2, 0.0], [0.0, 1.0, -0.5], [0.3, 0.0, 1.0]])]
)


@settings(max_examples=200, deadline=None)
@given(
    maps,
    st.floats(0.0, 0.1),
    poses,
    st.lists(share, min_size=3, max_size=3),
    st.lists(poses, min_size=1, max_size=30),
)
def test_the_bounds_always_hold_the_true_arm(joint_map, h, start, inside, path):
    play = _play(h, joint_map)
    q0 = joint_map @ start
    arm = q0 + np.asarray(inside) * h  # anywhere inside the band at the start
    tracker = ArmTracker(play)
    tracker.follow(0.0, start)
    truth = [arm]
    for k, x in enumerate(path, start=1):
        arm = _operator(arm, joint_map @ x, play.half_width)
        truth.append(arm)
        tracker.follow(float(k), x)
        lo, hi = tracker.bounds
        assert np.all(lo <= arm + 1e-12) and np.all(arm <= hi + 1e-12)
    for k, arm in enumerate(truth):  # and at every past instant too
        found = tracker.bounds_at(float(k))
        assert found is not None
        assert np.all(found[0] <= arm + 1e-12) and np.all(arm <= found[1] + 1e-12)


def test_the_bounds_between_two_telegrams_follow_the_straight_motor_between():
    play = _play()
    tracker = ArmTracker(play)
    tracker.follow(0.0, [0.0, 0.0, 0.0])
    tracker.follow(1.0, [0.0, 1.0, 0.0])  # the base joint moves 1 mm: known from 0.1 mm on
    lo, hi = tracker.bounds_at(0.5)
    assert lo[0] == pytest.approx(0.45) and hi[0] == pytest.approx(0.45)
    assert tracker.bounds_at(-0.1) is None  # before what is kept
    assert np.array_equal(tracker.bounds_at(7.0)[0], tracker.bounds[0])  # stood since


def test_unknown_at_the_start_known_after_a_move_across_the_band_and_unknown_after_a_reset():
    tracker = ArmTracker(_play())
    tracker.follow(0.0, [0.0, 0.0, 0.0])
    assert not tracker.known
    tracker.follow(1.0, [0.2, 0.2, 0.2])  # every joint moved more than its band (0.1)
    assert not tracker.known_joints[2]  # the elbow: -0.6·0.2 + 0.8·0.2 = 0.04, inside its band
    tracker.follow(2.0, [0.2, 0.2, 0.5])
    assert tracker.known
    tracker.reset()
    tracker.follow(3.0, [0.2, 0.2, 0.5])
    assert not tracker.known


@settings(max_examples=200, deadline=None)
@given(maps, poses, poses, st.lists(st.integers(1, 6), min_size=1, max_size=40))
def test_telegrams_not_seen_on_a_ramp_are_filled_in_from_it(joint_map, start, target, gaps):
    # a loaded loop sees one telegram in two or three: the corners the motors turned at
    # in between come from the ramp it was told to follow, and the bounds are the same
    play = _play(0.05, joint_map)
    every, sparse = ArmTracker(play), ArmTracker(play)
    every.follow(0.0, start)
    sparse.follow(0.0, start)
    _, poses = _ramp(play, np.zeros(3), start, target)
    seen = np.cumsum(gaps)
    seen = [k for k in seen if k <= len(poses)] + [len(poses)]
    for k, x in enumerate(poses, start=1):
        every.follow(float(k), x)
        if k in seen:
            sparse.follow(float(k), x, toward=target, rate=RATE)
    for mine, theirs in zip(sparse.bounds, every.bounds, strict=True):
        assert np.allclose(mine, theirs, rtol=0, atol=1e-9)


def test_a_pose_off_the_ramp_is_followed_as_it_is():
    told, plain = ArmTracker(_play()), ArmTracker(_play())
    for tracker in (told, plain):
        tracker.follow(0.0, [0.0, 0.0, 0.0])
    told.follow(1.0, [0.3, 0.0, 0.0], toward=[0.0, 0.5, 0.0], rate=RATE)  # not on that ramp
    plain.follow(1.0, [0.3, 0.0, 0.0])
    for t in (0.25, 0.5, 1.0):
        assert np.array_equal(told.bounds_at(t), plain.bounds_at(t))


@settings(max_examples=200, deadline=None)
@given(maps, st.floats(0.0, 0.1), poses, poses, st.lists(share, min_size=3, max_size=3))
def test_the_landing_is_the_operator_along_the_ramp(joint_map, h, start, target, inside):
    play = _play(h, joint_map)
    arm = joint_map @ start + np.asarray(inside) * h
    expected, _ = _ramp(play, arm, start, target)
    assert np.allclose(landing(play, arm, start, target, RATE), expected, rtol=0, atol=1e-12)


def test_a_multi_dof_ramp_is_not_a_straight_line():
    # X short and +, Z long and −: the shoulder (.8 X + .6 Z) goes + while X moves, then −
    corners = ramp_corners(np.zeros(3), np.array([0.04, 0.0, -0.2]), RATE)
    shoulder = corners @ MAP[1]
    assert shoulder.max() > 0 > shoulder[-1]


@settings(max_examples=300, deadline=None)
@given(
    maps,
    st.floats(0.005, 0.1),
    poses,
    st.lists(share, min_size=3, max_size=3),
    st.lists(st.floats(-0.3, 0.3, allow_nan=False), min_size=3, max_size=3),
)
def test_a_step_solved_for_the_play_lands_on_its_aim(joint_map, h, start, inside, delta):
    play = _play(h, joint_map)
    arm = joint_map @ start + np.asarray(inside) * h
    found = motor_target(play, arm, delta, start, arm, RATE)
    assert found.landed
    truth, _ = _ramp(play, arm, start, found.total)
    aim = arm + joint_map @ np.asarray(delta)
    assert np.all(np.abs(truth - aim) <= 2 * equal_within(play) + 1e-12)


def test_the_plain_step_misses_by_the_play_on_a_reversal_the_solved_one_does_not():
    play = _play()
    start = np.zeros(3)
    arm = MAP @ start + 0.05  # every motor came from above: each arm is at its band's top
    delta = np.array([-0.004, 0.0, 0.006])  # a small step back up: the joints reverse
    aim = arm + MAP @ delta
    plain, _ = _ramp(play, arm, start, start + delta)
    assert np.abs(plain - aim).max() > 0.001  # the motor moved inside the band
    found = motor_target(play, arm, delta, start, arm, RATE)
    solved, poses = _ramp(play, arm, start, found.total)
    assert found.landed and np.abs(solved - aim).max() <= 2 * equal_within(play).max()
    # through the band at the rate limit: a handful of cycles, not seconds of creeping
    assert len(poses) <= 2 * 0.1 / RATE[0] + 2


def test_the_step_from_the_tracker_lands_from_the_arm_at_the_samples_instant():
    # the sample's data are from t = 1; the motors moved on since (the sensor delay): the
    # step is from where the arm was then, and it lands there, the tracker's bounds known
    play = _play()
    tracker, arm = ArmTracker(play), np.zeros(3)
    way = [np.zeros(3), np.array([0.3, 0.3, 0.6]), np.array([0.4, 0.35, 0.68])]
    for t, x in enumerate(way):
        arm = _operator(arm, MAP @ x, play.half_width)
        tracker.follow(float(t), x)
    assert tracker.known
    then = tracker.joints_at(1.0)
    assert np.allclose(tracker.pose_at(1.0), np.linalg.solve(MAP, then))  # its pose then
    delta = np.array([-0.02, 0.01, -0.03])
    found = step_through_play(tracker, 1.0, way[1], delta, RATE)
    assert found.landed
    truth, _ = _ramp(play, arm, way[-1], found.total)
    assert np.abs(truth - (then + MAP @ delta)).max() <= 2 * equal_within(play).max()


def test_no_play_is_the_plain_step():
    play = _play(0.0)
    tracker = ArmTracker(play)
    tracker.follow(0.0, [0.1, -0.2, 0.3])
    found = step_through_play(tracker, 0.0, [0.1, -0.2, 0.3], [0.05, 0.0, -0.1], RATE)
    assert found.landed and np.allclose(found.total, [0.15, -0.2, 0.2], atol=1e-12)


def test_a_sample_older_than_the_tracker_is_the_plain_step():
    tracker = ArmTracker(_play())
    tracker.follow(5.0, [0.0, 0.0, 0.0])
    found = step_through_play(tracker, 1.0, [0.0, 0.0, 0.0], [0.01, 0.0, 0.0], RATE)
    assert not found.landed and np.array_equal(found.total, [0.01, 0.0, 0.0])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_is_refused(bad):
    play = _play()
    tracker = ArmTracker(play)
    with pytest.raises(ValueError):
        tracker.follow(0.0, [0.0, bad, 0.0])
    with pytest.raises(ValueError):
        tracker.follow(bad, [0.0, 0.0, 0.0])
    tracker.follow(0.0, [0.0, 0.0, 0.0])
    for args in (
        ([bad, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], RATE),
        ([0, 0, 0], [0, bad, 0], [0, 0, 0], [0, 0, 0], RATE),
        ([0, 0, 0], [0, 0, 0], [0, 0, bad], [0, 0, 0], RATE),
        ([0, 0, 0], [0, 0, 0], [0, 0, 0], [bad, 0, 0], RATE),
        ([0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0.02, bad, 0.02]),
        ([0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0.02, 0.0, 0.02]),
    ):
        with pytest.raises(ValueError):
            motor_target(play, *args)
    with pytest.raises(ValueError):
        step_through_play(tracker, 0.0, [0, 0, bad], [0, 0, 0], RATE)
    with pytest.raises(ValueError):
        step_through_play(tracker, 0.0, [0, 0, 0], [bad, 0, 0], RATE)
    assert tracker.bounds_at(bad) is None


def test_a_reversal_smaller_than_the_band_leaves_its_joint_alone():
    # a reversal of a fraction of a µm is not worth crossing the whole band for (the
    # landing after a crossing is only as good as the play is known): that joint stays,
    # the others land, and the miss stays inside the band
    play = _play()
    start = np.zeros(3)
    arm = MAP @ start + 0.05  # every motor came from above
    delta = np.array([0.0, -0.002, 0.0003])  # base continues down, elbow turns up by 0.24 µm
    band = np.full(3, 0.0025)
    stand = StandBand(band, -delta)  # Kp 1: the step is the whole error
    found = motor_target(play, arm, delta, start, arm, RATE, leave=stand)
    truth, _ = _ramp(play, arm, start, found.total)
    aim = arm + MAP @ delta
    assert found.landed
    assert np.abs(np.linalg.solve(MAP, truth) - np.linalg.solve(MAP, aim)).max() <= band[0]
    crossed = motor_target(play, arm, delta, start, arm, RATE)  # without: the band crossed
    assert np.abs(crossed.total - start).max() > 0.05 > np.abs(found.total - start).max()


def _law_loop(
    gain: float, came_along: np.ndarray, behind: np.ndarray, known: float, land: bool = True
) -> int:
    """A sync-like loop: the law's step −Kp·e from the arm's error e (the part ``behind``
    the arm), landed through the play with the stand band (``land``; else the plain step),
    the link's ramp and the gears' operator cycle by cycle; the model knows the share
    ``known`` of the gears' play (``control.play_share``). The arm came to the nominal pose
    along ``came_along``. Returns the steps taken to get inside the tolerance (more than
    ``LOOP_STEPS``: never)."""
    true_half, tolerance = np.full(3, 0.05), np.full(3, 0.01)
    play = _play(known * 0.05)
    tracker, arm, t = ArmTracker(play), np.zeros(3), 0.0
    for share in np.linspace(-1.0, 0.0, 51):
        t += 0.004
        arm = _operator(arm, MAP @ (share * came_along), true_half)
        tracker.follow(t, share * came_along)
    part, motor = np.linalg.solve(MAP, arm) - behind, np.zeros(3)
    for k in range(LOOP_STEPS + 1):
        error = np.linalg.solve(MAP, arm) - part
        if np.all(np.abs(error) <= tolerance):
            return k
        delta = -gain * error
        stand = StandBand(tolerance / 4, error)
        found = step_through_play(tracker, t, motor, delta, RATE, stand) if land else None
        total = found.total if found is not None else motor + delta
        x = motor.copy()
        while np.any(x != total):
            x = x + np.clip(total - x, -RATE, RATE)
            arm = _operator(arm, MAP @ x, true_half)
            t += 0.004
            tracker.follow(t, x)
        t += 0.5
        tracker.follow(t, x)
        motor = x
    return LOOP_STEPS + 1


LOOP_STEPS = 400


@pytest.mark.parametrize("gain", [0.2, 0.1])
@pytest.mark.parametrize("known", [1.0, 0.75])
@pytest.mark.parametrize(
    "came_along", [np.array([1.0, 0.0, 0.0]), np.ones(3)], ids=["along X", "along XYZ"]
)
def test_a_low_gain_reversal_just_outside_the_tolerance_still_moves_the_arm(
    gain, known, came_along
):
    # the part 10.5 µm behind the arm in X (the tolerance 10 µm): each step reverses by
    # Kp·10.5 µm, less than the stand band — left alone, nothing would ever move. With the
    # play known it lands in a few steps; knowing less of it, it creeps through the rest
    # of the band like the plain step, and never takes longer
    behind = np.array([0.0105, 0.0, 0.0])
    landed = _law_loop(gain, came_along, behind, known)
    plain = _law_loop(gain, came_along, behind, known, land=False)
    assert plain <= LOOP_STEPS
    assert landed <= (3 if known == 1.0 else plain)


def _ill_conditioned(kappa: float) -> np.ndarray:
    """Two joints that X and Y move almost alike (κ of the map about ``kappa``)."""
    return np.array([[1.0, 1.0], [1.0, 1.0 + 4.0 / kappa]]) * 0.057


def test_an_ill_conditioned_joint_map_is_refused_as_the_identification_refuses_one():
    # κ 400: a joint's band is mm at the tool, and a 10 µm step crossed it by 7.6 mm
    with pytest.raises(JointPlayError, match="ill-conditioned"):
        JointPlayModel(("X", "Y"), ("A1", "A2"), _ill_conditioned(400), np.full(2, 0.002))
    JointPlayModel(("X", "Y"), ("A1", "A2"), _ill_conditioned(90), np.full(2, 0.002))


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from([1.0, 20.0, 90.0]),
    st.floats(0.0, 0.003),
    st.lists(st.floats(-0.01, 0.01, allow_nan=False), min_size=2, max_size=2),
    st.floats(-3.0, 3.0, allow_nan=False),
)
def test_a_landed_step_differs_from_the_plain_one_by_at_most_the_band(kappa, h, delta, came):
    # per joint the landing may move the motors past the plain step by the band (2·h)
    # at the most: whatever more the solution asks for is not the play's doing
    joint_map = _ill_conditioned(kappa) if kappa > 1 else np.eye(2) * 0.057
    play = JointPlayModel(("X", "Y"), ("A1", "A2"), joint_map, np.full(2, h))
    tracker = ArmTracker(play)
    for k, x in enumerate(np.linspace(came, 0.0, 151)):
        tracker.follow(k * 0.004, np.array([x, 0.0]))
    found = step_through_play(tracker, 150 * 0.004, np.zeros(2), delta, np.full(2, 0.02))
    beyond = np.abs(joint_map @ (found.total - np.asarray(delta))) - 2 * play.half_width
    assert np.all(beyond <= 1e-9)
