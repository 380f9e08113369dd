"""The robot's axis positions (AIPos): what the simulated robot sends (motor-side, by the
joint map its gears' play acts in) and what the link process publishes to the daemon (the
axes of the telegram its RIst is from). The real link process over loopback UDP."""

from __future__ import annotations

import math
import socket
import time
from dataclasses import replace

import numpy as np
import pytest

from drivers.kuka_rsi.endpoint import EndpointConfig
from drivers.kuka_rsi.process import LinkState
from drivers.kuka_rsi.server import LinkConfig
from drivers.kuka_rsi.telegram import TelegramError, parse_robot_telegram
from simulators.physics.play import JointPlay, typical_joint_map
from simulators.physics.robot import AXIS_SCALE, NOMINAL_AXES, RobotConfig, SimulatedRobot
from simulators.rsi_robot import SimulatedRsiRobot
from tests.test_rsi_sessions import _linked_cell
from vsd.daemon.rsi_jobs import RsiRobot

CYCLE = 0.004
DECIMALS = 1e-4  # the telegram's resolution (4 decimals)
ENVELOPE = (2.0, 2.0, 2.0, 0.5, 0.5, 0.5)
RATE = (0.02, 0.02, 0.02, 0.002, 0.002, 0.002)
STEP = np.array([0.4, -0.3, 0.25, 0.06, -0.05, 0.08])  # mm, degrees
# another robot's kinematics than the typical map: a test that used the typical one fails
SKEWED_MAP = typical_joint_map() @ np.diag([1.5, 0.7, 1.2, 2.0, 0.5, 1.1])


def _until(condition, what: str, timeout: float = 30.0) -> None:
    """A condition, not a duration: a busy machine only takes longer."""
    end = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < end, f"{what} did not happen"
        time.sleep(0.01)


def _link_config() -> LinkConfig:
    endpoint = EndpointConfig(cycle=CYCLE, envelope=ENVELOPE, rate=RATE)
    return LinkConfig(port=0, host="127.0.0.1", endpoint=endpoint, realtime_priority=None)


def _telegram(ipoc: int, rist, aipos=None) -> bytes:
    pose = " ".join(f'{n}="{v}"' for n, v in zip("XYZABC", rist, strict=True))
    parts = [f'<Rob TYPE="KUKA"><RIst {pose} />']
    if aipos is not None:
        axes = " ".join(f'A{i}="{v}"' for i, v in enumerate(aipos, start=1))
        parts.append(f"<AIPos {axes} />")
    parts.append(f"<IPOC>{ipoc}</IPOC></Rob>")
    return "".join(parts).encode()


# the telegram parser ------------------------------------------------------------------------


@pytest.mark.parametrize("bad", ["nan", "inf", "-Infinity", "1e400", "9" * 39])
def test_an_aipos_not_finite_or_beyond_range_is_refused_as_such_a_rist_is(bad):
    axes = ["0.0", "-90.0", "90.0", "0.0", bad, "0.0"]
    with pytest.raises(TelegramError, match="AIPos A5"):
        parse_robot_telegram(_telegram(1, [1.0] * 6, axes))
    with pytest.raises(TelegramError, match="RIst B"):
        parse_robot_telegram(_telegram(1, [1.0, 1.0, 1.0, 1.0, bad, 1.0], [0.0] * 6))


# the link process publishes AIPos ------------------------------------------------------------


@pytest.fixture
def link_and_robot_socket():
    robot = RsiRobot(_link_config()).start()
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.bind(("127.0.0.1", 0))
    sender.settimeout(5.0)
    try:
        yield robot, sender
    finally:
        sender.close()
        robot.close()


def _send(robot: RsiRobot, sender: socket.socket, data: bytes, ipoc: int) -> LinkState:
    """One telegram to the link process, its reply taken; the state it published after."""
    before = robot.state().counters["telegrams"]
    sender.sendto(data, ("127.0.0.1", robot.port))
    assert f"<IPOC>{ipoc}</IPOC>".encode() in sender.recv(4096)
    _until(lambda: robot.state().counters["telegrams"] > before, "the state published")
    return robot.state()


def test_the_link_publishes_the_aipos_of_the_telegram_its_pose_is_from(link_and_robot_socket):
    robot, sender = link_and_robot_socket
    rist = [1200.5, -350.25, 900.125, 0.5, -0.25, 0.125]
    axes = [12.3456, -87.6543, 91.0001, -0.0002, 89.9999, 3.25]
    state = _send(robot, sender, _telegram(1000, rist, axes), 1000)
    assert state.aipos == tuple(axes) and state.rist == tuple(rist)
    when, pose, aipos, ipoc = robot.pose_and_axes()
    assert ipoc == 1000 and when == state.last_telegram > 0
    np.testing.assert_array_equal(pose, rist)
    np.testing.assert_array_equal(aipos, axes)

    # the robot's SEND list without AIPos: no axes, never the last telegram's
    later = [1201.0, -350.0, 900.0, 0.0, 0.0, 0.0]
    state = _send(robot, sender, _telegram(1004, later), 1004)
    assert state.rist == tuple(later)
    assert len(state.aipos) == 6 and all(math.isnan(a) for a in state.aipos)
    assert np.isnan(robot.pose_and_axes()[2]).all()


def test_a_telegram_with_a_non_finite_aipos_publishes_neither_its_pose_nor_its_axes(
    link_and_robot_socket,
):
    robot, sender = link_and_robot_socket
    rist, axes = [1200.0, -350.0, 900.0, 0.0, 0.0, 0.0], [0.0, -90.0, 90.0, 0.0, 90.0, 0.0]
    _send(robot, sender, _telegram(1000, rist, axes), 1000)
    bad = [0.0, -90.0, 90.0, "nan", 90.0, 0.0]
    state = _send(robot, sender, _telegram(1004, [1300.0, *rist[1:]], bad), 1004)
    assert state.counters["bad_telegrams"] == 1
    assert (state.ipoc, state.rist, state.aipos) == (1000, tuple(rist), tuple(axes))


class _ChangingLink:
    """A link whose state is a new telegram at every read (a robot moving at 250 Hz seen
    by a slow reader): the pose and the axes of one read belong together, of two do not."""

    alive = True

    def __init__(self):
        self.reads = 0

    def state(self) -> LinkState:
        self.reads += 1
        n = float(self.reads)
        return LinkState(
            ipoc=1000 + self.reads,
            link="linked",
            last_telegram=n,
            counters={},
            realtime=False,
            rist=(n,) * 6,
            rsol=(n,) * 6,
            aipos=(-n,) * 6,
            total=(0.0,) * 6,
            job=math.nan,
        )


def test_pose_and_axes_come_from_one_read_of_the_link_state():
    robot = RsiRobot(_link_config())  # not started: its link is replaced
    changing = _ChangingLink()
    robot.link = changing  # type: ignore[assignment]
    when, pose, aipos, ipoc = robot.pose_and_axes()
    assert changing.reads == 1
    assert ipoc == 1000 + when and np.all(pose == when) and np.all(aipos == -when)


# the simulated robot's AIPos --------------------------------------------------------------


def test_the_axes_are_the_nominal_ones_at_home_and_move_by_the_joint_map():
    robot = SimulatedRobot(RobotConfig(cycle=CYCLE))
    np.testing.assert_array_equal(robot.axis_positions(), NOMINAL_AXES)
    robot.move_to(robot.home + STEP)
    while not robot.at_rest:
        robot.step()
    expected = np.asarray(AXIS_SCALE) * (typical_joint_map() @ STEP)
    np.testing.assert_allclose(robot.axis_positions() - NOMINAL_AXES, expected, atol=1e-9)


def test_a_robot_config_has_one_joint_map():
    play = JointPlay([0.05] * 6, SKEWED_MAP)
    assert np.array_equal(RobotConfig(play=play).kinematics(), SKEWED_MAP)
    assert np.array_equal(RobotConfig().kinematics(), typical_joint_map())
    own = RobotConfig(joint_map=tuple(map(tuple, SKEWED_MAP)))
    assert np.array_equal(own.kinematics(), SKEWED_MAP)
    with pytest.raises(ValueError, match="differs from the play"):
        RobotConfig(play=play, joint_map=tuple(map(tuple, typical_joint_map())))
    with pytest.raises(ValueError, match="6×6 finite"):
        RobotConfig(joint_map=((math.nan,) * 6,) * 6)


@pytest.fixture
def simulated_cell(request):
    """The link process and the robot stand-in, linked; the physics robot as asked."""
    yield from _linked_cell(cycle=CYCLE, physics_config=request.param)


def _moved_by(robot: RsiRobot, stand_in: SimulatedRsiRobot, step: np.ndarray):
    """(RIst, AIPos) before and after the robot was corrected by ``step`` and came to rest,
    each pair from one telegram as the daemon reads it."""
    _, pose0, axes0, _ = robot.pose_and_axes()

    def arrived() -> bool:
        robot.move_to(step)
        _, pose, _, _ = robot.pose_and_axes()
        return np.allclose(pose - pose0, step, atol=DECIMALS) and stand_in.robot.at_rest

    _until(arrived, "the robot reaching the step")
    _, pose1, axes1, _ = robot.pose_and_axes()
    return pose0, axes0, pose1, axes1


def _assert_moved_by_the_joint_map(axes0, axes1, pose0, pose1, joint_map) -> None:
    """AIPos moved by scale·M·ΔRIst, to the telegram's decimals: each angle and each pose
    value is rounded to 4 decimals, before and after."""
    scaled = np.asarray(AXIS_SCALE)[:, None] * joint_map
    expected = scaled @ (pose1 - pose0)
    tolerance = DECIMALS + np.abs(scaled) @ np.full(6, DECIMALS) + 1e-9
    assert np.all(np.abs((axes1 - axes0) - expected) <= tolerance), (axes1 - axes0, expected)


PLAIN = RobotConfig(cycle=CYCLE)
WITH_PLAY = replace(PLAIN, play=JointPlay([0.3, 0.3, 0.3, 0.05, 0.05, 0.05], SKEWED_MAP))


@pytest.mark.parametrize("simulated_cell", [PLAIN], indirect=True)
def test_a_step_of_the_commanded_pose_moves_the_sent_axes_by_the_joint_map(simulated_cell):
    robot, stand_in = simulated_cell
    pose0, axes0, pose1, axes1 = _moved_by(robot, stand_in, STEP)
    np.testing.assert_allclose(axes0, NOMINAL_AXES, atol=DECIMALS / 2)
    _assert_moved_by_the_joint_map(axes0, axes1, pose0, pose1, typical_joint_map())


@pytest.mark.parametrize("simulated_cell", [WITH_PLAY], indirect=True)
def test_a_robot_with_play_sends_the_motor_side_axes_not_the_arm_side(simulated_cell):
    robot, stand_in = simulated_cell
    pose0, axes0, pose1, axes1 = _moved_by(robot, stand_in, STEP)
    _assert_moved_by_the_joint_map(axes0, axes1, pose0, pose1, SKEWED_MAP)
    # the arm lags behind its motors by the play: the axes would show it if sent arm-side
    with stand_in._lock:
        arm = np.asarray(AXIS_SCALE) * (SKEWED_MAP @ (stand_in.robot.true - stand_in.robot.home))
    lag = np.abs(arm - (axes1 - NOMINAL_AXES))
    assert lag.max() > 100 * DECIMALS, "the play did not show: the test proves nothing"
