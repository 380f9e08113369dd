"""Jobs over 3964R: the robot program drives, the daemon answers (a synchronous cell).

The program (``etc/krl/vsd_3964r.src``) says HELLO, then asks TRAIN <pose> until DONE,
then CORR <pose> until DONE, standing still whenever it asks. The daemon:
- HELLO: READY <state>.
- TRAIN: without a model (or after a training request from the operator) a stop-and-go
  training: nominal samples at the first stop, then MOVE to each training position, every
  TRAIN showing where the robot now stands; DONE after the last one, then identification.
  With a model and no request: DONE at once.
- NOMINAL: the nominal re-teach after a sensor swap (``vsd.daemon.reteach``): s0 measured
  at the first request, then MOVE to each probe point (``reteach.probe``), DONE once the
  new model version is stored; FAIL RETRAIN <text> names signals whose sensitivity changed.
- CORR: a control step per request: MOVE <increment> until converged, then DONE <total>;
  FAIL <code> <text> when the job cannot go on (no model, a DOF lost, form deviation,
  timeout) — the robot program stops on FAIL, so nothing moves.
Every request shows a new pose (a repeat of the same request is the robot asking again
after a garbled answer, and is answered by the link layer), so the daemon never expects
the same request twice: a zero MOVE is never sent.

Faults: whatever a request raises (a failed job, a refused transition, a bug) fails the job
it belongs to and is answered FAIL, so the robot program stops and nothing moves; an answer
the line cannot deliver fails the running job as a lost link (the cell goes to fault, and
the daemon's recovery brings it back once the signals are). The loop itself never ends
before the daemon does. A HELLO during a job means the program started over: the job is
abandoned.

Moves never leave the envelope: the training plan is built inside it (the approach point
beyond the first position included), and every MOVE is checked before it goes out — a
non-finite number fails the job, a goal outside the envelope is clipped to it.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import time
from collections.abc import Awaitable, Callable
from typing import Any

import numpy as np
import structlog
from numpy.typing import ArrayLike

from drivers.serial3964 import telegrams as tg
from drivers.serial3964.engine import Settings
from drivers.serial3964.link import Link3964, PortSettings, RobotChannel, SendError
from vsd.config import DOFS, SerialLinkConfig
from vsd.daemon import reteach
from vsd.daemon.control import STILL, Controller, ControlModel
from vsd.daemon.jobs import (
    POLL,
    FreshWait,
    JobFailedError,
    control_signals,
    fresh_values,
    stand_for,
    values_after,
)
from vsd.daemon.runner import UnknownPositionError
from vsd.daemon.states import TransitionRefusedError
from vsd.daemon.triggers import with_frames
from vsd.trace import NOMINAL, Trace

log = structlog.get_logger("vsd")
POSE_TOLERANCE = 1e-3  # mm, degrees: the robot's pose as it reports it (KRL %f)
APPROACH = 1.25  # the approach point of a DOF's sweep, as a share of its half range
Stop = tuple[str, np.ndarray, bool]  # (DOF, target offset, recorded?) of stop_and_go_plan
NOMINAL_TIME = 0.3  # s of standstill values for the nominal statistics
# s past a correction's time-out that its robot may stay silent before the job fails: the
# job would fail at the robot's next request anyway; this one never came
SILENT_GRACE = 1.0
NOMINAL_ROWS = 30


def serial_link(serial: SerialLinkConfig) -> Link3964:
    """The (unopened) 3964R link of a cell YAML's ``robot.serial``."""
    port = PortSettings(serial.port, serial.baudrate, serial.parity, serial.stopbits)
    timers = {k: getattr(serial, k) for k in ("priority", "zvz", "qvz", "block_wait")}
    # vsd's telegrams strictly alternate (request, answer): see the engine's settings
    return Link3964(port, Settings(alternating=True, **timers))


async def _pause() -> None:
    await asyncio.sleep(POLL)


def stop_and_go_plan(
    ranges: dict[str, float], envelope: dict[str, float], points: int
) -> list[Stop]:
    """(DOF, target offset from the working point, recorded?) of each stop, DOF by DOF:
    an approach point beyond one end, then ``points`` positions across ±half range. Every
    position of a DOF is approached from the same side: the gear play then stays on one side
    for the whole sweep (the first point is not an outlier). The half range is capped so that
    the approach point, too, stays inside the envelope."""
    plan = []
    for dof, wanted in ranges.items():
        limit = float(envelope[dof])
        if not (np.isfinite(wanted) and np.isfinite(limit) and wanted > 0 and limit > 0):
            raise JobFailedError(
                "refused", f"training {dof}: range {wanted} or envelope {limit} is not usable"
            )
        a = min(float(wanted), limit / APPROACH)
        column = DOFS.index(dof)
        stops = [(-APPROACH * a, False)] + [(x, True) for x in np.linspace(-a, a, points)]
        for x, recorded in stops:
            target = np.zeros(6)
            target[column] = x
            plan.append((dof, target, recorded))
    return plan


def checked_goal(goal: ArrayLike, envelope: ArrayLike) -> np.ndarray:
    """Where a MOVE takes the robot (offset from the working point), fail closed: any
    non-finite number fails the job; a goal beyond the envelope is clipped to it."""
    goal, limit = np.asarray(goal, float), np.asarray(envelope, float)
    if not (np.all(np.isfinite(goal)) and np.all(np.isfinite(limit)) and np.all(limit >= 0)):
        raise JobFailedError(
            "abort", f"3964R: a move to {goal.tolist()} within {limit.tolist()} was refused"
        )
    return np.asarray(np.clip(goal, -limit, limit))


def move_inside(pose: ArrayLike, increment: ArrayLike, envelope: ArrayLike) -> np.ndarray:
    """The control increment for a robot standing at ``pose`` (offset from the working
    point), kept inside the envelope (a non-finite number fails the job). A robot that
    stands outside the envelope already fails the job: it is not moved back by a MOVE as
    long as its distance outside (that is no correction the controller asked for)."""
    here = np.asarray(pose, float)
    limit = np.asarray(envelope, float)
    if np.any(np.abs(here) > limit + POSE_TOLERANCE):
        raise JobFailedError(
            "control_failed",
            f"control: the robot stands outside the envelope ({here.round(4).tolist()})",
        )
    return np.asarray(checked_goal(here + np.asarray(increment, float), limit) - here)


class StopAndGoTraining:
    """The positions, and the rows recorded at each stop. ``tick()`` waits a little between
    two looks at the signals (time is an input)."""

    def __init__(
        self, daemon: Any, points: int, tick: Callable[[], Awaitable[None]] = _pause
    ) -> None:
        self.daemon, self.tick = daemon, tick
        config = daemon.config
        self.dofs = list(config.dofs.train)
        self.columns = [DOFS.index(d) for d in self.dofs]
        ranges = {dof: config.training.half_range(dof) for dof in self.dofs}
        self.envelope = np.array(config.control.limits("envelope"), float)
        self.plan = stop_and_go_plan(ranges, dict(zip(DOFS, self.envelope, strict=True)), points)
        for dof, wanted in ranges.items():  # the configuration should have refused it
            reach = max(abs(t[DOFS.index(dof)]) for d, t, _ in self.plan if d == dof)
            if reach < APPROACH * wanted - 1e-9:
                daemon.say(
                    f"  training {dof}: range capped to ±{reach / APPROACH:g} by the envelope"
                )
        self.blocks: dict[str, list[tuple[float, np.ndarray, np.ndarray]]] = {}
        self.t0 = time.monotonic()
        self.next = 0

    @functools.cached_property
    def wait(self) -> FreshWait:
        """How long a stop waits for each signal (its sensor's rate and delay)."""
        return FreshWait.of(self.daemon.config, self.daemon.hub.names)

    async def nominal(self, pose: ArrayLike) -> None:
        """Standstill values at the working point: the nominal step (its σ are single
        values, interpolated at even instants, not means) over ``NOMINAL_TIME`` from the
        instant every signal has a value measured after the robot stood plus ``STILL``,
        once every signal has one after the last instant (each instant then has both its
        neighbours) — however late they come, within each signal's wait."""
        hub, C = self.daemon.hub, self.daemon.config.C
        one = np.ones(len(hub.names), int)
        await stand_for(self.tick, STILL)
        start = time.monotonic()
        self._refuse_silent(
            await values_after(hub, self.tick, start, one, self.wait.seconds), "the nominal step"
        )
        begin = float(hub.first_since(start).max())
        end = begin + NOMINAL_TIME
        self._refuse_silent(
            await values_after(hub, self.tick, end, one, self.wait.seconds), "the nominal step"
        )
        instants = np.linspace(begin, end, NOMINAL_ROWS)
        values = control_signals(hub.at(instants), C)
        here = np.asarray(pose)[self.columns]
        self.blocks[NOMINAL] = [
            (t - self.t0, here, v) for t, v in zip(instants, values, strict=True)
        ]

    async def record(self, dof: str, pose: ArrayLike) -> None:
        """One stop's row: each signal's mean over its values from ``STILL`` after the
        robot asked (it stands then) on, for as long as the slowest signal needs."""
        hub = self.daemon.hub
        await stand_for(self.tick, STILL)
        sensor, counts = await with_frames(hub, fresh_values(hub, self.tick, self.wait))
        self._refuse_silent(counts, f"a stop of the {dof} step")
        s = control_signals(sensor, self.daemon.config.C)
        row = (time.monotonic() - self.t0, np.asarray(pose)[self.columns], s)
        self.blocks.setdefault(dof, []).append(row)

    def _refuse_silent(self, counts: np.ndarray, where: str) -> None:
        """A signal that brought no value at all (not even a missing one) for its whole
        wait has a silent sensor: the training fails here, with the robot standing, rather
        than moving on to stops that cannot be measured either."""
        names = self.daemon.hub.names
        silent = [k for k, count in enumerate(counts) if count == 0]
        if silent:
            said = ", ".join(f"{names[k]} within {self.wait.seconds[k]:.2f} s" for k in silent)
            raise JobFailedError(
                "sensor_failed",
                f"training: no value of {said} at {where}: its sensor is silent; "
                "the robot holds still",
            )

    def trace(self) -> Trace:
        ordered: list[Any] = [
            (name, *[np.array(x) for x in zip(*rows, strict=True)])
            for name, rows in self.blocks.items()
        ]
        config = self.daemon.config
        return Trace.from_blocks(
            self.dofs,
            list(config.control_signal_names),
            ordered,
            {"cell": config.cell.name, "source": "3964R stop and go"},
        )


class SerialJobs:
    """Answers the robot program's requests for a ``CellDaemon`` on a 3964R link."""

    def __init__(self, daemon: Any, points: int = 9):
        self.daemon, self.points = daemon, points
        self.training: StopAndGoTraining | None = None
        self.control: Controller | None = None
        self.reteach: reteach.SerialReteach | None = None
        self.control_started = 0.0
        self.steps = 0
        self.train_requested = False
        self.link_faults = 0  # answers the line could not deliver
        self.errors = 0  # anything else that went wrong in the loop

    async def serve(self, channel: RobotChannel) -> None:
        """Answer the robot's requests until the daemon ends: no exception ends the loop
        (a dead loop would leave the robot program waiting for ever)."""
        while True:
            try:
                request = await self._next_request(channel)
                if request is None:
                    continue
                answer = await self._answer_or_fail(request)
                await channel.answer(answer)
            except SendError as exc:  # the line: the robot never got the answer
                self.link_faults += 1
                self._abandon(JobFailedError("link_lost", f"3964R: an answer was lost ({exc})"))
            except Exception as exc:  # the loop outlives anything, and says so once a kind
                self.errors += 1
                with contextlib.suppress(Exception):
                    log.exception("3964R jobs loop", error=str(exc), repeat_key="3964r-loop")
                await asyncio.sleep(POLL)

    async def _answer_or_fail(self, request: tg.Telegram) -> bytes:
        try:
            return await self.answer(request)
        except JobFailedError as exc:
            failure = exc
        except UnknownPositionError as exc:  # no job began: counted and logged, not recorded
            return tg.fail("STATE", str(exc)[:150])
        except TransitionRefusedError as exc:  # e.g. CORR while the cell is in fault
            failure = JobFailedError("refused", str(exc))
        except Exception as exc:
            log.exception("3964R request failed", verb=request.verb)
            failure = JobFailedError("abort", f"internal error {type(exc).__name__}: {exc}")
        self._attribute(failure, nominal=request.verb == "NOMINAL")
        self.daemon.job_failed(failure)
        self.training = self.control = self.reteach = None
        return tg.fail(_code(failure.event), failure.reason[:150])

    def _attribute(self, failure: JobFailedError, nominal: bool = False) -> None:
        """The failure told which job it ended: a re-teach's is the nominal job's; a
        correction's keeps its steps (a failed correction's run is stored too)."""
        if nominal or self.reteach is not None:
            failure.job = "nominal"
        elif self.control is not None:
            failure.figures.setdefault("run", self.control.run_so_far())

    async def _next_request(self, channel: RobotChannel) -> tg.Telegram | None:
        """The robot's next request. While a job runs, not for ever: a correction's robot
        may stay silent for what is left of its time-out, a training's or a re-teach's for
        a whole correction's time-out between two requests (one stop's move is far
        shorter), each plus ``SILENT_GRACE``. A robot that falls silent (its program gave
        up, the line is dead) so fails the job — the cell goes to fault — instead of saying
        "controlling" or "training" until the robot talks again. None: it did."""
        waited = time.monotonic()
        control, limit = self.control, self._silence_limit()
        if limit is None:
            return await channel.request()
        try:  # the channel's queue get is safe to cancel
            return await asyncio.wait_for(channel.request(), limit + SILENT_GRACE)
        except TimeoutError:
            self.link_faults += 1
            silent = time.monotonic() - waited
            past = (
                f"past the job's time-out ({control.timeout:g} s)"
                if control is not None
                else f"longer than a correction may take ({limit:g} s)"
            )
            self._abandon(
                JobFailedError(
                    "link_lost",
                    f"3964R: no request from the robot for {silent:.1f} s, {past}: its "
                    "program gave up or the line is dead",
                )
            )
            return None

    def _silence_limit(self) -> float | None:
        """How long the running job lets its robot be silent, before ``SILENT_GRACE``
        (None: no job runs, the robot may wait as long as it likes)."""
        if self.control is not None:
            spent = time.monotonic() - self.control_started
            return max(self.control.timeout - spent, 0.0)
        if self.training is not None or self.reteach is not None:
            return float(self.daemon.config.control.timeout)
        return None

    def _abandon(self, failure: JobFailedError) -> None:
        """The running job (if any) ends without its result."""
        self._attribute(failure)
        if self.training is not None or self.control is not None or self.reteach is not None:
            self.training = self.control = self.reteach = None
            self.daemon.job_failed(failure)

    async def answer(self, request: tg.Telegram) -> bytes:
        states = self.daemon.states
        if request.verb == "HELLO":  # a program (re)starts: a job of the last run is over
            self._abandon(JobFailedError("abort", "the robot program started over"))
            return tg.ready(states.state)
        if request.verb == "ABORT":
            self._abandon(JobFailedError("abort", f"robot aborted: {request.word}"))
            return tg.ok()
        self._select(request.position)
        if request.verb == "TRAIN":
            return await self._train(request.pose)
        if request.verb == "NOMINAL":
            return await self._nominal(request)
        return await self._correct(request.pose)

    def _select(self, number: int | None) -> None:
        """The position a TRAIN or CORR names (none: the first): a new job selects it
        (an unknown one is refused), a running job keeps its own."""
        daemon = self.daemon
        if self.training is None and self.control is None:
            daemon.select(number)
        elif daemon.cell_config.position_of(number) != daemon.position.name:
            raise JobFailedError(
                "abort", f"position {number} asked during a job for {daemon.position.name}"
            )

    # training ----------------------------------------------------------------------------
    async def _train(self, pose: Any) -> bytes:
        daemon = self.daemon
        if self.training is None:
            if daemon.model is not None and not self.train_requested:
                return tg.done(np.zeros(6))
            self.train_requested = False
            daemon.states.handle("train", "over 3964R, stop and go")
            self.training = StopAndGoTraining(daemon, self.points)
            await self.training.nominal(pose)
            daemon.states.handle("nominal_done", f"{NOMINAL_ROWS} standstill samples")
        else:
            dof, _, recorded = self.training.plan[self.training.next - 1]
            if recorded:
                await self.training.record(dof, pose)
        training = self.training
        if training.next < len(training.plan):
            target = training.plan[training.next][1]
            training.next += 1
            return tg.move(checked_goal(target, training.envelope))
        self.training = None
        result = await daemon.finish_training(training.trace(), stop_and_go=True)
        daemon.training_done(result)
        return tg.done(np.zeros(6))

    # the nominal re-teach ------------------------------------------------------------------
    async def _nominal(self, request: tg.Telegram) -> bytes:
        daemon = self.daemon
        if self.reteach is None:
            if daemon.model is None:
                raise JobFailedError("refused", "no model: train the cell first")
            wanted = reteach.NominalRequest.checked(daemon.config)  # the position: _select
            daemon.states.handle("nominal", "over 3964R")
            self.reteach = reteach.SerialReteach(daemon, wanted)
        verb, goal = await self.reteach.step(request.pose)
        if verb == "DONE":
            self.reteach = None
            return tg.done(goal)
        return tg.move(checked_goal(goal, daemon.config.control.limits("envelope")))

    # control -------------------------------------------------------------------------------
    async def _correct(self, pose: Any) -> bytes:
        daemon = self.daemon
        if daemon.model is None:
            raise JobFailedError("refused", "no model: train the cell first")
        if blocked := reteach.blocked_correction(daemon):
            raise JobFailedError("retrain", f"control: {blocked}")
        if self.control is None:
            daemon.states.handle("correct", "over 3964R, synchronous")
            controlled = daemon.config.dofs.control or daemon.model.dofs
            self.control = Controller(
                None,
                daemon.hub,
                ControlModel.of(daemon.model, controlled),
                daemon.config,
                daemon.say,
            )
            self.control_started, self.steps = time.monotonic(), 0
        control = self.control
        if time.monotonic() - self.control_started > control.timeout:
            raise JobFailedError(
                "control_failed", f"control: not converged in {control.timeout:g} s"
            )
        s = await control.measure_standing(_pause)  # again while a backlog comes in
        step = control.decide(s)
        verified = None
        while step.converged:  # confirmed by one more measurement, or that one decides
            verified, s = await control.confirm_standing(_pause)
            if verified is not None:
                break
            step = control.decide(s)
        increment = np.zeros(6)
        increment[control.axes] = step.correction
        increment = move_inside(pose, increment, daemon.config.control.limits("envelope"))
        if step.converged or not np.any(np.abs(increment) >= 5e-5):
            self.control = None
            result = control.result(step, self.steps, self.control_started, verified)
            if not step.converged:  # held at the envelope: moving cannot help
                raise JobFailedError(
                    "control_failed", "control: the correction is held at the envelope"
                )
            daemon.control_done(result)
            total = np.zeros(6)
            total[control.axes] = step.total
            return tg.done(total)
        self.steps += 1
        return tg.move(increment)


def _code(event: str) -> str:
    return {
        "link_lost": "LINK",
        "sensor_failed": "SENSOR",
        "control_failed": "CONTROL",
        "identification_failed": "MODEL",
        "refused": "STATE",
        "timeout": "TIMEOUT",
        "retrain": "RETRAIN",
    }.get(event, "ABORT")
