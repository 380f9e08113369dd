"""Each job in an RSI session of its own: the exported KRL program ends RSI after vsd's
Stop and starts it again from VSD_NOMINAL for the next job (RSI_OFF, PTP VSD_NOMINAL,
RSI_ON), often sooner than the robot's Timeout. The next job must start from the zero
offset the robot has then, never drive the robot back to the previous job's target.
The real link process against the robot stand-in over loopback UDP."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.kuka_rsi.endpoint import EndpointConfig
from drivers.kuka_rsi.server import LinkConfig
from simulators.physics.robot import RobotConfig, SimulatedRobot
from simulators.rsi_robot import RobotLinkConfig, SimulatedRsiRobot
from vsd.daemon.links.rsi import RsiRobotLink
from vsd.daemon.rsi_jobs import DONE, FAILED, READY, RsiRobot

TARGET = np.array([0.3, 0.0, -0.2, 0.0, 0.0, 0.0])


def _until(condition, what: str, timeout: float = 30.0) -> None:
    """A condition, not a duration: a busy machine only takes longer."""
    end = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < end, f"{what} did not happen"
        time.sleep(0.01)


def _during(seconds: float, look) -> None:
    """``look()`` every 10 ms for ``seconds`` (the daemon's job loop refreshing its target)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        look()
        time.sleep(0.01)


@pytest.fixture
def cell():
    endpoint = EndpointConfig(cycle=0.004, session_gap_cycles=100, stop_bits=DONE | FAILED)
    robot = RsiRobot(LinkConfig(port=0, host="127.0.0.1", endpoint=endpoint)).start()
    physics = SimulatedRobot(RobotConfig(cycle=0.004))
    stand_in = SimulatedRsiRobot(RobotLinkConfig(port=robot.port, cycle=0.004), physics).start()
    try:
        _until(lambda: robot.linked, "the robot linking")
        yield robot, stand_in
    finally:
        stand_in.stop()
        robot.close()


def _first_job(robot: RsiRobot, stand_in: SimulatedRsiRobot) -> None:
    """A job that corrected by TARGET, ended with DONE (vsd's Stop), then cleared."""
    robot.report(READY | 2, "controlling")
    reached = lambda: np.allclose(stand_in._offset, TARGET, atol=1e-4)  # noqa: E731
    while not reached():
        robot.move_to(TARGET)
        time.sleep(0.01)
        assert robot.linked
    robot.report(READY | DONE, "ready")
    _until(lambda: stand_in.movecorr_stops > 0, "the Stop reaching the robot")
    robot.report(READY, "ready")  # the program cleared the job: vsd cleared DONE


def test_after_rsi_off_and_on_between_jobs_the_next_job_starts_from_zero(cell):
    robot, stand_in = cell
    link = RsiRobotLink(robot)
    _first_job(robot, stand_in)
    # the program: RSI_OFF, PTP VSD_NOMINAL, RSI_ON — 0.2 s, half the robot's Timeout
    stand_in.rsi_off_on(50)
    _until(lambda: link.resting, "RSI off seen as such")
    assert not link.status().up and link.status().resting
    _until(lambda: robot.linked, "RSI back on")
    # the next job begins: the daemon's loop refreshes its target every look
    link.starting()
    _during(0.3, robot.hold)
    assert np.allclose(stand_in._offset, 0.0, atol=1e-9), "the robot went to an old target"
    assert np.allclose(robot.target, 0.0)
    assert robot.state().counters["links_lost"] == 0  # RSI off is no lost link


def test_without_a_break_the_next_job_continues_from_the_robots_offset(cell):
    # a program that keeps RSI on between jobs: the robot keeps its offset, so does vsd
    robot, stand_in = cell
    link = RsiRobotLink(robot)
    _first_job(robot, stand_in)
    link.starting()
    _during(0.3, robot.hold)
    assert np.allclose(robot.target, TARGET, atol=1e-6)
    assert np.allclose(stand_in._offset, TARGET, atol=1e-4)
