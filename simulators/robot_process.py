"""The RSI robot stand-in in a process of its own, as a robot controller is a computer of
its own: its interpolation clock runs at real-time priority where permitted and shares no
GIL with the simulated sensors. What the sensors need of the robot — its true poses, past
ones too (a sample delay looks back) — it publishes in shared memory after every cycle:
one writer, a sequence counter that is odd while it writes (readers copy and check).

The simulated hardware starts it with ``RobotProcess(...)`` and syncs its own physics robot
from it (``sync_into``) before the sensors measure; commands (the job request, a status
query, a fresh repeatability error for a new part, a pause) go over the process's stdin as
JSON lines, answers come back on its stdout.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import signal
import subprocess
import sys
import threading
from multiprocessing import resource_tracker
from pathlib import Path

import numpy as np

from drivers.kuka_rsi.shared import SharedArea
from simulators.physics.robot import SimulatedRobot

REPO = Path(__file__).resolve().parents[1]
STATUS = (
    "status", "messages", "late_replies", "late_episodes", "own_missed_cycles", "cycles",
    "broke_off", "movecorr_stops", "telegrams_sent", "realtime", "offset",
)  # fmt: skip


def layout(robot: SimulatedRobot) -> dict[str, int]:
    size = len(robot._times)
    return {"header": 3, "times": size, "true": 6 * size, "commanded": 6 * size}


class _Publisher:
    """The writer's side: the newest history slot after every cycle."""

    def __init__(self, area: SharedArea, robot: SimulatedRobot):
        self.area, self.robot = area, robot
        self.header = area.raw("header")  # sequence, count, time
        self.times, self.true = area.raw("times"), area.raw("true")
        self.commanded = area.raw("commanded")

    def publish(self, slot: int | None = None) -> None:
        r, h = self.robot, self.header
        slots = range(len(r._times)) if slot is None else (slot,)
        h[0] += 1
        for i in slots:
            self.times[i] = r._times[i]
            self.true[6 * i : 6 * i + 6] = r._true_hist[i]
            self.commanded[6 * i : 6 * i + 6] = r._commanded_hist[i]
        h[1], h[2] = r._count, r.time
        h[0] += 1


class PublishingRobot(SimulatedRobot):
    """The physics robot of the robot process: each remembered cycle is published."""

    publisher: _Publisher | None = None

    def _remember(self) -> None:
        super()._remember()
        if self.publisher is not None:
            self.publisher.publish((self._count - 1) % len(self._times))

    def reposition(self) -> None:
        super().reposition()
        if self.publisher is not None:
            self.publisher.publish((self._count - 1) % len(self._times))


def sync_into(robot: SimulatedRobot, area: SharedArea) -> None:
    """Overwrite ``robot``'s state with the published one (a consistent copy)."""
    _apply(robot, _read(area))


def _read(area: SharedArea) -> tuple:
    """A consistent copy of the published history: times, true, commanded, count, time."""
    header = area.raw("header")
    while True:
        before = header[0]
        if before % 2:
            continue
        times = area.raw("times").copy()
        true = area.raw("true").copy()
        commanded = area.raw("commanded").copy()
        count, now = int(header[1]), float(header[2])
        if header[0] == before:
            return times, true, commanded, count, now


def _apply(robot: SimulatedRobot, published: tuple) -> None:
    times, true, commanded, count, now = published
    size = len(times)
    robot._times[:] = times
    robot._true_hist[:] = true.reshape(size, 6)
    robot._commanded_hist[:] = commanded.reshape(size, 6)
    robot._count, robot.time = count, now
    last = (count - 1) % size
    robot.true = robot._true_hist[last].copy()
    robot.commanded = robot._commanded_hist[last].copy()


class RobotProcess:
    """The parent's handle on the stand-in's process, with the attributes the simulated
    hardware reads of an in-process ``SimulatedRsiRobot``."""

    def __init__(
        self, settings, link_config, robot: SimulatedRobot, lock: threading.Lock | None = None
    ):
        """``lock``: the one that guards ``robot`` (held only while its state is copied
        for the child, not while the child starts)."""
        with lock or contextlib.nullcontext():
            self.area = SharedArea(layout(robot))
            _Publisher(self.area, robot).publish()  # the child starts where this robot stands
        self._final: tuple | None = None  # the published state when stopped
        # a sensor thread's sync and the keeper's stop: the area is never read as it closes
        self._area_lock = threading.Lock()
        self.config = link_config
        self._lock = threading.Lock()
        args = {
            "settings": dataclasses.asdict(settings),
            "link": {k: v for k, v in dataclasses.asdict(link_config).items() if k != "faults"},
            "area": self.area.name,
        }
        self._child = subprocess.Popen(
            [sys.executable, "-m", "simulators.robot_process", json.dumps(args)],
            cwd=REPO,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        self._state = self._ask({"status": None})

    def _ask(self, command: dict) -> dict:
        with self._lock:
            if self._child.poll() is not None:
                return self._state | {"broke_off": True}
            self._child.stdin.write(json.dumps(command) + "\n")
            self._child.stdin.flush()
            self._state = json.loads(self._child.stdout.readline())
            return self._state

    def status_now(self) -> dict:
        return self._ask({"status": None})

    def __getattr__(self, name: str):
        if name in STATUS:
            return self.status_now()[name]
        raise AttributeError(name)

    @property
    def job(self) -> float:
        return self.status_now()["job"]

    @job.setter
    def job(self, value: float) -> None:
        self._ask({"job": float(value)})

    @property
    def position(self) -> float:
        return self.status_now()["position"]

    @position.setter
    def position(self, value: float) -> None:
        self._ask({"position": float(value)})

    def reposition(self) -> None:
        self._ask({"reposition": None})

    def pause(self, cycles: int) -> None:
        self._ask({"pause": int(cycles)})

    def rsi_off_on(self, cycles: int) -> None:
        self._ask({"rsi_off_on": int(cycles)})

    def sync_into(self, robot: SimulatedRobot) -> None:
        # once stopped, where it left the robot: a restarted stand-in continues from there
        with self._area_lock:
            published = self._final if self._final is not None else _read(self.area)
        _apply(robot, published)

    def stop(self) -> None:
        if self._final is not None:  # stopped before
            return
        if self._child.poll() is None:
            self._child.stdin.close()
            try:
                self._child.wait(5)
            except subprocess.TimeoutExpired:
                self._child.kill()
                self._child.wait(5)
        self._child.stdout.close()
        with self._area_lock:
            if self._final is None:  # not a second stop at the same time
                self._final = _read(self.area)
                self.area.close()


# the child ---------------------------------------------------------------------------
def _main(raw: str) -> None:
    from simulators.cell_hardware import HardwareSettings, robot_config
    from simulators.rsi_robot import Fault, RobotLinkConfig, SimulatedRsiRobot

    # Ctrl-C reaches the whole process group; the simulated hardware ends this process
    # itself (its stdin closes), as it does its other parts
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    args = json.loads(raw)
    settings = HardwareSettings(**args["settings"])
    link = {k: tuple(v) if isinstance(v, list) else v for k, v in args["link"].items()}
    robot = PublishingRobot(robot_config(settings))
    area = SharedArea(layout(robot), args["area"])
    # the parent owns the memory: this process's resource tracker must not remove it
    resource_tracker.unregister(area._shm._name, "shared_memory")
    sync_into(robot, area)  # where the parent's robot stands (at rest)
    robot.target, robot.velocity = robot.commanded.copy(), np.zeros(6)
    robot.publisher = _Publisher(area, robot)
    robot.publisher.publish()
    stand_in = SimulatedRsiRobot(RobotLinkConfig(**link), robot)
    lock = threading.Lock()  # the commands touch the robot between two cycles only
    stand_in._lock = lock
    cycle = threading.Thread(target=stand_in.run, name="rsi-robot", daemon=True)
    cycle.start()
    try:
        for line in sys.stdin:
            command = json.loads(line)
            with lock:
                if "job" in command:
                    stand_in.job = command["job"]
                if "position" in command:
                    stand_in.position = command["position"]
                if "reposition" in command:
                    robot.reposition()
                if "rsi_off_on" in command:
                    stand_in.rsi_off_on(command["rsi_off_on"])
                if "pause" in command:
                    stand_in.config.faults.append(
                        Fault("pause", stand_in.cycles + 1, command["pause"])
                    )
            state = {name: getattr(stand_in, name) for name in STATUS}
            state["messages"] = list(state["messages"][-5:])
            state["job"] = stand_in.job
            state["position"] = stand_in.position
            print(json.dumps(state), flush=True)
    finally:
        stand_in.stop()


if __name__ == "__main__":
    _main(sys.argv[1])
