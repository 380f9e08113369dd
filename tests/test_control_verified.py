"""A "converged" that is wrong is the worst thing vsd can say. The 0.416 mm cycle of the
simulated cell (Kp 0.7, tolerance 0.01 mm, hold 0.12 s, one cycle in 40, 2.6 s against a
median of 1.0 s) is reproduced here deterministically, on a manual clock: the daemon's loop
stalls just as the next part is placed; the sensor data of the stall arrive afterwards as a
backlog, read over the following 0.4 s and stamped as they are read. Until the backlog is
through, every "fresh" measurement shows the signals of the previous, converged part — Δs =
0 — and the hold time passes on them. The controller must not believe them: a measurement
taken across a stall, or one with more values than the sensors' rate allows, is taken again;
the hold starts over; and "converged" is confirmed by one more clean measurement."""

from __future__ import annotations

import asyncio
from types import SimpleNamespace

import numpy as np
import pytest

import vsd.daemon.control as control
import vsd.daemon.jobs as jobs
from vsd.daemon.control import Controller, ControlModel

F = np.array([[1.0, 0.0, 0.0, 1.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.02]])
S0 = np.array([10.0, 12.0, 8.0, 10.5])
NAMES = ["d1", "d2", "d3", "d4"]
RATE = 500.0  # Hz, every sensor
TOLERANCE = 0.01
OFFSET = np.array([0.416, -0.2, 0.1])  # the new part, off the old one


class Clock:
    def __init__(self, t: float = 0.0):
        self.t = t

    def monotonic(self) -> float:
        return self.t


class Cell:
    """A tool over a part, sensors that see their difference, and (optionally) one stall of
    the daemon's loop at ``stall_at``: ``stall`` seconds without a look, the part placed as
    it ends, and the data produced meanwhile and in the next ``drain`` seconds delivered
    spread over that drain, in order, stamped as delivered."""

    def __init__(self, clock: Clock, stall_at=None, stall=0.5, drain=0.4):
        self.clock, self.stall_at, self.stall, self.drain = clock, stall_at, stall, drain
        self.tool = np.zeros(3)
        self.part = np.zeros(3)  # the previous part: the tool is converged on it
        self.placed = False
        self.samples: list[tuple[float, np.ndarray]] = []  # (stamp, values)
        self._produced = clock.t

    def signals(self) -> np.ndarray:
        return S0 + F.T @ (self.tool - self.part)

    def advance(self, seconds: float) -> None:
        """Time passes; the sensors sample at RATE."""
        start, end = self.clock.t, self.clock.t + seconds
        if self.stall_at is not None and start <= self.stall_at < end:
            self.stall_at, over = None, self.stall_at + self.stall
            self.clock.t = over
            late = np.arange(self._produced + 1 / RATE, over + self.drain + 1e-12, 1 / RATE)
            before = self.signals()
            self.part, self.placed = OFFSET.copy(), True  # placed as the stall ends
            after = self.signals()
            stamps = over + self.drain * np.arange(1, len(late) + 1) / len(late)
            for produced, stamp in zip(late, stamps, strict=True):
                self.samples.append((stamp, before if produced <= over else after))
            self._produced = late[-1]
            return
        self.clock.t = end
        for produced in np.arange(self._produced + 1 / RATE, end + 1e-12, 1 / RATE):
            self.samples.append((produced, self.signals()))
            self._produced = produced


class Robot:
    def __init__(self, cell: Cell):
        self.cell = cell
        self.target = np.zeros(6)

    def move_to(self, target) -> None:
        self.target = np.asarray(target, float).copy()
        self.cell.tool = self.target[:3].copy()  # a robot that stands at once

    def pose(self):
        return self.cell.clock.t, self.target.copy(), 0

    def told_all(self) -> bool:
        return True

    def silent_for(self) -> float:
        return 0.0

    def hold(self) -> None:
        self.cell.advance(jobs.POLL)  # each look of the loop takes one poll of time


class Hub:
    names = NAMES

    def __init__(self, cell: Cell):
        self.cell = cell

    def _after(self, start: float) -> list:
        now = self.cell.clock.t
        return [v for t, v in self.cell.samples if start < t <= now]

    def since(self, start: float) -> np.ndarray:
        return np.full(len(NAMES), len(self._after(start)))

    def mean_since(self, start: float) -> np.ndarray:
        values = self._after(start)
        return np.mean(values, axis=0) if values else np.full(len(NAMES), np.nan)


def _config(gain: float, hold: float) -> SimpleNamespace:
    return SimpleNamespace(
        C=np.eye(len(NAMES)),
        control=SimpleNamespace(
            gain=gain,
            tolerance=dict.fromkeys("XYZ", TOLERANCE),
            hold=hold,
            envelope=dict.fromkeys("XYZ", 3.0),
            form_deviation_limit=1.0,
            timeout=20.0,
            link_timeout=1.0,
        ),
        identification=SimpleNamespace(max_condition=100.0),
        signals={n: SimpleNamespace(sensor=n) for n in NAMES},
        sensors={n: SimpleNamespace(rate=RATE) for n in NAMES},
    )


def _correct(monkeypatch, cell: Cell, gain=0.7, hold=0.12) -> dict:
    monkeypatch.setattr(jobs, "time", cell.clock)
    monkeypatch.setattr(control, "time", cell.clock)
    real_sleep = asyncio.sleep

    async def no_wait(_seconds):  # the manual clock moves in Robot.hold
        await real_sleep(0)

    monkeypatch.setattr(jobs, "asyncio", SimpleNamespace(sleep=no_wait))
    J, noise = np.linalg.pinv(F), np.ones(len(NAMES))
    model = ControlModel(["X", "Y", "Z"], ["X", "Y", "Z"], NAMES, F, J, S0, noise)
    said: list[str] = []
    controller = Controller(Robot(cell), Hub(cell), model, _config(gain, hold), said.append)
    result = asyncio.run(controller.run())
    result["said"] = said
    return result


def _true_error(cell: Cell) -> np.ndarray:
    return cell.tool - cell.part


def test_a_backlog_after_a_stall_does_not_make_a_false_converged(monkeypatch):
    clock = Clock(1.0)
    cell = Cell(clock, stall_at=1.0)  # the stall comes with the job's first look
    result = _correct(monkeypatch, cell)
    assert cell.placed and result["converged"]
    # the true error, not the estimate: within the tolerance on every DOF
    assert np.all(np.abs(_true_error(cell)) <= TOLERANCE), _true_error(cell)
    assert result["verified"]
    assert result["remeasured"] >= 1  # the stalled and backlogged measurements were retaken
    assert any("backlog" in line for line in result["said"]), result["said"]


def test_without_a_stall_control_converges_and_is_verified(monkeypatch):
    clock = Clock(1.0)
    cell = Cell(clock)
    cell.part = OFFSET.copy()
    result = _correct(monkeypatch, cell)
    assert result["converged"] and result["verified"] and result["remeasured"] == 0
    assert result["verify_failed"] == 0
    assert np.all(np.abs(_true_error(cell)) <= TOLERANCE)
    np.testing.assert_allclose(result["estimated_error"], _true_error(cell), atol=1e-9)


@pytest.mark.parametrize("gain", [0.1, 0.2, 0.35, 0.5, 0.7, 1.0])
@pytest.mark.parametrize(("stall", "drain"), [(0.3, 0.2), (0.5, 0.4), (0.8, 0.3)])
def test_the_sweep_never_ends_converged_outside_the_tolerance(monkeypatch, gain, stall, drain):
    """The gains of the sweep that found the 0.416 mm cycle, stalls of several lengths."""
    cell = Cell(Clock(1.0), stall_at=1.0, stall=stall, drain=drain)
    result = _correct(monkeypatch, cell, gain=gain)
    assert result["converged"]
    assert np.all(np.abs(_true_error(cell)) <= TOLERANCE), (_true_error(cell), result["said"])
    assert result["verified"]


@pytest.mark.parametrize("gain", [0.2, 0.7, 1.0])
def test_stop_and_go_is_not_fooled_by_the_backlog_either(monkeypatch, gain):
    """The 3964R job's steps (the robot stands whenever it asks): measured again while a
    backlog comes in, converged confirmed by one more measurement."""
    cell = Cell(Clock(1.0), stall_at=1.0)
    monkeypatch.setattr(jobs, "time", cell.clock)
    monkeypatch.setattr(control, "time", cell.clock)
    J, noise = np.linalg.pinv(F), np.ones(len(NAMES))
    model = ControlModel(["X", "Y", "Z"], ["X", "Y", "Z"], NAMES, F, J, S0, noise)
    robot = Robot(cell)
    controller = Controller(None, Hub(cell), model, _config(gain, 0.12), lambda _: None)

    async def tick():
        robot.hold()  # one poll of time passes

    async def job():
        for _ in range(100):  # the robot's CORR requests
            step = controller.decide(await controller.measure_standing(tick))
            while step.converged:
                verified, s = await controller.confirm_standing(tick)
                if verified is not None:
                    return controller.result(step, 0, 0.0, verified)
                step = controller.decide(s)
            target = robot.target.copy()
            target[:3] += step.correction
            robot.move_to(target)
            robot.hold()
        raise AssertionError("no convergence in 100 requests")

    result = asyncio.run(job())
    assert cell.placed and result["converged"]
    assert np.all(np.abs(_true_error(cell)) <= TOLERANCE), _true_error(cell)
    assert result["verified"] and result["remeasured"] >= 1
