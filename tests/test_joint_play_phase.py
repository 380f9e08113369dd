"""The training's play determination (vsd.daemon.joint_training.determine_play) against a
stand-in robot whose joints have play and sensors that see the arm: the half widths it
finds, the robot back at the working point, and a determination that breaks down leaving
the training without a joint model (said), never failed."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest
import yaml

from simulators.simulated_cell import CONFIG
from vsd.config import load_config
from vsd.control.joint_fit import JointFit
from vsd.daemon import joint_training
from vsd.daemon.jobs import JobFailedError
from vsd.daemon.joint_training import determine_play

SCALE = 180 / (np.pi * 1000)
ARM = SCALE * np.array([[0.0, 1.0, 0.0], [0.8, 0.0, 0.6], [-0.6, 0.0, 0.8]])
HALF = np.array([0.05, 0.03, 0.04]) * SCALE  # ° per joint


class _Robot:
    """Follows its target at once (motor side); each joint's arm behind a play of ±HALF."""

    def __init__(self):
        self.target = np.zeros(6)
        self.arm = np.zeros(3)  # arm-side joint angles
        self.ipoc = 0

    def move_to(self, target, speed=None):
        self.target = np.asarray(target, float).copy()
        motor = ARM @ self.target[:3]
        self.arm = np.clip(self.arm, motor - HALF, motor + HALF)

    def hold(self):
        pass

    def silent_for(self):
        return 0.0

    def told_all(self):
        return True

    def pose(self):
        self.ipoc += 4
        return time.monotonic(), self.target.copy(), self.ipoc

    def arm_pose(self) -> np.ndarray:
        return np.linalg.solve(ARM, self.arm)


class _EnvelopeRobot(_Robot):
    """Its link clips every target into ±``envelope`` (XYZ) and then has not told the robot
    the whole target (``told_all`` false), as the RSI link's guard does."""

    def __init__(self, envelope: float):
        super().__init__()
        self.envelope = envelope
        self.asked = np.zeros(3)  # the largest target asked per DOF
        self.clipped = False

    def move_to(self, target, speed=None):
        target = np.asarray(target, float)
        self.asked = np.maximum(self.asked, np.abs(target[:3]))
        inside = np.clip(target, -self.envelope, self.envelope)
        self.clipped = bool(np.abs(inside - target).max() > 1e-6)
        super().move_to(inside, speed)

    def told_all(self):
        return not self.clipped


class _Hub:
    """Eight signals that see the arm's X Y Z through F (and a little noise)."""

    def __init__(self, robot, names, F, broken: bool | Exception = False, sensors=None):
        self.robot, self.names, self.F, self.broken = robot, names, F, broken
        self.sensors = sensors or (lambda x: x)  # the arm's X Y Z as the sensors read it
        self.rng = np.random.default_rng(3)

    def since(self, start):
        return np.full(len(self.names), 50)

    def mean_since(self, start):
        if isinstance(self.broken, Exception):
            raise self.broken
        if self.broken:
            raise RuntimeError("a driver bug")
        seen = self.sensors(self.robot.arm_pose())
        return self.F.T @ seen + self.rng.normal(0, 1e-5, len(self.names))


def _setup(broken: bool | Exception = False, config=None, robot=None, half_range=1.5, sensors=None):
    config = config or load_config(CONFIG)
    names = list(config.control_signal_names)
    F = np.random.default_rng(1).normal(size=(3, len(names)))
    J = np.linalg.pinv(F)  # Jᵀ F ᵀ = I: Jᵀ Δs is the arm's X Y Z
    robot = robot or _Robot()
    hub = _Hub(robot, names, F, broken, sensors)
    travel = half_range * np.abs(ARM).max(1)  # each joint's half travel over the training
    fit = JointFit(("X", "Y", "Z"), ("A1", "A2", "A3"), ARM, travel, np.zeros(3))
    model = (["X", "Y", "Z"], J, np.zeros(len(names)))
    return config, robot, hub, fit, model


def test_the_determination_finds_each_joints_play_and_ends_at_the_working_point():
    config, robot, hub, fit, model = _setup()
    said: list[str] = []
    record = asyncio.run(determine_play(robot, hub, config, fit, model, said.append))
    assert record["joints"] == ["A1", "A2", "A3"]
    assert np.array(record["half_width"]) == pytest.approx(HALF, rel=0.02)
    assert np.abs(robot.target).max() < 1e-12
    assert any("joint play A1 ±0.0029° (0.05 mm at the tool" in line for line in said)
    assert any("determined in" in line for line in said)


def test_sensors_locked_to_pixels_do_not_widen_the_play():
    """The simulated cell's camera reads a 0.1 mm move near the working point up to 1.2×
    its trained slope (a centroid locked to the pixels of a 160×120 image; 0.575 mm a
    pixel): A1 (Y, seen by hole_y) came out 16–26 % wide, A2 8–12 %."""
    pitch, gain = 0.575, np.array([0.12, 0.2, 0.0])  # slope 1 + gain at P, 1 on average

    def pixel_locked(x):
        return x + gain * pitch / (2 * np.pi) * np.sin(2 * np.pi * x / pitch)

    config, robot, hub, fit, model = _setup(sensors=pixel_locked)
    said: list[str] = []
    record = asyncio.run(determine_play(robot, hub, config, fit, model, said.append))
    assert np.array(record["half_width"]) == pytest.approx(HALF, rel=0.03), said
    assert np.abs(robot.target).max() < 1e-12


def test_a_check_that_fails_on_the_way_leaves_no_joint_model_and_goes_home():
    """Sensors that read X and Z the wrong way round: A2's band is negative once its
    approach from above is measured, the robot off P by A1's calibration."""
    config, robot, hub, fit, model = _setup(sensors=lambda x: x * np.array([-1.0, 1.0, -1.0]))
    said: list[str] = []
    record = asyncio.run(determine_play(robot, hub, config, fit, model, said.append))
    assert record == {}
    assert any("not modelled: A2's band" in line and "negative" in line for line in said), said
    assert np.abs(robot.target).max() < 1e-12


def test_a_determination_that_breaks_down_leaves_no_joint_model_and_goes_home():
    config, robot, hub, fit, model = _setup(broken=True)
    said: list[str] = []
    record = asyncio.run(determine_play(robot, hub, config, fit, model, said.append))
    assert record == {}
    assert any("joint play not modelled: internal error RuntimeError" in line for line in said)
    assert np.abs(robot.target).max() < 1e-12


def _edge_config(tmp_path):
    """The simulated cell trained over ±2 mm, the envelope ±2 mm, the whole travel: "all
    joints from below" would go to Z −2.24 mm."""
    data = yaml.safe_load(CONFIG.read_text())
    data["training"].update(range={"X": 2, "Y": 2, "Z": 2}, play_travel=1.0, speeds=[4.0])
    data["control"]["envelope"].update(X=2, Y=2, Z=2)
    path = tmp_path / "edge.yaml"
    path.write_text(yaml.safe_dump(data))
    return load_config(path)


def test_the_determination_never_asks_for_a_target_beyond_the_trained_range(tmp_path):
    robot = _EnvelopeRobot(envelope=2.0)
    config, robot, hub, fit, model = _setup(
        config=_edge_config(tmp_path), robot=robot, half_range=2.0
    )
    said: list[str] = []
    record = asyncio.run(determine_play(robot, hub, config, fit, model, said.append))
    assert np.all(robot.asked <= 2.0), robot.asked
    assert record["joints"] == ["A1", "A2", "A3"]  # the travel cut to fit, still a model
    assert np.array(record["half_width"]) == pytest.approx(HALF, rel=0.02)
    assert any("travel cut to" in line and "trained range" in line for line in said), said
    assert np.abs(robot.target).max() < 1e-12


def test_a_failed_sensor_leaves_no_joint_model_and_goes_home():
    failed = JobFailedError("sensor_failed", "joint play: dz1 gave no values")
    config, robot, hub, fit, model = _setup(broken=failed)
    said: list[str] = []
    record = asyncio.run(determine_play(robot, hub, config, fit, model, said.append))
    assert record == {}
    assert any("joint play not modelled: dz1 gave no values" in line for line in said), said
    assert np.abs(robot.target).max() < 1e-12


@pytest.mark.parametrize("event", ["link_lost", "timeout"])
def test_a_lost_link_or_a_timeout_fails_the_training(event):
    config, robot, hub, fit, model = _setup(broken=JobFailedError(event, "joint play: gone"))
    with pytest.raises(JobFailedError) as raised:
        asyncio.run(determine_play(robot, hub, config, fit, model, lambda *_: None))
    assert raised.value.event == event


def test_the_walk_home_has_the_time_its_distance_needs(monkeypatch):
    """A determination that broke off 100 mm away (at 2 mm/s) is given more than 50 s."""
    config, robot, *_ = _setup()
    robot.move_to(np.array([100.0, 0, 0, 0, 0, 0]))
    given: list[float] = []

    class _Given(joint_training.Watch):
        def __init__(self, robot, timeout, what, grace=0.1):
            given.append(timeout)
            raise JobFailedError("abort", "measured")

    monkeypatch.setattr(joint_training, "Watch", _Given)
    with pytest.raises(JobFailedError, match="measured"):
        asyncio.run(joint_training._back_home(robot, config, np.zeros(6)))
    speed = max(config.training.speeds)
    assert given and given[0] > 100.0 / speed
