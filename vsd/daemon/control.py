"""A production cycle's control job (thesis 7.2) and what it watches.

Two modes (``control.mode``): sync (the default) and async (RSI only, ``async_control``:
measure while the robot moves, same checks). In sync, each step: wait until the robot stands
still at its target, take fresh control signals (the mean of each signal's values after the
robot stopped), Δs = s − s0, Δr = Jᵀ Δs, move by Kp·Δr (the controller). Converged when
every |Δrᵢ| has stayed inside its tolerance for the hold time — and then verified: one more
settled measurement, taken after that decision, must have every controlled DOF inside its
tolerance with the same signals, or control goes on. A measurement is trusted only when it
is clean: no look of the loop came late and the link did not go silent while it was taken (a
stalled loop reads a backlog afterwards: old data with new time stamps), and no signal
delivered more values than its rate allows (that backlog itself). An unclean one is taken
again, and the hold starts over, as it does after a re-derivation. Meanwhile:
- a signal without fresh values is failed: J is re-derived without it, and the job goes
  on only if every controlled DOF is still observable (else it fails safely);
- the form deviation (4.7) — what of Δs the pose cannot explain, Δs − Fᵀ Δr — ends the
  job past its limit: the part is not the trained part, moving would not fix it;
- the link and the job's time are checked between all waits.
"""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from vsd.config import DOFS, CellConfig, control_mode
from vsd.control.hold import STAND_SHARE
from vsd.control.law import ControllerSettings, ProportionalController, Step
from vsd.control.observability import rederive
from vsd.control.play_step import ArmTracker, StandBand, step_through_play
from vsd.daemon.async_control import run_async
from vsd.daemon.jobs import (
    POLL,
    FreshWait,
    JobFailedError,
    Watch,
    fresh_control_signals,
    sample_rate,
    settle,
    stand_for,
)
from vsd.daemon.triggers import with_frames
from vsd.model_store import recorded_ranges

STILL = 0.02  # s without pose change: the robot stands
LATE_LOOK = 0.1  # s between two looks of the loop: it stalled
SILENT_LINK = 0.05  # s without a telegram: the link hiccupped (a dozen cycles at 4 ms)
RATE_SLACK = (1.5, 3)  # values per window allowed: factor × rate × time + count
BACKLOG_SPAN = 0.05  # s: the backlog check looks at least this far back (a short window
# of two values cannot tell 2.5 times the rate from chance)


class Looks:
    """The job's watch, noting hiccups at every look: a look that came ``LATE_LOOK`` after
    the previous one, or a link silent for ``SILENT_LINK``."""

    def __init__(self, watch: Watch, robot: Any):
        self.watch, self.robot = watch, robot
        self.hiccups = 0
        self._last = time.monotonic()

    def check(self) -> None:
        self.watch.check()

    async def tick(self, seconds: float = POLL) -> None:
        await self.watch.tick(seconds)
        now = time.monotonic()
        if now - self._last > LATE_LOOK or self.robot.silent_for() > SILENT_LINK:
            self.hiccups += 1
        self._last = now


@dataclass
class ControlModel:
    """The model restricted to what this job controls."""

    dofs: list[str]  # trained DOFs (the model's)
    controlled: list[str]  # DOFs moved (a subset)
    signals: list[str]  # control signals
    F: np.ndarray
    J: np.ndarray
    s0: np.ndarray
    noise: np.ndarray
    # J without failed signals by the configured method (vsd.identification.resolve);
    # None: W (F W)⁺ from F
    resolve: Callable[..., Any] | None = None
    # per trained DOF the deviation range the model was identified in (from its quality
    # record; empty for an older model): a form deviation beyond it is named as such
    linear_range: dict[str, tuple[float, float]] = field(default_factory=dict)

    @classmethod
    def of(
        cls, model: Any, controlled: Sequence[str], resolve: Callable[..., Any] | None = None
    ) -> ControlModel:
        return cls(
            list(model.dofs),
            list(controlled),
            list(model.signals),
            model.F,
            model.J,
            model.s0,
            model.noise,
            resolve,
            recorded_ranges(getattr(model, "quality", {}), model.dofs),
        )


class Controller:
    def __init__(
        self,
        robot: Any,
        hub: Any,
        model: ControlModel,
        config: CellConfig,
        say: Callable[..., None],
        arm: ArmTracker | None = None,
    ):
        self.robot, self.hub, self.model, self.say = robot, hub, model, say
        self.C = config.C
        c = config.control
        self.max_condition = config.identification.max_condition
        self.form_limit = c.form_deviation_limit
        self.timeout = c.timeout
        self.link_timeout = c.link_timeout
        self.columns = [model.dofs.index(d) for d in model.controlled]
        self.axes = [DOFS.index(d) for d in model.controlled]
        schedule = getattr(c, "gain_schedule", None)
        settings = ControllerSettings(
            gain=c.gain,
            tolerance=dict(c.tolerance),
            hold=c.hold,
            envelope=dict(c.envelope),
            schedule=None if schedule is None else (schedule.near, schedule.far, schedule.width),
        )
        self.law = ProportionalController(model.J[:, self.columns], model.controlled, settings)
        self.J_all = model.J
        self.failed: set[str] = set()
        self.started = time.monotonic()
        self.run_record: list[dict[str, Any]] = []  # each step, for the report's control-run figure
        # each hub signal's sample rate (NaN: unknown), to tell a backlog from fresh data
        names = getattr(hub, "names", [])
        self.rates = np.array([sample_rate(config, name) for name in names])
        self.wait = FreshWait.of(config, names)  # for the fresh values of each measurement
        self.remeasured = 0  # measurements taken again (unclean)
        self.verify_failed = 0  # "converged" decisions the verification did not confirm
        self.hold_restarts: dict[str, int] = {}  # async: holds restarted, by why
        self.mode = control_mode(config)
        # async: what happened when (s since the job began; data times too), in the run
        # record: where a cycle's time goes (benchmarks/timeline_async.py)
        self.timeline: list[dict[str, Any]] = []
        # the arm behind the motors (kept across jobs by the runner): every look of the job
        # feeds it, every step lands through the joint play (``through_play``). None: the
        # plain step
        self.arm = arm
        self.rate = np.asarray(c.limits("rate"), float)[self.axes] if self.arm else None
        # correction = RIst + arm_frame (controlled DOFs), once the job knows it: the arm is
        # tracked on the robot's pose, the targets are corrections
        self.arm_frame: np.ndarray | None = None
        self.landings = {"landed": 0, "plain": 0, "known at start": False}

    def mark(self, event: str, **figures: Any) -> None:
        """An event of this job's timeline (receive time ``at``, s since the job began)."""
        self.timeline.append(
            {"at": round(time.monotonic() - self.started, 4), "event": event, **figures}
        )

    # one decision, whatever the link -------------------------------------------------------
    def decide(
        self, s: np.ndarray, pose: np.ndarray | None = None, judge_hold: bool = True
    ) -> Step:
        """The next step from fresh control signals (NaN: failed): re-derive J when the
        failed set changed, check the form deviation, then the control law. ``pose``: the
        correction the robot had executed when the signals were taken (async: the step
        starts from there, not from the last target); ``judge_hold`` False: the caller
        judges the stop criterion (async)."""
        failed = {name for name, v in zip(self.model.signals, s, strict=True) if not np.isfinite(v)}
        if failed != self.failed:
            self._rederive(failed)
            self.law.restart_hold()  # the steps before saw other signals
        ds = s - self.model.s0
        self._check_form(ds)
        if pose is not None:
            self.law.total = np.asarray(pose, float).copy()
        step = self.law.step(ds, time.monotonic(), judge_hold)
        self.run_record.append(
            {
                "t": time.monotonic() - self.started,
                "ds": [None if not np.isfinite(v) else float(v) for v in ds],
                "error": step.error.tolist(),
                "correction": step.correction.tolist(),
                "total": step.total.tolist(),
                # async: the correction executed when the data were taken (the actuation)
                **({} if pose is None else {"executed": [float(v) for v in pose]}),
            }
        )
        return step

    def follow_arm(self, t: float, pose: np.ndarray) -> None:
        """The motors' pose (RIst) at ``t``, for the arm behind them (a pose that is not
        finite tells nothing)."""
        moved = np.asarray(pose, float)[self.axes]
        if self.arm is None or not (np.isfinite(t) and np.all(np.isfinite(moved))):
            return
        if self.arm_frame is None:
            self.arm.follow(t, moved)
            return
        # the ramp to the target told: the corners between looks that skipped telegrams
        toward = np.asarray(self.robot.target, float)[self.axes] - self.arm_frame
        self.arm.follow(t, moved, toward, self.rate)

    def arm_known(self) -> bool:
        """Is the arm behind every motor known (the tracker's bounds narrow)?"""
        return self.arm is not None and self.arm.started and self.arm.known

    def look_at_arm(self) -> None:
        """The robot's pose now, for the arm behind the motors (sync: every look)."""
        if self.arm is not None:
            t, pose, _ = self.robot.pose()
            self.follow_arm(t, pose)

    def landed_standing(self, step: Step) -> Step:
        """``through_play`` for sync: the robot stood at the law's total before this step
        (``step.total − step.correction``) since its signals were taken."""
        if self.arm is None:
            return step
        t, pose, _ = self.robot.pose()
        at = step.total - step.correction
        return self.through_play(step, at, t, at - np.asarray(pose, float)[self.axes])

    def through_play(self, step: Step, at: np.ndarray, t: float, frame: np.ndarray) -> Step:
        """The law's step is the arm's: from the arm's pose at the sample's instant ``t`` by
        ``step.total − at`` (``at``: the executed correction then). The motor total that
        lands it there (``vsd.control.play_step``; ``frame``: correction = RIst + frame),
        clipped into the envelope. What is sent is the step's and the law's total and the
        run record's ``total`` and ``correction``; the law's own wish stays in the record
        as ``arm_total`` (``landed``: False when no landing was found and the plain step
        is sent)."""
        if self.arm is None or self.rate is None:
            return step
        at = np.asarray(at, float)
        band = STAND_SHARE * self.law.tolerance  # a tiny reversal that keeps progress: left
        stand = StandBand(band, step.error)
        found = step_through_play(self.arm, t, at - frame, step.total - at, self.rate, stand)
        wanted = found.total + frame
        total = np.clip(wanted, -self.law.envelope, self.law.envelope)
        self.landings["landed" if found.landed else "plain"] += 1
        self.law.total = total.copy()
        if self.run_record:
            self.run_record[-1].update(
                total=total.tolist(),
                correction=(total - at).tolist(),
                arm_total=step.total.tolist(),
                landed=found.landed,
            )
        clipped = step.clipped or bool(np.any(total != wanted))
        return replace(step, correction=total - at, total=total, clipped=clipped)

    def stand_here(self, step: Step, record: bool = True) -> None:
        """The last decision does not move the robot (async: it stands, or ends the step
        it has): the law's total is the robot's target again; that decision stays in the
        run record only when ``record`` (the converged one), with the target it kept."""
        self.law.total = np.asarray(self.robot.target[self.axes], float).copy()
        if not self.run_record:
            return
        if record:
            self.run_record[-1]["total"] = self.law.total.tolist()
            self.run_record[-1]["correction"] = [0.0] * len(self.law.total)
        else:
            self.run_record.pop()

    def result(
        self, step: Step, steps: int, started: float, verified: np.ndarray | None = None
    ) -> dict[str, Any]:
        return {
            "converged": bool(step.converged),
            "reason": "converged" if step.converged else "not converged",
            "steps": steps,
            "control_time_s": time.monotonic() - started,
            "estimated_error": (step.error if verified is None else verified).tolist(),
            "verified": verified is not None,
            "remeasured": self.remeasured,
            "verify_failed": self.verify_failed,
            "hold_restarts": dict(self.hold_restarts),
            "mode": self.mode,
            "total": step.total.tolist(),
            "failed_signals": sorted(self.failed),
            **({"joint_play": dict(self.landings)} if self.arm is not None else {}),
            "run": self.run_so_far(),
        }

    def run_so_far(self) -> dict[str, Any]:
        """The job's run record (``vsd report --control``, the learning): every decision so
        far — also of a job that failed, whose steps show why."""
        return {
            "mode": self.mode,
            "dofs": list(self.model.controlled),
            "signals": list(self.model.signals),
            "steps": self.run_record,
            **({"timeline": self.timeline} if self.timeline else {}),
        }

    # over RSI: the robot stands at each measurement (sync) or moves meanwhile (async) -------
    async def run(self) -> dict[str, Any]:
        if self.mode == "async":
            return await run_async(self)
        return await self.run_sync()

    async def run_sync(self) -> dict[str, Any]:
        started = time.monotonic()
        looks = Looks(Watch(self.robot, self.timeout, "control", self.link_timeout), self.robot)
        self.law.total = self.robot.target[self.axes].copy()
        self.look_at_arm()
        if self.arm is not None:  # the job starts with the robot standing at its total
            self.arm_frame = self.law.total - np.asarray(self.robot.pose()[1], float)[self.axes]
        self.landings["known at start"] = self.arm_known()
        steps = 0
        while True:
            s = await self.measure(looks)
            if s is None:
                continue
            step = self.decide(s)
            if step.converged:
                error = await self.verify(looks)
                if error is not None:
                    return self.result(step, steps, started, verified=error)
                continue
            step = self.landed_standing(step)
            target = self.robot.target.copy()
            target[self.axes] = step.total
            self.robot.move_to(target)
            steps += 1

    async def measure(self, looks: Looks) -> np.ndarray | None:
        """Control signals at standstill, or None when the measurement was not clean (the
        hold then starts over)."""
        hiccups = looks.hiccups  # from before the settling: a silent link looks still
        await settle(self.robot, looks, STILL, self.look_at_arm if self.arm else None)
        start = time.monotonic()
        fresh = fresh_control_signals(self.hub, self.C, looks.tick, self.wait)
        s = await with_frames(self.hub, fresh)
        backlog = self._backlog(start)
        if looks.hiccups == hiccups and not backlog:
            return s
        self.remeasured += 1
        self.law.restart_hold()
        why = f"{', '.join(backlog)} delivered a backlog" if backlog else "the loop or link stalled"
        self.say(f"control: measurement not clean ({why}); measuring again")
        return None

    async def verify(self, looks: Looks) -> np.ndarray | None:
        """The "converged" decision confirmed by one more clean measurement with the same
        signals: its estimated error (None: not confirmed, or not clean; control goes on)."""
        failed = set(self.failed)
        s = await self.measure(looks)
        return None if s is None else self._confirmed(s, failed)

    async def measure_standing(self, tick: Callable[[], Awaitable[None]]) -> np.ndarray:
        """Control signals of a robot that stands (stop and go asks only then) from
        ``STILL`` on, taken again while a signal brings a backlog; the hold starts over each
        time."""
        await stand_for(tick, STILL)
        while True:
            start = time.monotonic()
            fresh = fresh_control_signals(self.hub, self.C, tick, self.wait)
            s = await with_frames(self.hub, fresh)
            backlog = self._backlog(start)
            if not backlog:
                return s
            self.remeasured += 1
            self.law.restart_hold()
            self.say(f"control: {', '.join(backlog)} delivered a backlog; measuring again")
            if time.monotonic() - self.started > self.timeout:
                raise JobFailedError("timeout", f"control: not done within {self.timeout:g} s")

    async def confirm_standing(
        self, tick: Callable[[], Awaitable[None]]
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """``verify`` for a robot that stands: (the confirmed error or None, the signals of
        the confirming measurement, which decide the next step when it did not confirm)."""
        failed = set(self.failed)
        s = await self.measure_standing(tick)
        return self._confirmed(s, failed), s

    def _confirmed(self, s: np.ndarray, failed: set[str]) -> np.ndarray | None:
        names = self.model.signals
        now_failed = {n for n, v in zip(names, s, strict=True) if not np.isfinite(v)}
        error = self.law.error(s - self.model.s0)
        if now_failed == failed and self.law.inside(error):
            return error
        if now_failed != failed:
            why = f"signals {', '.join(sorted(now_failed ^ failed))} changed"
        else:
            dofs = self.model.controlled
            why = "estimated error " + ", ".join(
                f"{d} {e:+.4f}" for d, e in zip(dofs, error, strict=True)
            )
        self.say(f"control: converged not confirmed ({why}); control goes on")
        self.verify_failed += 1
        self.law.restart_hold()
        return None

    def _backlog(self, start: float) -> list[str]:
        """Signals with more values since ``start`` (or the last ``BACKLOG_SPAN``) than their
        rate allows: old data that arrived late, stamped as if new."""
        if not len(self.rates):
            return []
        now = time.monotonic()
        begin = min(start, now - BACKLOG_SPAN)
        counts = self.hub.since(begin)
        factor, extra = RATE_SLACK
        allowed = factor * self.rates * (now - begin) + extra
        over = np.isfinite(allowed) & (counts > allowed)
        return [name for name, o in zip(self.hub.names, over, strict=True) if o]

    def _rederive(self, failed: set[str]) -> None:
        m = self.model
        if not failed:  # every signal is back: the identified J again
            self.say(f"control: {', '.join(sorted(self.failed))} back; the identified J again")
            self.failed, self.J_all = set(), m.J
            self.law.J = m.J[:, self.columns]
            return
        found = (
            m.resolve(failed)
            if m.resolve is not None
            else rederive(m.F, m.dofs, m.signals, failed, self.max_condition, weights=m.noise)
        )
        lost = sorted(failed - self.failed)
        if not found.observable:
            raise JobFailedError(
                "sensor_failed",
                f"control: signal(s) {', '.join(sorted(failed))} failed and {found.reason}; "
                "the robot holds still",
            )
        self.failed = failed
        self.J_all = found.J
        self.law.J = found.J[:, self.columns]
        if lost:
            self.say(
                f"control: {', '.join(lost)} failed; J re-derived from the other signals "
                f"(κ {found.condition:.3g}), control goes on"
            )

    def form_fits(self, s: np.ndarray) -> bool:
        """Is the form deviation of these signals within its limit (with the J of their
        working signals)? Async asks it of a moving robot's sample, whose Δs also holds
        the robot's motion over the sample's timing error (receive-time stamps of a loaded
        machine): one over the limit is not decided on, and the standing robot's samples
        judge the part."""
        failed = {name for name, v in zip(self.model.signals, s, strict=True) if not np.isfinite(v)}
        if failed != self.failed:  # the J of the working signals first (or the job fails)
            self._rederive(failed)
            self.law.restart_hold()
        _, value = self._form_residual(s - self.model.s0)
        return abs(value) <= self.form_limit

    def _form_residual(self, ds: np.ndarray) -> tuple[int, float]:
        working = np.isfinite(ds)
        d = np.where(working, ds, 0.0)
        explained = self.model.F.T @ (self.J_all.T @ d)
        residual = np.where(working, d - explained, 0.0)
        worst = int(np.argmax(np.abs(residual)))
        return worst, float(residual[worst])

    def _check_form(self, ds: np.ndarray) -> None:
        worst, value = self._form_residual(ds)
        if abs(value) > self.form_limit:
            raise JobFailedError(
                "control_failed",
                f"form deviation: {self.model.signals[worst]} is {value:+.3f} off what "
                f"the pose explains (limit {self.form_limit:g}); {self._form_cause(ds)}",
            )

    def _form_cause(self, ds: np.ndarray) -> str:
        """Why the pose cannot explain the signals: beyond the linear range the model was
        trained in it explains nothing (a part placed too far off, a robot started far from
        the trained pose), whatever the part; inside it, the part is not the trained one."""
        d = np.where(np.isfinite(ds), ds, 0.0)
        seen = self.J_all.T @ d  # the deviation from the trained pose the signals see
        beyond = []
        for dof, value in zip(self.model.dofs, seen, strict=True):
            low, high = self.model.linear_range.get(dof, (-np.inf, np.inf))
            if not low <= value <= high:
                unit = "mm" if dof in ("X", "Y", "Z") else "°"
                beyond.append(f"{dof} {value:+.2f} {unit} (trained {low:+g} … {high:+g} {unit})")
        if not beyond:
            return "the part differs from the trained one"
        return (
            f"the signals see {', '.join(beyond)}, outside the linear range it was trained "
            "in, where the model cannot judge the part: bring the part (or the robot's start) "
            "closer to the trained position, or train a wider range"
        )
