"""Training over RSI (thesis 4.2): standstill samples, then per DOF the trace motion the
daemon drives itself through corrections — to +range, to −range, back — at the training
speed (the link process ramps the target cycle by cycle, so the speed is constant), with
the robot's poses from the telegrams paired with the signals at each pose's instant.

Pairing: every signal is interpolated at the telegram's instant on the signal's own time
axis (receive time minus its sample delay); a row is paired once every signal has a value
after that instant (or ``PAIR_WAIT`` has passed: the silent ones are missing there).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from vsd.config import DOFS, CellConfig
from vsd.daemon.jobs import JobFailedError, Watch, control_signals, settle
from vsd.trace import NOMINAL, Trace

PAIR_WAIT = 1.0  # s: a row waits this long at most for a silent sensor's values
DWELL = 0.3  # s at each turning point: the robot settles, the trace shows the stop
ROW_EVERY = 0.008  # s: at most one trace row per this (every second telegram at 4 ms)


@dataclass(frozen=True)
class TrainingRun:
    """What a training over RSI recorded: the trace (not yet stored), and every row's
    reported pose (trained DOFs) with the axes of the same telegram (NaN: none sent)."""

    trace: Trace
    poses: np.ndarray
    axes: np.ndarray


@dataclass(frozen=True)
class TrainingPlan:
    dofs: list[str]
    ranges: dict[str, float]  # DOF → half range (mm or °)
    speeds: list[float]  # one trace per speed
    dual_speed: list[float] | None  # [positive-half speed, negative-half speed]
    cycles: int
    nominal_samples: int

    @classmethod
    def from_config(cls, config: CellConfig) -> TrainingPlan:
        t = config.training
        dofs: list[str] = list(config.dofs.train)
        ranges = {d: t.half_range(d) for d in dofs}
        return cls(
            dofs,
            ranges,
            [float(v) for v in t.speeds],
            list(t.dual_speed) if t.dual_speed else None,
            t.cycles,
            t.nominal_samples,
        )

    def legs(self, dof: str) -> list[tuple[float, float]]:
        """(goal, speed) of each move of one DOF step."""
        a = self.ranges[dof]
        legs = []
        for _ in range(self.cycles):
            for v in self.speeds:
                legs += [(a, v), (-a, v), (0.0, v)]
            if self.dual_speed:
                fast, slow = self.dual_speed
                legs += [(a, fast), (0.0, fast), (-a, slow), (0.0, slow)]
        return legs

    def duration(self) -> float:
        """A generous bound on the whole training: the moves, the dwells, the nominal."""
        total = 5.0 + self.nominal_samples * 0.02
        for dof in self.dofs:
            previous = 0.0
            for goal, speed in self.legs(dof):
                total += abs(goal - previous) / speed * 1.5 + 2 * DWELL + 1.0
                previous = goal
        return total


def pose_and_axes(robot: Any) -> tuple[float, np.ndarray, np.ndarray, int]:
    """(when, RIst, AIPos, IPOC) of one telegram; AIPos NaN for a robot link that has no
    axis positions."""
    read = getattr(robot, "pose_and_axes", None)
    if read is not None:
        when, pose, axes, ipoc = read()
        return when, pose, np.asarray(axes, float), ipoc
    when, pose, ipoc = robot.pose()
    return when, pose, np.full(6, np.nan), ipoc


class Recorder:
    """Trace rows while the robot moves: (time, pose) from each new telegram, paired with
    the signals once they have arrived; and each row's pose with the axes of the same
    telegram (``kinematics``: the joint map's fit)."""

    def __init__(self, robot: Any, hub: Any, C: np.ndarray, columns: list[int], t0: float):
        self.robot, self.hub, self.C, self.columns, self.t0 = robot, hub, C, columns, t0
        self.pending: list[tuple[float, np.ndarray]] = []
        self.rows: list[tuple[float, np.ndarray, np.ndarray]] = []
        self._kinematics: list[tuple[np.ndarray, np.ndarray]] = []
        self._last_ipoc: int | None = None
        self._last_time = -np.inf
        self._offset = np.inf  # monotonic time − IPOC time, of the least delayed telegram

    def look(self) -> None:
        """The newest telegram's pose, at the instant the robot sent it: its IPOC (the
        controller's real-time clock, ms) on our clock. The arrival time jitters with the
        network and our own load; the IPOC does not, and the least delayed telegram so
        far ties the two clocks together."""
        when, pose, axes, ipoc = pose_and_axes(self.robot)
        if ipoc == self._last_ipoc or when <= 0:
            return self.pair()
        self._offset = min(self._offset, when - ipoc / 1000.0)
        instant = ipoc / 1000.0 + self._offset
        # less a µs: two IPOCs 8 ms apart, each plus the same offset, can differ by a hair
        # under 0.008 in floating point (depending on the clock's magnitude, so on the
        # machine's uptime), and a row every 12 ms was taken instead
        if instant - self._last_time >= ROW_EVERY - 1e-6:
            self._last_ipoc, self._last_time = ipoc, instant
            self.pending.append((instant, pose[self.columns]))
            self._kinematics.append((pose[self.columns], axes))
        self.pair()

    def pair(self) -> None:
        until = max(self.hub.newest().min(), time.monotonic() - PAIR_WAIT)
        ready = [p for p in self.pending if p[0] <= until]
        if not ready:
            return
        self.pending = self.pending[len(ready) :]
        signals = control_signals(self.hub.at([p[0] for p in ready]), self.C)
        for (when, pose), s in zip(ready, signals, strict=True):
            self.rows.append((when - self.t0, pose, s))

    def discard(self) -> None:
        """Drop every row so far, paired or still waiting for its signals (a sensor that
        is still connecting keeps them waiting up to PAIR_WAIT)."""
        self.rows, self.pending, self._kinematics = [], [], []

    def kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        """(poses: rows × trained DOFs, axes: rows × 6) of every row since the last
        ``discard``, paired with signals or not (the fit needs no signals)."""
        if not self._kinematics:
            return np.empty((0, len(self.columns))), np.empty((0, 6))
        poses, axes = zip(*self._kinematics, strict=True)
        return np.array(poses), np.array(axes)

    def take(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rows so far; the few newest ones whose signals are still on their way are
        dropped (the robot stands there: the dwell has plenty of others)."""
        self.pair()
        rows, self.rows, self.pending = self.rows, [], []
        if not rows:
            raise JobFailedError("abort", "training: no robot telegram was recorded")
        t, r, s = (np.array(x) for x in zip(*rows, strict=True))
        return t, r, s


async def train_rsi(
    robot: Any,
    hub: Any,
    config: CellConfig,
    say: Callable[..., None],
    on_nominal: Callable[[int], object] = lambda count: None,
) -> TrainingRun:
    """The whole training over RSI: the trace, not yet stored, and the rows' axes.
    ``on_nominal(count)`` is called once the standstill samples are in."""
    plan = TrainingPlan.from_config(config)
    C, names = config.C, list(config.control_signal_names)
    columns = [DOFS.index(d) for d in plan.dofs]
    watch = Watch(robot, plan.duration(), "training", config.control.link_timeout)
    t0 = time.monotonic()
    recorder = Recorder(robot, hub, C, columns, t0)
    home = robot.target.copy()
    robot.move_to(home)
    await settle(robot, watch, DWELL, recorder.look)
    recorder.discard()  # what came before the nominal step is not part of the trace
    while len(recorder.pending) + len(recorder.rows) < plan.nominal_samples:
        await watch.tick()
        recorder.look()
    blocks = [(NOMINAL, *recorder.take())]
    bad = _bad_signals(blocks[0][3], names)
    steps = len(plan.dofs) + 2  # nominal, the DOFs, identification
    say(f"nominal: {len(blocks[0][1])} standstill samples" + (f"; {bad}" if bad else ""), 1 / steps)
    on_nominal(len(blocks[0][1]))
    for done, (dof, column) in enumerate(zip(plan.dofs, columns, strict=True), 2):
        for goal, speed in plan.legs(dof):
            target = home.copy()
            target[column] += goal
            robot.move_to(target, speed)
            await settle(robot, watch, DWELL, recorder.look)
        blocks.append((dof, *recorder.take()))
        say(f"trained {dof}: {len(blocks[-1][1])} samples", done / steps)
    robot.move_to(home)
    await settle(robot, watch, DWELL, recorder.look)
    trace = Trace.from_blocks(plan.dofs, names, blocks, {"cell": config.cell.name})
    return TrainingRun(trace, *recorder.kinematics())


def _bad_signals(values: np.ndarray, names: list[str]) -> str:
    """The thesis' warnings for nominal samples: a signal without values, or one that
    moves at standstill far more than the others (a loose or dirty sensor)."""
    problems = []
    finite = np.isfinite(values)
    with np.errstate(invalid="ignore"):
        sigma = np.nanstd(values, axis=0)
    typical = np.nanmedian(sigma) if np.any(np.isfinite(sigma)) else np.nan
    for k, name in enumerate(names):
        share = 1.0 - finite[:, k].mean()
        if share > 0.05:
            problems.append(f"{name} misses {share:.0%} of its values")
        elif typical > 0 and sigma[k] > 10 * typical:
            problems.append(
                f"{name} is noisy at standstill (σ {sigma[k]:.3g}, others {typical:.3g})"
            )
    return "; ".join(problems)
