"""The RSI link end to end over loopback: the real-time process against our robot simulator
(UDP and TCP), fault injection, refusals, and the independent rsipi robot emulator."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from drivers.kuka_rsi.endpoint import EndpointConfig
from drivers.kuka_rsi.process import LinkError, RsiLink
from drivers.kuka_rsi.server import LinkConfig
from simulators.physics.robot import RobotConfig, SimulatedRobot
from simulators.rsi_robot import Fault, RobotLinkConfig, SimulatedRsiRobot
from tests.realtime import REPO, FloorBeside
from tests.rsipi_peer import needs_rsipi, start_emulator, stop_emulator

ENVELOPE = (2.0, 2.0, 2.0, 0.2, 0.2, 0.2)
RATE = (0.02, 0.02, 0.02, 0.002, 0.002, 0.002)
TARGET = np.array([1.2, -0.4, 0.6, 0.0, 0.05, 0.0])


def _link(transport="udp", mode="relative", **endpoint) -> RsiLink:
    config = EndpointConfig(cycle=0.004, mode=mode, envelope=ENVELOPE, rate=RATE, **endpoint)
    return RsiLink(LinkConfig(transport=transport, port=0, endpoint=config)).start()


def _robot(link, transport="udp", mode="relative", **kw) -> SimulatedRsiRobot:
    physics = SimulatedRobot(RobotConfig(cycle=0.004))
    config = RobotLinkConfig(port=link.port, transport=transport, mode=mode, **kw)
    return SimulatedRsiRobot(config, physics)


def _hold(link, target, until, timeout: float = 30.0) -> None:
    """The daemon's control loop: a fresh target every 10 ms, ``until`` a condition holds (a
    condition, not a duration: a busy machine only takes longer)."""
    end = time.monotonic() + timeout
    while not until():
        assert time.monotonic() < end, f"{until.__doc__ or until} did not happen"
        link.set_target(target)
        time.sleep(0.01)


def _until(condition, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < end, f"{condition.__doc__ or condition} did not happen"
        time.sleep(0.01)


def _cycles(robot, count: int):
    """``count`` cycles of the robot's clock from now (the ones it skipped while stalled
    count: its clock did not stop)."""
    start = robot.cycles + robot.skipped_cycles
    return lambda: robot.cycles + robot.skipped_cycles >= start + count


@pytest.mark.realtime
@pytest.mark.parametrize("transport", ["udp", "tcp"])
def test_a_ramp_ends_at_the_same_pose_in_relative_and_absolute_mode(transport):
    finals = {}
    for mode in ("relative", "absolute"):
        with (
            FloorBeside(transport, cycle=0.004) as meter,
            _link(transport, mode) as link,
            _robot(link, transport, mode) as robot,
        ):

            def arrived():
                """the robot at the target"""
                offset = robot.robot.reported_pose() - robot.rsi_on_pose
                return np.allclose(offset, TARGET, atol=1e-3)

            _hold(link, TARGET, arrived)  # 1.2 mm at 0.02 mm per cycle: 60 cycles or more
            link.stop_motion()
            _until(_cycles(robot, 25))
            assert link.state().link == "linked"
            robot.stop()  # from here every telegram it sent is in the link's counters

            def counted():
                """every telegram counted by the link"""
                return link.state().counters["telegrams"] == robot.telegrams_sent

            _until(counted)
            state = link.state()
            finals[mode] = robot.robot.reported_pose() - robot.rsi_on_pose
            assert state.counters["bad_telegrams"] == 0
            np.testing.assert_allclose(state.total, TARGET, atol=1e-9)
            assert state.rist[0] == pytest.approx(robot.robot.reported_pose()[0], abs=0.05)
            # every telegram answered, every answer's latency recorded
            assert state.counters["replies"] == robot.telegrams_sent > 60
            assert len(link.latencies()) == robot.telegrams_sent
            late_episodes = robot.late_episodes - (robot.unanswered_at_start > 0)
        # late replies once serving: no more than a minimal echo had beside it meanwhile
        floor = meter.floor
        assert late_episodes <= floor.late_episode_bar(robot.telegrams_sent), floor
    np.testing.assert_allclose(finals["relative"], TARGET, atol=1e-3)
    np.testing.assert_allclose(finals["absolute"], finals["relative"], atol=1e-3)


def test_faults_keep_the_endpoint_alive_and_the_robot_still():
    faults = [Fault("garbage", 80, 20), Fault("pause", 140, 15), Fault("ipoc_jump", 200, 1)]
    with _link() as link, _robot(link, faults=faults) as robot:
        _hold(link, TARGET, lambda: robot.cycles > 260)  # past the last fault
        state = link.state()
        assert link.alive and not robot.broke_off
        assert state.link == "linked"
        counters = state.counters
        assert counters["bad_telegrams"] >= 15  # the garbage burst
        # the pause, seen by the watchdog (a loaded machine may stall the stand-in, too)
        assert counters["links_lost"] >= 1
        # IPOC gaps: the pause's cycles and those the stand-in skipped while stalled, no more;
        # jumps: ours, and one per stall of the stand-in (it then sends at once, IPOC ahead)
        assert 1 <= counters["ipoc_jumps"] <= 1 + robot.stalls, robot.stalls
        assert counters["missed_cycles"] <= faults[1].cycles + robot.skipped_cycles
        # the target had been reached before the faults: nothing moved the robot further
        offset = robot.robot.reported_pose() - robot.rsi_on_pose
        np.testing.assert_allclose(offset, TARGET, atol=1e-3)
        assert np.all(np.abs(state.total) <= np.array(ENVELOPE) + 1e-9)


def test_a_silent_controller_sends_zero_increments():
    with _link(stale_after=0.05) as link, _robot(link) as robot:
        started = time.monotonic()
        _hold(link, TARGET, lambda: time.monotonic() > started + 0.1)
        # the control loop hangs: its targets go stale after 0.05 s (on the link's clock,
        # which the robot's follows), and the robot has come to rest well within 0.5 s
        _until(_cycles(robot, 125))
        moved = robot.robot.reported_pose() - robot.rsi_on_pose
        _until(_cycles(robot, 50))
        still = robot.robot.reported_pose() - robot.rsi_on_pose
        np.testing.assert_allclose(still, moved, atol=1e-12)
        assert moved[0] < TARGET[0] - 0.02  # X stopped short of its target, and stays


def test_tcp_refuses_a_second_robot_and_takes_the_first_back_after_a_disconnect():
    with _link("tcp") as link, _robot(link, "tcp", faults=[Fault("disconnect", 60, 10)]) as robot:
        _until(lambda: link.state().link == "linked")  # the robot holds the connection
        intruder = socket.create_connection(("127.0.0.1", link.port), timeout=1)
        intruder.settimeout(1)
        assert intruder.recv(10) == b""  # closed on us
        intruder.close()
        _hold(link, TARGET, lambda: robot.cycles > 100)  # past the disconnect
        _until(lambda: link.state().link == "linked")
        state = link.state()
        assert state.counters["refused_connections"] == 1
        assert state.link == "linked" and not robot.broke_off
        assert state.counters["links_lost"] >= 1


def test_udp_answers_only_the_configured_robot():
    with _link() as link, _robot(link, source_address="127.0.0.2", timeout=30) as robot:
        _until(lambda: robot.broke_off)  # 30 cycles without a reply: RSI broke off
        robot.stop()

        def counted():
            """every telegram counted as foreign"""
            return link.state().counters["foreign_datagrams"] == robot.telegrams_sent

        _until(counted)
        assert robot.telegrams_sent == 30
        assert link.state().counters["replies"] == 0 and robot.replies_applied == 0


def test_a_port_in_use_is_a_clear_error():
    with _link() as link:
        taken = RsiLink(LinkConfig(port=link.port))
        with pytest.raises(LinkError, match=f"cannot bind udp 0.0.0.0:{link.port}"):
            taken.start()


RSIPI_CONFIG = """<ROOT><CONFIG><IP_NUMBER>127.0.0.1</IP_NUMBER><PORT>{port}</PORT>
<SENTYPE>ImFree</SENTYPE><ONLYSEND>FALSE</ONLYSEND></CONFIG>
<SEND><ELEMENTS><ELEMENT TAG="DEF_RIst" TYPE="DOUBLE" INDX="INTERNAL" />
<ELEMENT TAG="DEF_RSol" TYPE="DOUBLE" INDX="INTERNAL" />
<ELEMENT TAG="DEF_Delay" TYPE="LONG" INDX="INTERNAL" />
<ELEMENT TAG="DiL" TYPE="LONG" INDX="1" /></ELEMENTS></SEND>
<RECEIVE><ELEMENTS><ELEMENT TAG="DEF_EStr" TYPE="STRING" INDX="INTERNAL" />
<ELEMENT TAG="RKorr.X" TYPE="DOUBLE" INDX="1" HOLDON="1" />
<ELEMENT TAG="RKorr.Y" TYPE="DOUBLE" INDX="2" HOLDON="1" />
<ELEMENT TAG="RKorr.Z" TYPE="DOUBLE" INDX="3" HOLDON="1" />
<ELEMENT TAG="RKorr.A" TYPE="DOUBLE" INDX="4" HOLDON="1" />
<ELEMENT TAG="RKorr.B" TYPE="DOUBLE" INDX="5" HOLDON="1" />
<ELEMENT TAG="RKorr.C" TYPE="DOUBLE" INDX="6" HOLDON="1" /></ELEMENTS></RECEIVE></ROOT>
"""


def _faulty_packets(output: str) -> int:
    lines = [line for line in output.splitlines() if line.startswith("Faulty packets")]
    assert lines, output
    return int(lines[0].split()[2])


def _emulator_against_echo(tmp_path, seconds: float) -> int:
    """The emulator's faulty packets against a minimal echo (tests/realtime.py) for as long
    as it ran against the link: what the machine costs it right now."""
    echo = subprocess.Popen(
        [sys.executable, "-m", "tests.realtime", "echo", "udp"],
        cwd=REPO,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        config = tmp_path / "echo" / "RSI_EthernetConfig.xml"
        config.parent.mkdir()
        config.write_text(RSIPI_CONFIG.format(port=int(echo.stdout.readline())))
        emulator = start_emulator(config, config.parent)
        try:
            time.sleep(seconds)  # a duration to match, not a figure to judge
        finally:
            output = stop_emulator(emulator)
    finally:
        echo.stdin.close()
        echo.wait(10)
        echo.stdout.close()
    return _faulty_packets(output)


@pytest.mark.realtime
@needs_rsipi
def test_the_rsipi_robot_emulator_runs_against_our_endpoint(tmp_path):
    with _link() as link:
        config = tmp_path / "RSI_EthernetConfig.xml"
        config.write_text(RSIPI_CONFIG.format(port=link.port))
        started = time.monotonic()
        emulator = start_emulator(config, tmp_path)
        try:
            deadline = time.monotonic() + 60
            while link.state().counters["telegrams"] < 400 and time.monotonic() < deadline:
                assert emulator.poll() is None, emulator.stdout.read()
                link.set_target([0.3, 0, 0, 0, 0, 0])
                time.sleep(0.02)
        finally:
            output = stop_emulator(emulator)
        took = time.monotonic() - started
        state = link.state()
        assert state.counters["telegrams"] >= 400, output
        assert "BROKE OFF" not in output, output
        assert state.counters["bad_telegrams"] == 0 and state.counters["foreign_datagrams"] == 0
        # the emulator applied our increments: its RIst (which starts at 0) moved by them
        assert state.total[0] == pytest.approx(0.3)
        # (relative mode: an increment whose reply came late is one the emulator never
        # applied, so RIst may lag by one 0.02 mm step per faulty packet)
        faulty = _faulty_packets(output)
        assert state.rist[0] == pytest.approx(0.3, abs=0.02 * faulty + 1e-3)
    # late replies happen on a loaded machine (the emulator is not real-time): no more
    # than against a minimal echo under the same conditions
    floor = _emulator_against_echo(tmp_path, took)
    assert faulty <= 3 * (floor + 1), (output, floor)


@pytest.mark.parametrize("transport", ["udp", "tcp"])
def test_the_link_process_wakes_the_daemon_when_the_job_input_changes(transport):
    """A byte on the wake-up pipe each time the robot's job or position input changes, none
    while they stay: the daemon takes a job request as it comes instead of polling for it
    (issue 23); the published request is already the new one when the byte comes."""
    import multiprocessing
    import os
    import select

    woken, wake = multiprocessing.Pipe(duplex=False)
    os.set_blocking(woken.fileno(), False)

    def wakeups(wait: float) -> int:
        """The bytes that came within ``wait`` seconds of the first (0: none came)."""
        if not select.select([woken.fileno()], [], [], wait)[0]:
            return 0
        time.sleep(0.05)  # a second byte would have come by now
        return len(os.read(woken.fileno(), 4096))

    endpoint = EndpointConfig(cycle=0.004, mode="relative", envelope=ENVELOPE, rate=RATE)
    config = LinkConfig(
        transport=transport,
        port=0,
        endpoint=endpoint,
        job_input="Tech.C11",
        position_input="Tech.C12",
    )
    try:
        with RsiLink(config, wake).start() as link, _robot(link, transport) as robot:
            _until(lambda: link.state().link == "linked")
            wakeups(1.0)  # the first telegram's 0 (none sent before it)
            assert wakeups(0.2) == 0  # the same input in every telegram: no wake-up
            robot.position, robot.job = 3.0, 2.0  # correct, at position 3
            assert wakeups(5.0) >= 1
            assert link.job_request() == (2.0, 3.0)
            assert wakeups(0.2) == 0
            robot.job = 0.0
            assert wakeups(5.0) == 1 and link.job_request() == (0.0, 3.0)
    finally:
        woken.close()
        wake.close()
