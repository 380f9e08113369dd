"""The cell physics model: geometry of every sensor against analytic answers, the robot's
motion and play, failures on request, and traces whose Jacobian and hysteresis are the ones
the physics says they must be."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from simulators.physics.camera import Camera
from simulators.physics.cell import Cell
from simulators.physics.clock import ManualClock, RealTimeClock
from simulators.physics.example import HOME, example_cell, example_signals
from simulators.physics.motion import Trapezoid
from simulators.physics.play import JointPlay, typical_joint_map
from simulators.physics.pose import Pose
from simulators.physics.robot import RobotConfig, SawTooth, SimulatedRobot
from simulators.physics.sensors import DistanceStatus, LaserDistanceSensor
from simulators.physics.stripe import StripeSensor
from simulators.physics.workobject import Face, Hole, WorkObject
from simulators.trace import SyntheticPlan, main, record_training
from vsd.evaluation.image import dark_blob_centroid
from vsd.evaluation.profile import step_edge
from vsd.identification.methods import identify
from vsd.identification.problem import IdentificationProblem
from vsd.trace_csv import read_trace

DOWN = Pose.from_xyzabc([0, 0, 0, 0, 0, 180])


def _still_cell(work_object, sensors, tool=(0, 0, 0, 0, 0, 0)) -> Cell:
    robot = SimulatedRobot(RobotConfig(home=tool))
    return Cell(robot, work_object, sensors)


def _only(cell: Cell, name: str):
    cell.run_for(0.1)
    return cell.latest(name).data


# -- geometry --------------------------------------------------------------------------


@given(
    st.floats(-20, 20),
    st.floats(-20, 20),
    st.floats(-15, 15),
    st.floats(-15, 15),
    st.floats(-10, 10),
    st.floats(-10, 10),
)
@settings(max_examples=60, deadline=None)
def test_distance_to_a_plane_is_the_analytic_one(dx, dy, tilt_a, tilt_b, sa, sb):
    # a tilted plane through (0, 0, −60) and a sensor tilted the other way
    plane = Pose.from_xyzabc([0, 0, -60, tilt_a, tilt_b, 0])
    face = Face("plane", (-500, -500, 0), (1000, 0, 0), (0, 1000, 0))
    sensor = LaserDistanceSensor(
        "d", Pose.from_xyzabc([dx, dy, 0, 0, sa, 180 + sb]), start_of_range=10, measuring_range=200
    )
    cell = _still_cell(WorkObject((face,), plane), [sensor])
    mounted = cell.robot.true_tool_poses_at([0.0]) @ sensor.mount
    origin, beam = mounted.position[0], mounted.apply_direction(np.array([0, 0, 1.0]))[0]
    normal = plane.apply_direction(np.array([0, 0, 1.0]))
    expected = ((plane.position - origin) @ normal) / (beam @ normal)
    reading = _only(cell, "d")
    assert reading.status[0] == DistanceStatus.OK
    assert reading.distance[0] == pytest.approx(expected, abs=1e-9)


def test_distance_sensor_reports_range_errors_and_saturates_at_a_collision():
    sheet = Face("sheet", (-100, -100, 0), (200, 0, 0), (0, 200, 0))
    placed = WorkObject((sheet,), Pose.from_xyzabc([0, 0, -65, 0, 0, 0]))

    def status(start, length, contact=None, where=(0, 0)):
        sensor = LaserDistanceSensor(
            "d",
            Pose.from_xyzabc([*where, 0, 0, 0, 180]),
            start_of_range=start,
            measuring_range=length,
            contact=contact,
        )
        return _only(_still_cell(placed, [sensor]), "d")

    assert status(70, 50).status[0] == DistanceStatus.TOO_CLOSE
    assert status(10, 50).status[0] == DistanceStatus.TOO_FAR
    edge = status(10, 50.0 * 1.02 + 5)  # 65 lies in the end reserve: still a value
    assert edge.status[0] == DistanceStatus.OK
    assert status(40, 50, where=(500, 0)).status[0] == DistanceStatus.NO_OBJECT
    assert np.isnan(status(40, 50, where=(500, 0)).distance[0])
    assert status(40, 50, contact=70.0).distance[0] == pytest.approx(70.0)  # pushed along


def _step_object() -> WorkObject:
    # a sheet at z = 0 and a plate 20 mm high beyond x = 10, its edge facing −x
    faces = (
        Face("low", (-100, -50, 0), (110, 0, 0), (0, 100, 0)),
        Face("high", (10, -50, 20), (90, 0, 0), (0, 100, 0)),
        Face("wall", (10, -50, 0), (0, 0, 20), (0, 100, 0)),
    )
    return WorkObject(faces, Pose.from_xyzabc([0, 0, -100, 0, 0, 0]))


def test_stripe_profile_shows_the_step_where_it_is():
    stripe = StripeSensor("s", DOWN, points=1000, z_near=50, z_far=150, width_near=40, width_far=80)
    cell = _still_cell(_step_object(), [stripe])
    profile = _only(cell, "s")
    x, z = profile.x[0], profile.z[0]
    # sensor x = tool x, looking down from 100 mm above the sheet
    edge = step_edge(x, z)
    spacing = np.nanmedian(np.diff(x))
    assert edge.x == pytest.approx(10.0, abs=spacing)
    assert edge.near_z == pytest.approx(80.0) and edge.far_z == pytest.approx(100.0)
    assert np.nanmin(x) == pytest.approx(-(40 + 40 * 0.5) / 2, rel=0.02)  # trapezoid at z=100
    # moving the tool 3 mm along +X moves the edge 3 mm towards −x in the sensor frame
    cell.robot.move_to([3, 0, 0, 0, 0, 0])
    cell.run_for(1.0)
    moved = step_edge(*(a[0] for a in (cell.latest("s").data.x, cell.latest("s").data.z)))
    assert moved.x == pytest.approx(7.0, abs=spacing)


def test_stripe_points_hidden_from_the_detector_are_missing():
    # the detector sits 60 mm beside the laser plane (sensor +y = tool −y); a 30 mm ridge
    # 5 mm from the plane on that side, along x > 0 only, hides the sheet behind it: the
    # sight line from a spot (x, 0, −100) to the detector (0, −60, 0) crosses y = −5 at
    # height −91.7 (below the ridge's top, −70) and at x·11/12, inside the ridge iff x > 0
    faces = (
        Face("sheet", (-100, -100, -100), (200, 0, 0), (0, 200, 0)),
        Face("ridge", (0, -5, -100), (0, 0, 30), (100, 0, 0)),
    )
    sensor = StripeSensor(
        "s", DOWN, points=801, z_near=50, z_far=150, width_near=40, width_far=80, baseline=60
    )
    profile = _only(_still_cell(WorkObject(faces), [sensor]), "s")
    seen = np.isfinite(profile.z[0])
    # the fan's rays are ordered from −x to +x; spots left of the ridge are seen, right hidden
    rays_x = sensor._origins[:, 0]
    assert seen[rays_x < -0.1].all()
    assert not seen[rays_x > 0.1].any()
    np.testing.assert_allclose(profile.z[0][seen], 100.0)


@pytest.mark.parametrize(
    "tool", [(0, 0, 0, 0, 0, 0), (3, -2, 0, 0, 0, 0), (1, 2, 5, 4, 0, 0), (-2, 1, -3, 0, 1.5, -1)]
)
def test_the_hole_image_centroid_is_where_the_pinhole_model_puts_the_hole(tool):
    sheet = Face("sheet", (-100, -100, 0), (200, 0, 0), (0, 200, 0), holes=(Hole((100, 100), 6),))
    part = WorkObject((sheet,), Pose.from_xyzabc([0, 0, -120, 0, 0, 0]))
    camera = Camera("c", DOWN, width=240, height=180, focal=300.0, noise=1.0, blur=0.8, seed=3)
    cell = _still_cell(part, [camera], tool)
    image = _only(cell, "c").image[0]
    in_camera = (
        (cell.robot.true_tool_poses_at([0.0]) @ camera.mount)
        .inverse()
        .apply(np.array([0.0, 0.0, -120.0]))
    )
    expected = camera.project(in_camera)[0]
    assert image.dtype == np.uint8 and image.shape == (180, 240)
    # the centroid of a tilted circle's image differs from the projected centre by far less
    # than this for tilts of a few degrees
    np.testing.assert_allclose(dark_blob_centroid(image), expected, atol=0.05)


# -- the robot --------------------------------------------------------------------------


def _to_rest(robot: SimulatedRobot) -> np.ndarray:
    """The reported poses from now until the robot stands at its target."""
    path = [robot.reported_pose()]
    while not robot.at_rest:
        robot.step()
        path.append(robot.reported_pose())
        assert robot.time < 5
    return np.array(path)


@pytest.mark.parametrize("cycle", [0.004, 0.012])
def test_robot_moves_with_limited_speed_and_acceleration_and_stops_on_target(cycle):
    config = RobotConfig(
        home=HOME,
        cycle=cycle,
        max_speed=(100,) * 3 + (10,) * 3,
        max_acceleration=(1000,) * 3 + (100,) * 3,
    )
    robot = SimulatedRobot(config)
    target = np.array(HOME) + [10, -4, 0, 0, 0, 2]
    robot.move_to(target)
    path = _to_rest(robot)
    speed = np.diff(path, axis=0) / cycle
    accel = np.diff(speed, axis=0) / cycle
    np.testing.assert_allclose(path[-1], target, atol=1e-12)
    # full speed, or within one cycle's speed step of it
    assert 100 - 1000 * cycle <= np.abs(speed[:, 0]).max() <= 100 + 1e-9
    assert np.abs(speed[:, 5]).max() <= 10 + 1e-9
    assert np.abs(accel[:, :3]).max() <= 2 * 1000 + 1e-6  # the last braking cycle may snap
    assert np.all(path[:, 0] <= target[0] + 1e-12), "no overshoot"
    # each axis runs its own trapezoid; the slowest (C: 2° at 10°/s) decides
    slowest = max(
        Trapezoid(d, v, a).duration
        for d, v, a in zip(target - HOME, config.max_speed, config.max_acceleration, strict=True)
        if d
    )
    assert robot.time == pytest.approx(slowest, abs=2 * cycle)


def _ptp_path(robot: SimulatedRobot, pose) -> np.ndarray:
    robot.ptp_to(pose)
    return _to_rest(robot)


def test_a_ptp_move_is_joint_synchronised_every_joint_moves_one_way():
    """The exported program's PTP VSD_NOMINAL between jobs: a KUKA PTP starts and ends every
    axis together, each joint moving one way. Axes moving on their own would reverse the
    shoulder (0.8 X + 0.6 Z) on the way back from X −1, Z +1.5, and the daemon's arm tracker,
    which sees no telegram of that move, would believe the arm on the wrong side of its play."""
    home = np.array(HOME)
    away = home + [-1.0, 0.2, 1.5, 0.0, 0.0, 0.05]
    joint_map = typical_joint_map()
    robot = SimulatedRobot(RobotConfig(home=HOME, play=JointPlay([0.05] * 6, joint_map)))
    robot.move_to(away)
    _to_rest(robot)
    path = _ptp_path(robot, home)
    np.testing.assert_allclose(path[-1], home, atol=1e-12)
    joints = (path - home) @ joint_map.T
    steps = np.diff(joints, axis=0)
    moving = np.abs(joints[0] - joints[-1]) > 1e-9
    for j in np.flatnonzero(moving):
        direction = np.sign(joints[-1, j] - joints[0, j])
        assert np.all(steps[:, j] * direction >= -1e-12), f"joint {j} reversed"
    # straight in Cartesian space too (the map is linear): every axis the same share of its way
    moved = away != home
    share = (path[:, moved] - away[moved]) / (home - away)[moved]
    np.testing.assert_allclose(share, np.repeat(share[:, :1], moved.sum(), axis=1), atol=1e-9)
    # the plain move_to lets each axis run its own trapezoid: the shoulder reverses
    robot.move_to(away)
    _to_rest(robot)
    robot.move_to(home)
    shoulder = np.diff((_to_rest(robot) - home) @ joint_map[1])
    assert shoulder.max() > 1e-6 and shoulder.min() < -1e-6


def test_a_ptp_move_takes_the_slowest_axis_time():
    home = np.array(HOME)
    config = RobotConfig(home=HOME, max_speed=(100,) * 3 + (10,) * 3)
    robot = SimulatedRobot(config)
    target = home + [10, -4, 0, 0, 0, 2]
    _ptp_path(robot, target)
    slowest = max(
        Trapezoid(d, v, a).duration
        for d, v, a in zip(target - home, config.max_speed, config.max_acceleration, strict=True)
        if d
    )
    assert robot.time == pytest.approx(slowest, abs=2 * config.cycle)
    # the next move is at the axes' own limits again
    robot.move_to(home)
    assert np.array_equal(robot.speed_limit, np.asarray(config.max_speed, float))


def test_joint_play_makes_the_true_pose_lag_and_couples_dofs():
    play = JointPlay([0.05] * 6, typical_joint_map())
    robot = SimulatedRobot(RobotConfig(home=HOME, play=play))
    home = np.array(HOME)
    robot.move_to(home + [1, 0, 0, 0, 0, 0], speed=5)
    while not robot.at_rest:
        robot.step()
    forward = robot.true - home
    robot.move_to(home - [1, 0, 0, 0, 0, 0], speed=5)
    while not robot.at_rest:
        robot.step()
    backward = robot.true - home
    # reported = commanded; the true pose lags in X and is shifted in Z (shoulder/elbow)
    np.testing.assert_allclose(robot.reported_pose(), home - [1, 0, 0, 0, 0, 0])
    h = (forward - [1, 0, 0, 0, 0, 0] - (backward + [1, 0, 0, 0, 0, 0])) / 2
    np.testing.assert_allclose(h, play.hysteresis()[0], atol=1e-12)
    assert h[0] < 0 and abs(h[2]) > 1e-3 and h[1] == 0


def test_repeatability_and_saw_tooth_disturb_only_the_true_pose():
    config = RobotConfig(
        home=HOME,
        repeatability=(0.01, 0.001),
        repeatability_length=0.5,  # renewed every 0.5 mm of travel
        seed=4,
        saw_tooth=SawTooth(joint=0, pitch=0.5, amplitude=0.02),
    )
    robot = SimulatedRobot(config)
    robot.move_to(np.array(HOME) + [0, 3, 0, 0, 0, 0], speed=2)
    errors = []
    while not robot.at_rest:
        robot.step()
        errors.append(robot.true - robot.commanded)
    errors = np.array(errors)
    assert 0.003 < errors[:, 0].std() < 0.03  # repeatability σ ≈ 0.01 mm
    assert np.abs(errors[:, 1]).max() < 0.01 + 5 * 0.01  # saw tooth ±0.01 plus noise
    assert np.all(robot.reported_pose() == robot.commanded)
    standing = robot.true.copy()
    for _ in range(100):
        robot.step()
    assert np.all(robot.true == standing)  # no wander at standstill
    robot.reposition()
    assert np.abs(robot.true - standing).max() > 0


def test_a_sensor_delay_looks_at_the_robot_in_the_past():
    sheet = Face("sheet", (-100, -100, 0), (200, 0, 0), (0, 200, 0))
    part = WorkObject((sheet,), Pose.from_xyzabc([0, 0, -65, 0, 0, 0]))
    sensor = LaserDistanceSensor("d", DOWN, rate=1000, delay=0.1)
    cell = _still_cell(part, [sensor])
    cell.robot.move_to([0, 0, 5, 0, 0, 0], speed=10)
    cell.run_for(0.3)
    sample = cell.latest("d")
    assert sample.timestamp == pytest.approx(0.3, abs=1e-3)
    # measured 0.1 s earlier: where the robot was then, not now
    then = cell.robot.true_poses_at([sample.timestamp - 0.1])[0, 2]
    assert sample.data.distance[0] == pytest.approx(65 + then, abs=1e-9)
    assert cell.robot.true[2] > then + 0.5


# -- the work object and failures --------------------------------------------------------


def test_part_placement_and_form_deviation_move_what_the_sensors_see():
    cell = example_cell(noise=0, camera=False)
    cell.run_for(0.1)
    assert cell.latest("dx").data.distance[0] == pytest.approx(70.0)
    cell.place_work_object((1.0, 0, 0, 0, 0, 0))
    cell.run_for(0.01)
    assert cell.latest("dx").data.distance[0] == pytest.approx(69.0)
    cell.place_work_object(end=-0.5)  # the part is 0.5 mm too short at its end wall
    cell.run_for(0.01)
    assert cell.latest("dx").data.distance[0] == pytest.approx(70.5)
    assert cell.latest("dz1").data.distance[0] == pytest.approx(65.0)
    with pytest.raises(ValueError, match="unknown faces"):
        cell.place_work_object(nose=1.0)


def test_a_failing_sensor_fails_as_told():
    cell = example_cell(noise=1.0, camera=False)
    cell.sensor("dz1").fail("stop", at=0.5)
    cell.sensor("dz2").fail("freeze", at=0.5)
    cell.sensor("dz3").fail("garbage", at=0.5)
    cell.robot.move_to(np.array(HOME) + [0, 0, 1, 0, 0, 0], speed=2)
    cell.run_for(0.49)
    before = {n: cell.latest(n) for n in ("dz1", "dz2", "dz3")}
    assert all(s is not None for s in before.values())
    cell.run_for(0.3)
    assert cell.latest("dz1") is None  # silent
    frozen = [cell.latest("dz2")]
    cell.run_for(0.2)
    frozen.append(cell.latest("dz2"))
    assert frozen[0].tick != frozen[1].tick  # new samples keep coming …
    assert frozen[0].data.distance[0] == frozen[1].data.distance[0]  # … with the same value
    garbage = np.array([cell.measure("dz3", [k]).distance[0] for k in range(1000, 1100)])
    honest = np.array([cell.measure("dz2", [k]).distance[0] for k in range(100, 200)])
    assert np.nanstd(garbage) > 100 * np.nanstd(honest)
    with pytest.raises(ValueError, match="unknown sensor fault"):
        cell.sensor("dx").fail("explode", at=1.0)


def test_real_time_clock_follows_the_monotonic_clock():
    ticks = iter([10.0, 10.5, 12.0])
    clock = RealTimeClock(speed=2.0, monotonic=lambda: next(ticks))
    assert clock.now() == 1.0 and clock.now() == 4.0
    manual = ManualClock()
    with pytest.raises(ValueError):
        manual.advance(-1)


# -- traces from the physics ---------------------------------------------------------------


def _identified_F(trace):
    problem = IdentificationProblem.from_trace(trace)
    return identify(problem, "feature").F


def test_identified_feature_jacobian_matches_the_physics_sensitivity():
    cell = example_cell(seed=1, camera=True)
    amplitude = {"X": 1.0, "Y": 1.0, "Z": 1.0, "A": 0.5}
    plan = SyntheticPlan(dofs=("X", "Y", "Z", "A"), speeds=(1.0,), amplitude=amplitude)
    trace, truth = record_training(cell, example_signals(), plan)
    F = _identified_F(trace)
    assert truth.feature_jacobian.shape == F.shape == (4, 9)
    # sensitivities are ~1 per mm; quantisation of edge and pixels and noise stay far below
    np.testing.assert_allclose(F, truth.feature_jacobian, atol=0.02)
    # the trace is faster than real time and at the robot's cycle
    assert np.median(np.diff(trace.t)) == pytest.approx(0.012)


def _measured_hysteresis(trace, step, speed: float, settle: float = 0.1) -> np.ndarray:
    """h per signal in one step: samples after ``settle`` s of constant speed only (a
    delayed sensor still sees the turn), one slope, separate forward and backward
    intercepts (thesis 6.3.1), plain least squares. Independent of vsd's estimator."""
    rows = np.arange(step.start, step.stop)
    dr, ds = trace.deviations(rows)
    r, t = dr[:, trace.dofs.index(step.name)], trace.t[rows]
    v = np.gradient(r, t)
    window = int(np.ceil(settle / np.median(np.diff(t))))
    moving = np.isclose(np.abs(v), speed, rtol=0.02) & (np.sign(v) == np.sign(np.roll(v, 1)))
    run = np.convolve(moving, np.ones(window), "full")[: len(moving)]
    steady = run >= window
    forward = v > 0
    X = np.column_stack([r, forward, ~forward]).astype(float)
    out = []
    for j in range(ds.shape[1]):
        ok = steady & np.isfinite(ds[:, j])
        coef, *_ = np.linalg.lstsq(X[ok], ds[ok, j], rcond=None)
        out.append((coef[1] - coef[2]) / 2)
    return np.array(out)


def _steps(trace, dof):
    return [step for step in trace.steps if step.name == dof]


def test_a_pure_sample_delay_gives_hysteresis_proportional_to_speed():
    cell = example_cell(seed=2, delay=0.08, noise=0.2, camera=False)
    plan = SyntheticPlan(dofs=("X", "Z"), speeds=(1.0, 3.0))
    trace, truth = record_training(cell, example_signals(camera=False), plan)
    for i, dof in enumerate(plan.dofs):
        for speed, step in zip(plan.speeds, _steps(trace, dof), strict=True):
            expected = truth.H_s(speed)[i]  # −F·v·0.08: the sensors lag the robot
            np.testing.assert_allclose(
                _measured_hysteresis(trace, step, speed), expected, atol=0.006
            )
    # dx (1500 Hz) sees X with F = 1: −v·(0.08 + half a sensor period)
    assert truth.H_s(3.0)[0][3] == pytest.approx(-1.0 * 3.0 * (0.08 + 0.5 / 1500))


def test_a_pure_joint_play_gives_speed_independent_hysteresis_across_dofs():
    play = JointPlay([0.03] * 6, typical_joint_map())
    cell = example_cell(
        robot=RobotConfig(home=HOME, play=play, seed=3), seed=3, noise=0.2, camera=False
    )
    plan = SyntheticPlan(dofs=("X", "Y"), speeds=(2.0,))
    trace, truth = record_training(cell, example_signals(camera=False), plan)
    for i, dof in enumerate(plan.dofs):
        (step,) = _steps(trace, dof)
        measured = _measured_hysteresis(trace, step, 2.0)
        np.testing.assert_allclose(measured, truth.H_s0[i], atol=0.004)
    # tracing X shows hysteresis in Z (dz sensors) although Z never moved
    assert abs(truth.H_s0[0][0]) > 0.005


def test_trace_command_writes_the_trace_and_its_ground_truth(tmp_path, capsys):
    out = tmp_path / "train.csv"
    assert (
        main(
            [
                str(out),
                "--dofs",
                "X,Y",
                "--no-camera",
                "--speed",
                "5",
                "--delay",
                "0.01",
                "--play",
                "0.02",
                "--dual-speed",
                "1",
                "5",
            ]
        )
        == 0
    )
    trace = read_trace(out)
    truth = json.loads((tmp_path / "train.truth.json").read_text())
    assert trace.dofs == ["X", "Y"] and trace.signals == truth["signals"]
    assert np.array(truth["feature_jacobian"]).shape == (2, 7)
    assert truth["sample_delay"][0] == pytest.approx(-0.01 - 0.5 / 1500)
    assert truth["speeds"] == [1.0, 5.0] and len(truth["play"]["half_width"]) == 6
    assert main([str(out), "--dofs", "X,Q"]) == 2
    assert "DOFs must be" in capsys.readouterr().err


def test_a_collision_in_the_trace_ends_the_linear_range_where_it_happens(tmp_path):
    # dz1 touches the part 0.5 mm below the working point: moving Z further down, the
    # distance saturates (Fig. 4.2 d); identification must stop the range there
    out = tmp_path / "collision.csv"
    assert (
        main(
            [
                str(out),
                "--dofs",
                "Z",
                "--no-camera",
                "--speed",
                "2",
                "--collision",
                "64.5",
                "--outliers",
                "0.01",
            ]
        )
        == 0
    )
    trace = read_trace(out)
    rows = trace.rows_of_dof("Z")
    dr, ds = trace.deviations(rows)
    dz1 = ds[:, trace.signals.index("dz1")]
    assert np.nanmax(np.abs(dz1[dr[:, 0] < -0.6] - (64.5 - 65.0))) > 0.3  # outliers exist
    assert np.nanmedian(dz1[dr[:, 0] < -0.6]) == pytest.approx(-0.5, abs=0.01)
    problem = IdentificationProblem.from_trace(trace)
    low, high = problem.linear_ranges(np.ones(len(trace.signals), bool))["Z"]
    assert low == pytest.approx(-0.5, abs=0.1) and high == pytest.approx(2.0, abs=0.05)


def test_a_cell_on_the_real_time_clock_moves_the_robot_as_time_passes():
    now = [100.0]
    cell = example_cell(noise=0, camera=False, clock=RealTimeClock(monotonic=lambda: now[0]))
    cell.robot.move_to(np.array(HOME) + [0, 0, 1, 0, 0, 0], speed=10)
    assert cell.sync() == 0.0 and cell.robot.time == 0.0
    now[0] += 0.5  # half a second of wall time
    assert cell.sync() == pytest.approx(0.5)
    assert cell.robot.time == pytest.approx(0.5, abs=0.012)
    assert cell.robot.reported_pose()[2] - HOME[2] == pytest.approx(1.0)
    assert cell.latest("dz1").data.distance[0] == pytest.approx(66.0)
