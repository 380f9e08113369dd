"""The training's play determination (vsd.daemon.joint_training.determine_play) against a
stand-in robot whose joints have play and sensors that see the arm: the half widths it
finds, the robot back at the working point, and a determination that breaks down leaving
the training without a joint model (said), never failed."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from simulators.simulated_cell import CONFIG
from vsd.config import load_config
from vsd.control.joint_fit import JointFit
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


class _Hub:
    """Eight signals that see the arm's X Y Z through F (and a little noise)."""

    def __init__(self, robot, names, F, broken=False):
        self.robot, self.names, self.F, self.broken = robot, names, F, broken
        self.rng = np.random.default_rng(3)

    def since(self, start):
        return np.full(len(self.names), 50)

    def mean_since(self, start):
        if self.broken:
            raise RuntimeError("a driver bug")
        return self.F.T @ self.robot.arm_pose() + self.rng.normal(0, 1e-5, len(self.names))


def _setup(broken=False):
    config = load_config(CONFIG)
    names = list(config.control_signal_names)
    F = np.random.default_rng(1).normal(size=(3, len(names)))
    J = np.linalg.pinv(F)  # Jᵀ F ᵀ = I: Jᵀ Δs is the arm's X Y Z
    robot = _Robot()
    hub = _Hub(robot, names, F, broken)
    fit = JointFit(("X", "Y", "Z"), ("A1", "A2", "A3"), ARM, 1.5 * np.abs(ARM).max(1), np.zeros(3))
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


def test_a_determination_that_breaks_down_leaves_no_joint_model_and_goes_home():
    config, robot, hub, fit, model = _setup(broken=True)
    said: list[str] = []
    record = asyncio.run(determine_play(robot, hub, config, fit, model, said.append))
    assert record == {}
    assert any("joint play not modelled: internal error RuntimeError" in line for line in said)
    assert np.abs(robot.target).max() < 1e-12
