"""The joint map fitted from the training's poses and axes, and the play per joint from the
arm's positions after approaching the working point from each side (vsd.control.joint_fit):
synthetic pairs with a known map, the telegram's four decimals, noise; the shapes and the
robots that have no square map."""

from __future__ import annotations

import numpy as np
import pytest

from vsd.control.joint_fit import BAND_TRAVEL, JointFit, PlayPlan, arm_position, fit_joint_map
from vsd.control.joint_play import JointPlayError

SCALE = 180 / (np.pi * 1000)  # ° per mm of a 1 m lever
# the simulated arm's typical joint map (simulators/physics/play.py), XYZ columns of its arm
# rows, as the simulated robot's AIPos reports them
ARM = SCALE * np.array([[0.0, 1.0, 0.0], [0.8, 0.0, 0.6], [-0.6, 0.0, 0.8]])
NOMINAL_AXES = np.array([0.0, -90.0, 90.0, 0.0, 90.0, 0.0])


def _training_poses(dofs=("X", "Y", "Z"), half_range=1.5, per_leg=40) -> np.ndarray:
    """Rows like a training's: the nominal standstill, then per DOF to +range, −range, 0."""
    rows = [np.zeros((50, len(dofs)))]
    for i in range(len(dofs)):
        path = np.concatenate(
            [
                np.linspace(0, half_range, per_leg),
                np.linspace(half_range, -half_range, 2 * per_leg),
                np.linspace(-half_range, 0, per_leg),
            ]
        )
        leg = np.zeros((len(path), len(dofs)))
        leg[:, i] = path
        rows.append(leg)
    home = np.array([1200.0, -350.0, 900.0, 0, 0, 0])[: len(dofs)]
    return home + np.concatenate(rows)


def _axes(poses: np.ndarray, joint_map6: np.ndarray, noise=0.0, seed=1) -> np.ndarray:
    """AIPos of those poses: nominal + map · Δpose, noise, rounded to four decimals."""
    deviation = poses - poses[0]
    axes = NOMINAL_AXES + deviation @ joint_map6.T
    axes += np.random.default_rng(seed).normal(0, noise, axes.shape)
    return np.round(axes, 4)


def _six_by_three(arm=ARM) -> np.ndarray:
    """Six axes for XYZ: the arm's three move, the wrist's do not."""
    return np.vstack([arm, np.zeros((3, 3))])


def test_the_fit_finds_a_known_map_through_the_telegrams_four_decimals():
    poses = _training_poses()
    fit = fit_joint_map(poses, _axes(poses, _six_by_three()), "XYZ", "XYZ")
    assert fit.joints == ("A1", "A2", "A3") and fit.dofs == ("X", "Y", "Z")
    assert np.abs(fit.joint_map - ARM).max() < 2e-3 * np.abs(ARM).max()
    # the half travel of each joint: its row times the range
    assert fit.travel == pytest.approx(np.abs(ARM).max(axis=1) * 1.5, rel=1e-3)
    assert np.all(fit.residual <= 1e-4)
    assert "A1, A2, A3" in fit.line()


def test_the_fit_averages_noise_out():
    poses = _training_poses()
    fit = fit_joint_map(poses, _axes(poses, _six_by_three(), noise=2e-4), "XYZ", "XYZ")
    assert np.abs(fit.joint_map - ARM).max() < 1e-2 * np.abs(ARM).max()


def test_the_controlled_dofs_columns_are_the_map():
    """Trained XYZ, controlled X Z: the columns of X and Z, the joints they move."""
    arm = SCALE * np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    poses = _training_poses()
    fit = fit_joint_map(poses, _axes(poses, _six_by_three(arm)), "XYZ", ["X", "Z"])
    assert fit.joints == ("A1", "A3") and fit.joint_map.shape == (2, 2)
    assert np.abs(fit.joint_map - SCALE * np.eye(2)).max() < 1e-5


def test_controlled_dofs_that_move_more_joints_than_dofs_have_no_model():
    """A real arm's wrist follows a translation: XYZ moves six axes."""
    rng = np.random.default_rng(3)
    joint_map6 = SCALE * rng.uniform(0.3, 1.0, (6, 3))
    poses = _training_poses()
    with pytest.raises(JointPlayError, match=r"move 6 joints.*as many moving joints"):
        fit_joint_map(poses, _axes(poses, joint_map6), "XYZ", "XYZ")


def test_controlled_dofs_that_move_fewer_joints_have_no_model():
    arm = ARM.copy()
    arm[0] = 0.0  # Y moves nothing
    poses = _training_poses()
    with pytest.raises(JointPlayError, match="move 2 joints"):
        fit_joint_map(poses, _axes(poses, _six_by_three(arm)), "XYZ", "XYZ")


def test_a_robot_without_axis_positions_has_no_model():
    poses = _training_poses()
    with pytest.raises(JointPlayError, match="sends no axis positions"):
        fit_joint_map(poses, np.full((len(poses), 6), np.nan), "XYZ", "XYZ")


def test_axes_that_do_not_move_have_no_model():
    poses = _training_poses()
    with pytest.raises(JointPlayError, match="do not move"):
        fit_joint_map(poses, np.tile(NOMINAL_AXES, (len(poses), 1)), "XYZ", "XYZ")


def test_axes_that_do_not_follow_the_pose_linearly_are_refused():
    poses = _training_poses()
    axes = _axes(poses, _six_by_three())
    deviation = poses - poses[0]
    axes[:, 1] += 0.02 * deviation[:, 0] ** 2  # a bend over the range: 0.045° at 1.5 mm
    with pytest.raises(JointPlayError, match=r"linearly.*A2"):
        fit_joint_map(poses, axes, "XYZ", "XYZ")


def test_an_ill_conditioned_map_is_refused():
    arm = SCALE * np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 1e-4]])
    poses = _training_poses()
    with pytest.raises(JointPlayError, match="ill-conditioned"):
        fit_joint_map(poses, _axes(poses, _six_by_three(arm)), "XYZ", "XYZ")


@pytest.mark.parametrize(
    "poses, axes, trained, controlled, match",
    [
        (np.zeros((10, 2)), np.zeros((10, 6)), "XYZ", "XYZ", "trained DOFs"),
        (np.zeros(30), np.zeros((30, 6)), "XYZ", "XYZ", "trained DOFs"),
        (np.zeros((30, 3)), np.zeros((30, 5)), "XYZ", "XYZ", r"axes are \(30, 5\)"),
        (np.zeros((30, 3)), np.zeros((29, 6)), "XYZ", "XYZ", "axes are"),
        (np.zeros((30, 3)), np.zeros((30, 6)), "XYZ", ["A"], "not among the trained"),
        (np.zeros((30, 3)), np.zeros((30, 6)), "XYZ", [], "not among the trained"),
        (np.zeros((5, 3)), np.zeros((5, 6)), "XYZ", "XYZ", "only 5 training rows"),
    ],
)
def test_wrong_shapes_are_refused(poses, axes, trained, controlled, match):
    with pytest.raises(JointPlayError, match=match):
        fit_joint_map(poses, axes, trained, controlled)


def test_rows_without_axes_are_left_out():
    poses = _training_poses()
    axes = _axes(poses, _six_by_three())
    axes[::7] = np.nan
    fit = fit_joint_map(poses, axes, "XYZ", "XYZ")
    assert np.abs(fit.joint_map - ARM).max() < 2e-3 * np.abs(ARM).max()


# the determination ---------------------------------------------------------------------
REACH = np.full(3, 1.5)  # the training's half range per DOF (mm), as in _training_poses


def _fit(half_range=1.5):
    poses = _training_poses(half_range=half_range)
    return fit_joint_map(poses, _axes(poses, _six_by_three()), "XYZ", "XYZ")


def _largest_goals(plan: PlayPlan) -> np.ndarray:
    """The largest distance from P per DOF over the plan's goals, the calibrations' travels
    as large as the checks let them be (a band just under BAND_TRAVEL of the travel)."""
    _, goals = _determine(plan, plan.fit.joint_map, 0.999 * BAND_TRAVEL * plan.travel / 2)
    return np.max(np.abs(goals), axis=0)


def _determine(
    plan: PlayPlan,
    true_map: np.ndarray,
    half_width: np.ndarray,
    noise=0.0,
    sensors=lambda x: x,
):
    """The determination run on a robot whose joints (``true_map`` · pose, °) each have a
    play of ±``half_width``: the motor path between standstills is a straight line,
    sampled finely; ``sensors`` maps the arm's Cartesian position to what they read.
    The positions measured, and every goal."""
    rng = np.random.default_rng(5)
    n = len(plan.travel)
    pose = np.zeros(n)
    arm = true_map @ pose + rng.uniform(-1, 1, n) * half_width  # somewhere in the band
    seen: list[np.ndarray] = []
    goals = []
    while moves := plan.next_moves(seen):
        for target, measure in moves:
            goals.append(target)
            for t in np.linspace(0, 1, 50)[1:]:
                motor = true_map @ (pose + t * (target - pose))
                arm = np.clip(arm, motor - half_width, motor + half_width)
            pose = target
            if measure:
                seen.append(sensors(np.linalg.solve(true_map, arm)) + rng.normal(0, noise, n))
    return seen, goals


def _arm_after(plan: PlayPlan, true_map: np.ndarray, half_width: np.ndarray, noise=0.0):
    return _determine(plan, true_map, half_width, noise)[0]


def test_the_determination_finds_each_joints_play():
    fit = _fit()
    plan = PlayPlan.of(fit, 0.2, REACH)
    half = np.array([0.05, 0.03, 0.04]) * SCALE  # mm of a 1 m lever, in °
    model = plan.result(_arm_after(plan, ARM, half, noise=2e-4))
    assert model.half_width == pytest.approx(half, rel=0.02)
    assert model.joints == ("A1", "A2", "A3")
    lines = plan.lines(model)
    assert lines[0].startswith("joint play A1 ±0.0029° (0.05 mm at the tool")


def test_sensors_that_read_a_small_move_larger_than_the_trained_slope_do_not_widen_the_play():
    """A camera's centroid locks to its pixels: over a 0.1 mm move near the working point
    it reads up to 1.2× what its slope over the trained ±1.5 mm says (the simulated cell's
    hole_y), and A1's play came out 20 % wide. The band is measured against a motor move
    of its own length at the same place, which the sensors read with the same gain."""
    fit = _fit()
    plan = PlayPlan.of(fit, 0.2, REACH)
    half = np.array([0.05, 0.03, 0.04]) * SCALE

    def pixel_locked(x: np.ndarray) -> np.ndarray:
        # periodic: slope 1.2 at P, 1 on average over the training (J's slope)
        return x + np.array([0.0, 0.2, 0.1]) * 0.575 / (2 * np.pi) * np.sin(2 * np.pi * x / 0.575)

    seen = _determine(plan, ARM, half, sensors=pixel_locked)[0]
    model = plan.result(seen)
    assert model.half_width == pytest.approx(half, rel=0.03)
    gains = plan.gains(seen)  # A1 is Y alone: read 1.2× near P
    assert gains[0] == pytest.approx(1.2, abs=0.02)
    assert f"the sensors read its moves {gains[0]:.2f}×)" in plan.lines(model, gains)[0]
    linear = plan.result(_determine(plan, ARM, half, sensors=lambda x: x * [1.0, 1.25, 1.0])[0])
    assert linear.half_width == pytest.approx(half, rel=1e-3)  # the fitted map's rounding


def test_moves_go_below_then_above_each_joint_alone_then_down_its_band():
    """All joints from below to P, then per joint: from above back to where it stood (the
    after), then on down by the band just measured, no reversal (the calibration): only
    joint j moves between its before, after and calibration standstills."""
    fit = _fit()
    plan = PlayPlan.of(fit, 0.2, REACH)
    half = np.array([0.05, 0.03, 0.04]) * SCALE
    seen, goals = _determine(plan, ARM, half)
    assert len(seen) == 7 and len(goals) == 11
    joints = [fit.joint_map @ g for g in goals]
    assert joints[0] == pytest.approx(-plan.travel)
    assert np.abs(joints[1]).max() < 1e-12
    base = np.zeros(3)
    for j in range(3):
        above, back, down = joints[2 + 3 * j : 5 + 3 * j]
        step = np.zeros(3)
        step[j] = plan.travel[j]
        assert above == pytest.approx(base + step, abs=1e-12)
        assert back == pytest.approx(base, abs=1e-12)
        moved = base - down
        assert np.delete(moved, j) == pytest.approx(0, abs=1e-12)
        assert moved[j] == pytest.approx(2 * half[j], rel=1e-3)  # the band, as read
        base = down


def test_a_joint_map_that_does_not_describe_the_arm_is_refused():
    fit = _fit()
    plan = PlayPlan.of(fit, 0.2, REACH)
    turned = ARM @ np.array([[0.8, 0.6, 0], [-0.6, 0.8, 0], [0, 0, 1.0]])  # another arm
    half = np.full(3, 0.05 * SCALE)
    with pytest.raises(JointPlayError, match="does not describe the arm"):
        plan.result(_arm_after(plan, turned, half))


def test_a_play_as_large_as_the_travel_is_refused():
    fit = _fit()
    plan = PlayPlan.of(fit, 0.075, REACH)  # b 0.0065° for A1, its band 0.0057°
    with pytest.raises(JointPlayError, match="play larger than the determination's travel"):
        plan.result(_arm_after(plan, ARM, np.full(3, 0.05 * SCALE)))


def test_a_negative_band_is_refused():
    plan = PlayPlan.of(_fit(), 0.2, REACH)
    positions = _arm_after(plan, ARM, np.full(3, 0.01 * SCALE))
    positions[3] = positions[2] - np.linalg.solve(ARM, [0, 1e-3, 0])
    with pytest.raises(JointPlayError, match=r"A2's band .* negative"):
        plan.result(positions)


def test_sensors_that_do_not_see_the_calibration_move_are_refused():
    plan = PlayPlan.of(_fit(), 0.2, REACH)
    positions = _arm_after(plan, ARM, np.full(3, 0.05 * SCALE))
    positions[2] = positions[1]  # A1 moved down its band, the sensors saw nothing
    with pytest.raises(JointPlayError, match=r"A1 moved .* the sensors read"):
        plan.result(positions)


def test_a_missing_measurement_is_refused():
    plan = PlayPlan.of(_fit(), 0.2, REACH)
    positions = _arm_after(plan, ARM, np.full(3, 0.05 * SCALE))
    with pytest.raises(JointPlayError, match="need 7"):
        plan.result(positions[:6])
    positions[1] = np.array([np.nan, 0, 0])
    with pytest.raises(JointPlayError, match="no values"):
        plan.result(positions)


def test_a_plan_inside_the_trained_range_keeps_its_travel():
    fit = _fit()
    plan = PlayPlan.of(fit, 0.2, REACH)
    assert plan.scale == 1.0 and plan.travel == pytest.approx(0.2 * fit.travel)
    assert np.all(_largest_goals(plan) <= REACH)


def test_a_plan_whose_moves_would_leave_the_trained_range_is_scaled_into_it():
    """The simulated arm trained over ±2 mm at play_travel 1.0: "all joints from below"
    sums the joints' directions and would go to Z −2.24 mm."""
    fit = _fit(half_range=2.0)
    reach = np.full(3, 2.0)
    unscaled = -(np.linalg.inv(fit.joint_map) @ fit.travel)
    assert np.abs(unscaled).max() > 2.2  # what the plan must not do
    plan = PlayPlan.of(fit, 1.0, reach)
    largest = _largest_goals(plan)
    assert np.all(largest <= reach)
    assert largest.max() == pytest.approx(2.0, rel=0.02)  # as far as the range allows
    assert 0 < plan.scale < 1 and plan.travel == pytest.approx(plan.scale * fit.travel)


def test_an_ill_conditioned_map_scales_its_travel_far_down_and_stays_inside():
    """A κ≈400 two-DOF map: its goals at the default 0.25 would be 50 mm for a ±2 mm
    training."""
    M = 0.057 * np.array([[1.0, 1.0], [1.0, 1.01]])
    fit = JointFit(("X", "Y"), ("A1", "A2"), M, 2 * np.abs(M).max(axis=1), np.zeros(2))
    reach = np.full(2, 2.0)
    plan = PlayPlan.of(fit, 0.25, reach)
    assert np.all(_largest_goals(plan) <= reach)
    assert plan.scale < 0.1


@pytest.mark.parametrize(
    "reach", [np.zeros(3), np.array([1.5, np.nan, 1.5]), np.array([1.5, -1.0, 1.5]), np.ones(2)]
)
def test_a_plan_without_room_is_refused(reach):
    with pytest.raises(JointPlayError, match="would leave the trained range"):
        PlayPlan.of(_fit(), 0.2, reach)


@pytest.mark.parametrize("share", [0.0, -0.1, 1.5, float("nan")])
def test_a_travel_share_outside_0_1_is_refused(share):
    with pytest.raises(JointPlayError, match="share"):
        PlayPlan.of(_fit(), share, REACH)


def test_the_arm_position_is_the_controllers_estimate():
    J = np.array([[1.0, 0.0], [0.0, 2.0], [0.0, 0.0]])
    assert arm_position(J, np.zeros(3), np.array([1.0, 1.0, 5.0])) == pytest.approx([1, 2])
    assert np.isnan(arm_position(J, np.zeros(3), np.array([np.nan, 1.0, 5.0]))).all()
