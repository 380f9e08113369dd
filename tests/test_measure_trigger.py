"""A camera with ``trigger: software`` exposes a frame for each synchronous measurement,
after the robot has settled (issue 24): over loopback against the simulated camera, and in
the controller's measurement order on a manual clock."""

from __future__ import annotations

import asyncio
import contextlib
import time

import numpy as np
import pytest

import vsd.daemon.control as control
import vsd.daemon.jobs as jobs
from drivers.gige.camera import GigECamera
from drivers.sensor import DriverError
from simulators.gige_camera import GigECameraSimulator
from tests.test_control_verified import NAMES, S0, Cell, Clock, F, Hub, Robot, _config
from vsd.config import SignalConfig
from vsd.daemon.control import STILL, Controller, ControlModel
from vsd.daemon.signals import SignalHub
from vsd.daemon.triggers import with_frames


def _hole(t: float) -> np.ndarray:
    image = np.full((48, 64), 200, np.uint8)
    yy, xx = np.mgrid[:48, :64]
    image[(xx - 32 - 5 * np.sin(t)) ** 2 + (yy - 24) ** 2 < 100] = 20
    return image


def test_a_measurement_gets_a_frame_triggered_after_it_started():
    """The driver's own timed triggers are 20 s apart here: without the measurement's
    trigger, no frame would come within the measurement."""

    async def scenario():
        sim = GigECameraSimulator(width=64, height=48, rate=200, source=_hole)
        await sim.start()
        camera = GigECamera("cam", "127.0.0.1", port=sim.address[1], rate=0.05, trigger="software")
        hub = SignalHub({"hole": SignalConfig(sensor="cam", evaluation="hole_x")})
        hub.attach(camera)
        task = asyncio.create_task(camera.run())
        try:
            end = time.monotonic() + 30.0  # connected: a trigger gives its frame
            while True:
                try:
                    await camera.trigger()
                    break
                except DriverError:
                    if time.monotonic() > end:
                        raise
                    await asyncio.sleep(0.05)
            before = sim.triggers

            async def measurement():
                start = time.monotonic()
                while hub.since(start)[0] < 1 and time.monotonic() - start < 5.0:
                    await asyncio.sleep(0.01)
                return hub.since(start)[0]

            fresh = await with_frames(hub, measurement())
            return fresh, sim.triggers - before, hub.triggered
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            await sim.close()

    fresh, triggered, cameras = asyncio.run(scenario())
    assert [c.name for c in cameras] == ["cam"]
    assert triggered == 1 and fresh >= 1


def test_a_camera_not_connected_gives_a_driver_error_not_a_crash():
    # a measurement while the camera reconnects: its signals are missing, the job goes on
    camera = GigECamera("cam", "127.0.0.1", port=9, trigger="software")
    with pytest.raises(DriverError, match="not connected"):
        asyncio.run(camera.trigger())


class _MovesRecorded(Robot):
    def __init__(self, cell):
        super().__init__(cell)
        self.moved_at = -np.inf

    def move_to(self, target) -> None:
        super().move_to(target)
        self.moved_at = self.cell.clock.t


class _Camera:
    """Records when each trigger came and how long the robot had stood by then."""

    name = "cam"

    def __init__(self, robot: _MovesRecorded):
        self.robot, self.stood = robot, []

    async def trigger(self):
        self.stood.append(self.robot.cell.clock.t - self.robot.moved_at)


def test_the_controller_triggers_each_measurement_after_the_robot_settled(monkeypatch):
    cell = Cell(Clock(1.0))
    cell.part = np.array([0.3, -0.2, 0.1])
    monkeypatch.setattr(jobs, "time", cell.clock)
    monkeypatch.setattr(control, "time", cell.clock)
    real_sleep = asyncio.sleep

    async def no_wait(_seconds):
        await real_sleep(0)

    monkeypatch.setattr(jobs, "asyncio", type("A", (), {"sleep": staticmethod(no_wait)}))
    robot = _MovesRecorded(cell)
    hub = Hub(cell)
    camera = _Camera(robot)
    hub.triggered = [camera]
    model = ControlModel(
        ["X", "Y", "Z"], ["X", "Y", "Z"], NAMES, F, np.linalg.pinv(F), S0, [1.0] * 4
    )
    controller = Controller(robot, hub, model, _config(0.7, 0.0), lambda _: None)
    result = asyncio.run(controller.run())
    assert result["converged"]
    # one trigger per measurement (the first, one after each step, the verifying one),
    # each after the robot stood for the settling time
    assert len(camera.stood) == 1 + result["steps"] + 1 + result["remeasured"]
    assert min(camera.stood) >= STILL
