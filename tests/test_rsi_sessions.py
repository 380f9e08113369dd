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
from simulators.rsi_robot import Fault, RobotLinkConfig, SimulatedRsiRobot
from vsd.daemon.jobs import JobFailedError, Watch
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


def _linked_cell(
    job_input: str | None = None,
    transport: str = "udp",
    cycle: float = 0.004,
    physics_config: RobotConfig | None = None,
):
    """The link process and the robot stand-in, linked; ``job_input``: the element the link
    watches for the robot's job request (the daemon's: Tech.C11); ``physics_config``: the
    simulated robot's (default: a plain one at ``cycle``)."""
    stop = DONE | FAILED if transport == "udp" else 0  # a KR C2 program gets no Stop
    endpoint = EndpointConfig(cycle=cycle, session_gap_cycles=100, stop_bits=stop)
    config = LinkConfig(
        transport=transport, port=0, host="127.0.0.1", endpoint=endpoint, job_input=job_input
    )
    robot = RsiRobot(config).start()
    physics = SimulatedRobot(physics_config or RobotConfig(cycle=cycle))
    stand_in = SimulatedRsiRobot(
        RobotLinkConfig(transport=transport, port=robot.port, cycle=cycle), physics
    ).start()
    try:
        _until(lambda: robot.linked, "the robot linking")
        yield robot, stand_in
    finally:
        stand_in.stop()
        robot.close()


@pytest.fixture
def cell():
    yield from _linked_cell()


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


@pytest.fixture
def watched_cell():
    yield from _linked_cell(job_input="Tech.C11")


def test_a_job_whose_program_left_it_never_moves_the_next_session_and_fails(watched_cell):
    # the program's own time-out mid-job (VSD_TIMEOUT: BRAKE, job input 0, RSI_OFF) and its
    # next call (PTP VSD_NOMINAL, RSI_ON) within the job's link_timeout (here 2 s): vsd's
    # job still runs and refreshes its target every look. The new session must get none of
    # it (its robot stands at zero offset, its program has asked for nothing yet), and the
    # job must end, not go on — a 'converged' now would be DONE for the next call's job
    robot, stand_in = watched_cell
    link = RsiRobotLink(robot)
    stand_in.job = 2
    _until(lambda: robot.job() == "correct", "the job request")
    link.starting()
    robot.report(READY | 2, "controlling")
    watch = Watch(robot, timeout=60.0, what="correction", grace=2.0)
    while not np.allclose(stand_in._offset, TARGET, atol=1e-4):
        robot.move_to(TARGET)
        time.sleep(0.01)
        watch.check()
    stand_in.job = 0  # the program left the job
    _until(lambda: robot.job_cleared(), "the job taken back", timeout=5.0)
    stand_in.rsi_off_on(50)
    _until(lambda: robot.resting, "RSI off")
    _until(lambda: robot.linked, "RSI back on")
    _during(0.3, robot.hold)  # the job's looks go on
    assert np.allclose(stand_in._offset, 0.0, atol=1e-9), "the new session got the old job's target"
    with pytest.raises(JobFailedError, match="new RSI session"):
        watch.check()


@pytest.fixture
def tcp_cell():
    """KR C2: the robot connects over TCP (12 ms cycle)."""
    yield from _linked_cell(transport="tcp", cycle=0.012)


def test_a_tcp_reconnect_mid_job_ends_the_job_and_moves_nothing_more(tcp_cell):
    # the connection drops and comes back within the watchdog while a job runs: a new
    # connection is a new RSI session for vsd (zero offset); the job that began in the old
    # one must not drive the new one — before, it drove the robot by its target once more
    robot, stand_in = tcp_cell
    link = RsiRobotLink(robot)
    link.starting()
    watch = Watch(robot, timeout=60.0, what="correction", grace=2.0)
    while not np.allclose(stand_in._offset, TARGET, atol=1e-4):
        robot.move_to(TARGET)
        time.sleep(0.01)
        watch.check()
    _during(0.1, robot.hold)  # standing there: the robot's last increment is zero
    stand_in.config.faults.append(Fault("disconnect", stand_in.cycles + 1, 2))
    sessions = robot.state().session
    _until(lambda: robot.state().session > sessions, "the new connection")
    _during(0.3, robot.hold)  # the job's looks go on
    assert np.allclose(stand_in._offset, TARGET, atol=1e-4), "the job drove the new session"
    with pytest.raises(JobFailedError, match="new RSI session"):
        watch.check()
