"""The RSI stand-in in a process of its own: the robot's pose history crosses to the
sensors' process through shared memory, whole and consistent; commands reach it."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest
import serial

from drivers.kuka_rsi.endpoint import EndpointConfig
from drivers.kuka_rsi.process import RsiLink
from drivers.kuka_rsi.server import LinkConfig
from drivers.kuka_rsi.shared import SharedArea
from drivers.optoncdt.protocol import ild1402_command
from simulators import robot_process
from simulators.cell_hardware import HardwareSettings, SimulatedHardware, robot_config
from simulators.physics.robot import SimulatedRobot
from simulators.robot_process import PublishingRobot, RobotProcess, _Publisher, layout, sync_into
from simulators.rsi_robot import RobotLinkConfig


def test_a_mirror_synced_from_shared_memory_is_the_robot():
    settings = HardwareSettings(seed=4)
    robot = PublishingRobot(robot_config(settings))
    area = SharedArea(layout(robot))
    try:
        robot.publisher = _Publisher(area, robot)
        robot.publisher.publish()
        robot.move_to(robot.home + [0.5, -0.2, 0.1, 0, 0, 0], 2.0)
        for _ in range(200):
            robot.step()
        robot.reposition()
        mirror = SimulatedRobot(robot_config(settings))
        sync_into(mirror, area)
        assert mirror.time == robot.time
        np.testing.assert_array_equal(mirror.true, robot.true)
        np.testing.assert_array_equal(mirror.reported_pose(), robot.reported_pose())
        times = robot.time - np.array([0.0, 0.1, 0.333])  # a delayed sensor looks back
        np.testing.assert_array_equal(mirror.true_poses_at(times), robot.true_poses_at(times))
    finally:
        area.close()


def test_the_robot_process_follows_the_link_and_takes_commands():
    endpoint = EndpointConfig(cycle=0.004, mode="relative", envelope=(2.0,) * 6, rate=(0.02,) * 6)
    settings = HardwareSettings(seed=2)
    mirror = SimulatedRobot(robot_config(settings))
    start = mirror.reported_pose()
    with RsiLink(LinkConfig(port=0, endpoint=endpoint)).start() as link:
        robot = RobotProcess(settings, RobotLinkConfig(port=link.port), mirror)
        try:
            robot.job = 2.0
            target = np.array([0.3, 0, 0, 0, 0, 0])
            end = time.monotonic() + 30
            while True:  # a condition, not a duration
                link.set_target(target)
                robot.sync_into(mirror)
                if np.allclose(mirror.reported_pose() - start, target, atol=1e-6):
                    break
                assert time.monotonic() < end, mirror.reported_pose() - start
                time.sleep(0.01)
            assert robot.job == 2.0
            assert robot.telegrams_sent > 15 and not robot.broke_off
        finally:
            robot.stop()


def test_a_stopped_robot_process_still_tells_where_it_left_the_robot():
    """The simulated hardware restarts a broken-off stand-in from where the last one left
    the robot: that one's shared memory is gone by then (it raised, and no robot came)."""
    endpoint = EndpointConfig(cycle=0.004, mode="relative", envelope=(2.0,) * 6, rate=(0.02,) * 6)
    settings = HardwareSettings(seed=3)
    mirror = SimulatedRobot(robot_config(settings))
    with RsiLink(LinkConfig(port=0, endpoint=endpoint)).start() as link:
        robot = RobotProcess(settings, RobotLinkConfig(port=link.port), mirror)
        try:
            end = time.monotonic() + 30
            while robot.telegrams_sent < 20:  # a condition, not a duration
                assert time.monotonic() < end
                time.sleep(0.01)
        finally:
            robot.stop()
    robot.stop()  # again: nothing left to do
    robot.sync_into(mirror)
    assert mirror.time >= 20 * 0.004  # the stand-in's clock ran, and its last state stays
    again = RobotProcess(settings, RobotLinkConfig(port=link.port), mirror)
    again.stop()


def test_a_sync_while_the_robot_process_stops_reads_a_whole_state(monkeypatch):
    """The hardware's keeper stops a broken-off stand-in while a sensor thread syncs from
    it: the sync read the shared memory as stop() closed it (KeyError 'commanded'), which
    ended the simulated Gocator's stream for good (make bench's idle rounds: 0 profiles/s)."""
    endpoint = EndpointConfig(cycle=0.004, mode="relative", envelope=(2.0,) * 6, rate=(0.02,) * 6)
    settings = HardwareSettings(seed=5)
    mirror = SimulatedRobot(robot_config(settings))
    real_read = robot_process._read
    stopping: list[threading.Thread] = []

    def read_while_it_stops(area):
        if not stopping:  # the sync's read: the keeper's stop() runs meanwhile
            stopping.append(threading.Thread(target=robot.stop))
            stopping[0].start()
            stopping[0].join(3.0)  # a stop that could close the area has done so by then
        return real_read(area)

    with RsiLink(LinkConfig(port=0, endpoint=endpoint)).start() as link:
        robot = RobotProcess(settings, RobotLinkConfig(port=link.port), mirror)
        try:
            monkeypatch.setattr(robot_process, "_read", read_while_it_stops)
            robot.sync_into(mirror)
            stopping[0].join(10)
            assert not stopping[0].is_alive()
        finally:
            robot.stop()
    robot.sync_into(mirror)  # and after the stop: where it left the robot


def test_the_link_process_outlives_stop_signals_until_the_daemon_ends_it():
    """systemd's stop sends SIGTERM to every process of the service and a terminal's Ctrl-C
    reaches the whole group: the link process stays (answering the robot) until the daemon,
    which got the same signal, ends it — a stop never looks like a link process death."""
    config = LinkConfig(port=0, host="127.0.0.1", endpoint=EndpointConfig(cycle=0.004))
    link = RsiLink(config).start()
    try:
        process = link._process
        assert process is not None
        for signum in (signal.SIGTERM, signal.SIGINT):
            os.kill(process.pid, signum)
        time.sleep(0.3)
        assert link.alive and process.exitcode is None
    finally:
        link.close()
    assert process.exitcode == 0  # it ended on the daemon's shutdown command, not by a kill


@pytest.mark.realtime
def test_the_sensors_keep_sending_while_the_robot_process_starts():
    """Starting the robot's process (an interpreter: half a second or more) held the cell's
    lock, which every simulated sensor takes to sample the robot: all of them fell silent at
    once, and each ``vsd simulate`` began with six "sensor not streaming" warnings. Judged
    against the start's own duration, measured in the same test: a laser's longest silence
    meanwhile stays well below it."""
    with SimulatedHardware(HardwareSettings(seed=3)) as hardware:
        laser = serial.serial_for_url(hardware.ports["lasers"]["dx"], timeout=0.01)
        arrivals: list[float] = []
        stop = threading.Event()

        def listen() -> None:
            while not stop.is_set():
                if laser.read(4096):
                    arrivals.append(time.monotonic())

        reader = threading.Thread(target=listen)
        try:
            laser.write(ild1402_command("SET_OUTPUT_CHANNEL", 1))  # RS422: values stream
            reader.start()
            deadline = time.monotonic() + 30
            while len(arrivals) < 20:  # a condition, not a duration
                assert time.monotonic() < deadline, "the laser does not stream"
                time.sleep(0.01)
            began = time.monotonic()
            hardware.call("start_rsi", "udp", 9, "relative")  # nobody listens: no matter
            ended = time.monotonic()
            time.sleep(0.1)  # the values of the start's last moments arrive
        finally:
            stop.set()
            if reader.is_alive():
                reader.join(5)
            laser.close()
    during = np.array([t for t in arrivals if began <= t])
    gaps = np.diff(np.r_[began, during[during <= ended + 0.1]])
    assert gaps.max() < 0.5 * (ended - began), (gaps.max(), ended - began)
