"""The cell: one robot, one work object, the sensors on the tool, one clock. Every protocol
simulator and the trace generator draws from it, so all sensors see the same motion.

Thread-safe: protocol simulators may call in from several threads; a lock keeps the robot's
cycles and the sensors' noise generators consistent.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from simulators.physics.clock import ManualClock
from simulators.physics.pose import Pose
from simulators.physics.robot import SimulatedRobot
from simulators.physics.sensors import Sensor
from simulators.physics.workobject import WorkObject


@dataclass(frozen=True)
class Sample:
    """One sensor sample as a driver would receive it: tick number, timestamp and data."""

    tick: int
    timestamp: float
    data: object  # DistanceSamples / ProfileSamples / FrameSamples holding one tick


class Cell:
    def __init__(self, robot: SimulatedRobot, work_object: WorkObject, sensors, clock=None):
        self.robot = robot
        self.nominal_work_object = self.work_object = work_object
        self.sensors: dict[str, Sensor] = {}
        for sensor in sensors:
            if sensor.name in self.sensors:
                raise ValueError(f"two sensors are called {sensor.name!r}")
            self.sensors[sensor.name] = sensor
        self.clock = clock or ManualClock(robot.time)
        self.lock = threading.RLock()  # robot stepping and sensor sampling, from any thread
        self._last: dict[str, Sample] = {}

    def sensor(self, name: str) -> Sensor:
        try:
            return self.sensors[name]
        except KeyError:
            raise KeyError(
                f"no sensor {name!r} in the cell; it has {sorted(self.sensors)}"
            ) from None

    # time and motion --------------------------------------------------------------------
    def sync(self) -> float:
        """Run the robot up to the clock's now; returns now."""
        with self.lock:
            now = self.clock.now()
            self.robot.advance_to(now)
            return now

    def run_for(self, seconds: float) -> float:
        """Advance a manual clock and the robot with it (trace generation, tests)."""
        with self.lock:
            self.clock.advance(seconds)
            return self.sync()

    # the production cycle ---------------------------------------------------------------
    def place_work_object(self, offset=(0, 0, 0, 0, 0, 0), **form: float) -> None:
        """A new part: the nominal placement moved by ``offset`` (X Y Z A B C in the base
        frame) with form deviations (face name → shift in mm along its normal)."""
        with self.lock:
            nominal = self.nominal_work_object
            shift = Pose.from_xyzabc(offset)
            # rotate about the object's own origin, along the base frame's axes
            pose = Pose(
                nominal.pose.position + shift.position, shift.rotation * nominal.pose.rotation
            )
            self.work_object = nominal.placed(pose).deformed(**form)

    def wanted_tool_pose(self, nominal_tool) -> np.ndarray:
        """Where the tool belongs on the placed part (X Y Z A B C): where it stood to the
        nominal part, ``nominal_tool``, carried along with the part's displacement."""
        moved = self.work_object.pose @ self.nominal_work_object.pose.inverse()
        return (moved @ Pose.from_xyzabc(nominal_tool)).xyzabc()

    # sensing ----------------------------------------------------------------------------
    def measure(self, name: str, ticks):
        """Samples of chosen ticks of one sensor (all at once: trace generation)."""
        sensor = self.sensor(name)
        with self.lock:
            return sensor.measure(self.robot.true_tool_poses_at, self.work_object, ticks)

    def latest(self, name: str) -> Sample | None:
        """The newest sample a driver could have received by now (None: the sensor has
        stopped, or has not sampled yet). The same tick always gives the same sample."""
        sensor = self.sensor(name)
        with self.lock:
            now = self.sync()
            tick = int(sensor.latest_tick(now))
            if sensor.timestamp(tick) < 0 or not sensor.alive([tick])[0]:
                return None
            cached = self._last.get(name)
            if cached is not None and cached.tick == tick:
                return cached
            data = sensor.measure(self.robot.true_tool_poses_at, self.work_object, [tick])
            sample = Sample(tick, float(sensor.timestamp(tick)), data)
            self._last[name] = sample
            return sample
