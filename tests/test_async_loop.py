"""The async loop (issue 20) on a manual clock: a rate-limited robot, sensors with the
noise the simulated cell's samples have (σ 0.5 µm of estimated error against a 10 µm
tolerance), one slow signal that sets the pace (10 Hz) and the thesis' stop criterion
(0.01 mm held 0.12 s). Before the stand band, every decision — inside the tolerance too —
moved the robot by a step of a few tenths of a µm, so the next sample was never standing
and the hold restarted until the job timed out."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field, replace
from types import SimpleNamespace

import numpy as np
import pytest

import vsd.daemon.async_control as async_control
import vsd.daemon.control as control
import vsd.daemon.jobs as jobs
from drivers.sensor import Sample
from tests.test_control_verified import NAMES, S0, Clock, F
from vsd.config import SignalConfig
from vsd.control.play_step import ArmTracker
from vsd.daemon.control import Controller, ControlModel
from vsd.daemon.signals import SignalHub

RATES = {"d1": 100.0, "d2": 100.0, "d3": 10.0, "d4": 100.0}  # d3 sets the pace
SPEED = 5.0  # mm/s: the rate limit (0.02 mm per 4 ms cycle)
TOLERANCE = 0.01


@dataclass(frozen=True)
class Signals:
    """The cell's signals: names, F (DOFs × signals), nominal values, rates."""

    names: list[str]
    F: np.ndarray
    s0: np.ndarray
    rates: dict[str, float]
    latency: dict[str, float] = field(default_factory=dict)  # s from a value to its arrival


@dataclass(frozen=True)
class Play:
    """The gears' play: per joint q = joint_map·tool a play operator of ±half_width; the
    reported pose is the motors', the sensors see the arm."""

    joint_map: np.ndarray
    half_width: np.ndarray


SIGNALS = Signals(NAMES, F, S0, RATES)  # the slow d3 alone sees Y


class Cell:
    def __init__(
        self,
        clock: Clock,
        part: np.ndarray,
        noise: float,
        seed: int = 1,
        signals: Signals = SIGNALS,
        play: Play | None = None,
        tool: np.ndarray | None = None,
    ):
        self.clock, self.part, self.noise = clock, np.asarray(part, float), noise
        self.signals = signals
        self.tool = np.zeros(3) if tool is None else np.asarray(tool, float)  # the motors
        self.play = play
        self.arm = None if play is None else play.joint_map @ self.tool  # arm joints
        self.rng = np.random.default_rng(seed)
        names = signals.names
        self.hub = SignalHub({n: SignalConfig(sensor=n, evaluation="distance") for n in names})
        self.next = dict.fromkeys(names, clock.t)
        self.on_the_way: list[Sample] = []  # values taken, not yet delivered (latency)
        self.moved_at = clock.t  # the last look at which the robot moved
        self.path: list[tuple[float, np.ndarray]] = []  # (time, tool) after every look

    def advance(self, target: np.ndarray) -> None:
        """One look of the loop: 4 ms pass, the robot moves toward its target at the rate
        limit, the sensors sample what they see."""
        self.clock.t += jobs.POLL
        step = np.clip(target - self.tool, -SPEED * jobs.POLL, SPEED * jobs.POLL)
        self.tool = self.tool + step
        self._follow()
        if np.any(step != 0):
            self.moved_at = self.clock.t
        self.path.append((self.clock.t, self.tool.copy()))
        signals = self.signals
        seen = signals.s0 + signals.F.T @ (self.seen_pose - self.part)
        for k, name in enumerate(signals.names):
            while self.next[name] <= self.clock.t:
                value = seen[k] + self.noise * self.rng.standard_normal()
                self.on_the_way.append(Sample(name, self.next[name], value))
                self.next[name] += 1 / signals.rates[name]
        late = signals.latency
        due = [v for v in self.on_the_way if v.received + late.get(v.sensor, 0.0) <= self.clock.t]
        self.on_the_way = [v for v in self.on_the_way if v not in due]
        for value in due:
            self.hub.on_sample(value)

    @property
    def seen_pose(self) -> np.ndarray:
        """Where the sensors see the tool: the arm behind the motors' play."""
        return self.tool if self.arm is None else np.linalg.solve(self.play.joint_map, self.arm)

    def _follow(self) -> None:
        if self.play is not None:
            q, h = self.play.joint_map @ self.tool, self.play.half_width
            self.arm = np.clip(self.arm, q - h, q + h)


class Robot:
    """``home``: the pose the robot reports at zero correction (RIst = home + correction)."""

    def __init__(self, cell: Cell, home: np.ndarray | None = None, every: int = 1):
        self.cell = cell
        self.home = np.zeros(6) if home is None else np.asarray(home, float)
        self.every = every  # the loop sees one telegram in ``every`` (a loaded machine)
        self._seen = (cell.clock.t, cell.tool.copy())
        self.target = np.zeros(6)
        self.moves: list[tuple[float, np.ndarray, np.ndarray]] = []  # (time, target, tool)

    def move_to(self, target) -> None:
        self.target = np.asarray(target, float).copy()
        self.moves.append((self.cell.clock.t, self.target[:3].copy(), self.cell.tool.copy()))

    def pose(self):
        looks = round((self.cell.clock.t - 1.0) / jobs.POLL)
        if looks % self.every == 0:
            self._seen = (self.cell.clock.t, self.cell.tool.copy())
        t, tool = self._seen
        return t, self.home + np.r_[tool, np.zeros(3)], 0

    def told_all(self) -> bool:
        return True

    def silent_for(self) -> float:
        return 0.0

    def hold(self) -> None:
        self.cell.advance(self.target[:3])


def _config(
    timeout: float, signals: Signals = SIGNALS, envelope: float = 3.0, mode: str = "async"
) -> SimpleNamespace:
    names, rates = signals.names, signals.rates
    return SimpleNamespace(
        C=np.eye(len(names)),
        control=SimpleNamespace(
            mode=mode,
            gain=0.7,
            tolerance=dict.fromkeys("XYZ", TOLERANCE),
            hold=0.12,
            envelope=dict.fromkeys("XYZ", envelope),
            # the rate limit per RSI cycle, all six DOFs (ControlConfig.limits)
            limits=lambda key: (SPEED * jobs.POLL,) * 6,
            form_deviation_limit=1.0,
            timeout=timeout,
            link_timeout=1.0,
        ),
        identification=SimpleNamespace(max_condition=100.0),
        signals={n: SimpleNamespace(sensor=n) for n in names},
        sensors={n: SimpleNamespace(rate=rates[n]) for n in names},
    )


def _correct(
    monkeypatch,
    part,
    noise: float,
    timeout: float = 5.0,
    signals: Signals = SIGNALS,
    play: Play | None = None,
    arm: ArmTracker | None = None,
    tool: np.ndarray | None = None,
    envelope: float = 3.0,
    mode: str = "async",
    home: np.ndarray | None = None,
    every: int = 1,
):
    """A correction job on the manual-clock cell; ``play``: the gears' (with ``arm``, the
    controller's tracker of the arm behind them, or none); ``tool``: where the motors
    were before the job (they go to zero first, as the program's PTP to VSD_NOMINAL)."""
    clock = Clock(1.0)
    cell = Cell(clock, part, noise, signals=signals, play=play, tool=tool)
    _correct.cell = cell  # type: ignore[attr-defined]
    for module in (jobs, control, async_control):
        monkeypatch.setattr(module, "time", clock)
    real_sleep = asyncio.sleep

    async def no_wait(_seconds):  # the manual clock moves in Robot.hold
        await real_sleep(0)

    monkeypatch.setattr(jobs, "asyncio", SimpleNamespace(sleep=no_wait))
    for _ in range(50):  # the sensors have a history before the job
        cell.advance(np.zeros(3))
    names, F_cell = signals.names, signals.F
    J, weights = np.linalg.pinv(F_cell), np.ones(len(names))
    model = ControlModel(["X", "Y", "Z"], ["X", "Y", "Z"], names, F_cell, J, signals.s0, weights)
    robot = Robot(cell, home, every)
    _correct.robot = robot  # type: ignore[attr-defined]
    config = _config(timeout, signals, envelope, mode)
    controller = Controller(robot, cell.hub, model, config, lambda *_: None, arm=arm)
    result = asyncio.run(controller.run())
    _correct.after_stop = clock.t - cell.moved_at  # type: ignore[attr-defined]
    return result, cell.seen_pose - cell.part


@pytest.mark.parametrize("part", [[0.3, -0.2, 0.1], [-0.8, 0.05, 0.6], [0.004, 0.0, -0.003]])
def test_async_concludes_the_thesis_stop_criterion_on_noisy_samples(monkeypatch, part):
    result, error = _correct(monkeypatch, part, noise=0.0005)
    assert result["mode"] == "async" and result["converged"] and result["verified"]
    assert np.abs(error).max() <= TOLERANCE  # converged only when true
    # it stood: a sample inside the stand band did not move the robot
    assert result["hold_restarts"].get("moving", 0) <= 2


def test_every_step_in_the_run_record_moved_the_robot(monkeypatch):
    result, _ = _correct(monkeypatch, [0.3, -0.2, 0.1], noise=0.0005)
    record = result["run"]["steps"]
    assert len(record) == result["steps"] + 1 + result["verify_failed"]
    assert record[-1]["correction"] == [0.0, 0.0, 0.0]  # the converged decision stands


@pytest.mark.parametrize("part", [[0.3, -0.2, 0.1], [-0.8, 0.05, 0.6]])
def test_done_follows_the_stop_by_the_hold_and_one_sample_not_a_second_measurement(
    monkeypatch, part
):
    # after the robot's last motion the job needs the hold's data (0.12 s from the stop
    # plus SETTLE) and the sample that ends it (the pace: 0.1 s), on the manual clock;
    # before, it waited for a window without the stop in it, a second standing sample and
    # then a confirming measurement of its own (SETTLE, then two samples of every signal):
    # about 0.5 s
    result, error = _correct(monkeypatch, part, noise=0.0005)
    assert result["converged"] and result["verified"]
    assert np.abs(error).max() <= TOLERANCE  # converged only when true
    pace = 1 / min(RATES.values())
    assert _correct.after_stop <= 0.12 + async_control.SETTLE + pace + 2 * jobs.POLL


def _samples(monkeypatch) -> list:
    """Every sample the loop takes (``next_sample``'s answers that are not None)."""
    taken: list = []
    real = async_control.next_sample

    def spy(*args, **kwargs):
        sample = real(*args, **kwargs)
        if sample is not None:
            taken.append(sample)
        return sample

    monkeypatch.setattr(async_control, "next_sample", spy)
    return taken


def test_no_sample_of_a_moving_robot_counts_toward_the_hold(monkeypatch):
    # a standing sample's data — of every signal, the slow one's too: its window (begin, t]
    # — are all from a robot that stood (per the cell itself, not the pose history the loop
    # keeps), and so are the data of the hold that confirm "converged"
    taken = _samples(monkeypatch)
    confirming: list[tuple[float, float]] = []  # the hold's spans its own data confirmed
    real_hold_signals = async_control.hold_signals

    def spy(hub, C, begin, end, failed=()):
        confirming.append((begin, end))
        return real_hold_signals(hub, C, begin, end, failed)

    monkeypatch.setattr(async_control, "hold_signals", spy)
    result, _ = _correct(monkeypatch, [0.8, -0.6, 0.5], noise=0.0005)
    assert result["converged"]
    times = np.array([t for t, _ in _correct.cell.path])
    tools = np.array([tool for _, tool in _correct.cell.path])

    def stood(begin: float, end: float) -> bool:
        # the tool at the last look before ``begin`` up to ``end``: unchanged
        first = max(int(np.searchsorted(times, begin, side="right")) - 1, 0)
        inside = tools[first : int(np.searchsorted(times, end, side="right"))]
        return bool(np.ptp(inside, axis=0).max() <= async_control.STILL_POSE)

    standing = [s for s in taken if s.still]
    assert standing
    for s in standing:
        assert stood(s.begin, s.t), s
    assert confirming
    slow, _ = _correct.cell.hub.rings["d3"].ordered()
    for begin, end in confirming:
        assert stood(begin, end), (begin, end)
    # the converged one had the slow signal's own values of the standing robot
    begin, end = confirming[-1]
    assert np.sum((slow > begin) & (slow <= end)) >= jobs.MIN_VALUES


def test_a_hold_is_never_met_on_data_older_than_the_last_step(monkeypatch):
    # the slow signal's values arrive 0.15 s late, more than its period: a sample decided
    # a step (its estimate outside the stand band, inside the tolerance), and the next one,
    # received after the step was sent but with data from before it, completed the hold
    # with the robot on its way to a new target (seen on the simulated cell: a frame 80 ms
    # late after one 100 ms late; "converged" with 11.3 µm of true error)
    confirming: list[tuple[float, float]] = []
    real_hold_signals = async_control.hold_signals

    def spy(hub, C, begin, end, failed=()):
        confirming.append((begin, end))
        return real_hold_signals(hub, C, begin, end, failed)

    monkeypatch.setattr(async_control, "hold_signals", spy)
    late = replace(SIGNALS, latency={"d3": 0.15})
    result, error = _correct(monkeypatch, [0.006, -0.004, 0.005], noise=0.0005, signals=late)
    assert result["converged"] and np.abs(error).max() <= TOLERANCE
    sent = [t for t, _, _ in _correct.robot.moves]
    assert sent  # the estimate was outside the stand band: a step
    _, end = confirming[-1]
    assert end >= sent[-1]  # the data that confirmed were of the robot after its last step
