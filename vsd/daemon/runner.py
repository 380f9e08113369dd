"""The job runner: the one owner of the cell's state machine. It runs the jobs (training,
correction) the robot or the operator asks for, keeps the model they use and make, and
ends every job with a typed ``JobResult``."""

from __future__ import annotations

import asyncio
import time
from collections import Counter
from collections.abc import Awaitable, Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import structlog

from vsd.config import CellConfig
from vsd.daemon import reteach
from vsd.daemon.arm import ArmKeeper, landing_play, link_mark
from vsd.daemon.control import Controller, ControlModel
from vsd.daemon.delays import delay_lines, measured_delays, store_aligned, use_delays
from vsd.daemon.jobs import JobFailedError
from vsd.daemon.joint_training import determine_play, fitted_joint_map
from vsd.daemon.learning import ProductionLearning
from vsd.daemon.modelling import check_quality, identify_trace, model_misfit, store_model
from vsd.daemon.resolving import Resolvers
from vsd.daemon.states import (
    CONTROLLING,
    IDLE,
    WORKING,
    CellStateMachine,
    TransitionRefusedError,
)
from vsd.daemon.storage import CellStorage, ModelUnfitError, new_stamp
from vsd.daemon.training import train_rsi
from vsd.logs import bind_context
from vsd.model_store import ModelStoreError

log = structlog.get_logger("vsd")


@dataclass(frozen=True)
class JobResult(Mapping[str, Any]):
    """How a job ended. ``details`` are the job's own figures (a training: trace, samples,
    identification; a correction: steps, estimated_error, total …). Read as a mapping it
    is the JSON the operator socket sends."""

    job: str  # "train" | "correct" | "nominal"
    ok: bool
    converged: bool | None = None  # a correction's outcome (None: a training)
    reason: str = ""
    duration_s: float | None = None
    details: Mapping[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        out = dict(self.details)
        if self.converged is not None:
            out["converged"] = self.converged
        if self.reason:
            out["reason"] = self.reason
        out.update(job=self.job, ok=self.ok)
        if self.duration_s is not None:
            out["duration_s"] = self.duration_s
        return out

    def __getitem__(self, key: str) -> Any:
        return self.as_dict()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.as_dict())

    def __len__(self) -> int:
        return len(self.as_dict())

    @classmethod
    def of(
        cls, job: str, ok: bool, figures: Mapping[str, Any], duration_s: float | None = None
    ) -> JobResult:
        rest = dict(figures)
        converged = rest.pop("converged", None)
        reason = str(rest.pop("reason", ""))
        rest.pop("job", None)
        rest.pop("ok", None)
        return cls(job, ok, converged, reason, duration_s, rest)


class UnknownPositionError(TransitionRefusedError):
    """The robot named a position the cell does not have: refused, nothing moves."""


@dataclass
class Position:
    """One position's own model and storage (a cell without positions has one)."""

    name: str
    number: int
    storage: CellStorage
    model: Any = None
    model_problem: str | None = None  # why its stored model is not used


class JobRunner:
    """``say``: progress for people; ``changed()``: after every transition and job's end
    (the daemon publishes its status then)."""

    def __init__(
        self,
        config: CellConfig,
        hub: Any,
        storage: CellStorage,
        say: Callable[..., None],
        listeners: list[Callable[[Any], object]],
        changed: Callable[[], object] = lambda: None,
    ):
        self.hub, self.say, self.files = hub, say, storage
        self.listeners, self.changed = listeners, changed
        self.positions: dict[str, Position] = {}
        self._derived: tuple[Any, CellConfig] = (None, config)
        self.config = config
        self.unknown_positions = 0  # jobs refused: the robot named no configured position
        self.link: Any = None  # the daemon's RobotLink, set once it exists
        self.finished: list[Callable[[JobResult], None]] = []  # metrics
        self.transitions: Counter[tuple[str, str, str]] = Counter()
        self.job_counts: Counter[tuple[str, str]] = Counter()
        self.position_jobs: Counter[tuple[str, str, str]] = Counter()  # (position, job, result)
        self.states = CellStateMachine(listeners=[self._on_transition])
        self.results: list[JobResult] = []  # every finished job's result, oldest first
        self.trace: Any = None
        self.job: asyncio.Task[JobResult] | None = None
        self.retrain: tuple[str, ...] = ()  # signals a re-teach found changed: train first
        # identification.learn, one per position: each learns from its own jobs, in its store
        self.learnings: dict[str, ProductionLearning] = {}
        self.resolvers = Resolvers()  # J without a failed signal, by the configured method
        self.arm = ArmKeeper()  # the arm behind the motors, across correction jobs

    @property
    def busy(self) -> bool:
        return self.job is not None and not self.job.done()

    # the positions: ``config``, ``model`` and ``storage`` are the selected position's ------
    @property
    def config(self) -> CellConfig:
        """The selected position's configuration (the cell's without ``positions:``)."""
        key = (id(self.cell_config), self.position.name)
        if self._derived[0] != key:
            self._derived = (key, self.cell_config.for_position(self.position.name))
        return self._derived[1]

    @config.setter
    def config(self, config: CellConfig) -> None:
        """The cell's configuration (at start, and a reload): every position's settings from
        it; a position kept keeps its model, a new one has none yet."""
        self.cell_config = config
        self._derived = (None, config)
        old = self.positions
        self.positions = {
            name: Position(
                name,
                config.position_number(name),
                self.files.position(name) if config.positions else self.files,
            )
            for name in config.position_names
        }
        for name, position in self.positions.items():
            if name in old and old[name].storage.directory == position.storage.directory:
                position.model, position.model_problem = old[name].model, old[name].model_problem
        selected = getattr(self, "position", None)
        self.position = self.positions.get(selected.name if selected else "") or next(
            iter(self.positions.values())
        )

    @property
    def model(self) -> Any:
        return self.position.model

    @model.setter
    def model(self, model: Any) -> None:
        self.position.model = model

    @property
    def model_problem(self) -> str | None:
        return self.position.model_problem

    @model_problem.setter
    def model_problem(self, text: str | None) -> None:
        self.position.model_problem = text

    @property
    def storage(self) -> CellStorage:
        return self.position.storage

    def select(self, number: int | None = None, name: str | None = None) -> Position:
        """The position the next job is for, by the robot's number (None, 0: the first) or
        by name; UnknownPositionError (counted, logged) for one the cell does not have."""
        if name is None:
            name = self.cell_config.position_of(number)
        if name not in self.positions:
            self.unknown_positions += 1
            given = name if number is None else number
            log.error("job for an unknown position refused", position=given)
            known = ", ".join(f"{p.name} ({p.number})" for p in self.positions.values())
            raise UnknownPositionError(f"no position {given}; positions: {known}")
        if name != self.position.name:
            if self.states.state in WORKING:
                raise TransitionRefusedError(f"position {name}: a job is running")
            self.position = self.positions[name]
        return self.position

    # the model ---------------------------------------------------------------------------
    def load_model(self) -> None:
        """Every position's last good model from disk."""
        selected = self.position
        loaded = []
        for position in self.positions.values():
            self.position = position
            where = f" of position {position.name}" if self.cell_config.positions else ""
            try:
                self.model = self.storage.load_model(self.config)
            except ModelUnfitError as exc:  # the cell stays idle and says which part differs
                self.model_problem = str(exc)
                self.say(f"{exc}{where}; the cell needs training")
            except ModelStoreError as exc:
                self.say(f"no model{where} yet ({exc}); the cell needs training")
            else:
                loaded.append(f"model version {self.model.version}{where}")
                self.resolvers.prepare(self.model, self.config)
        self.position = selected
        self.retrain = reteach.stored_retrain(self.storage)
        if loaded:
            self.states.handle("model_loaded", ", ".join(loaded))

    def use_model(self, version: int) -> int:
        """Accept or roll back: that stored version is used from the next job on."""
        if self.states.state in WORKING:
            raise TransitionRefusedError(
                f"a model cannot change while {self.states.state}; wait until the job ends"
            )
        misfit = model_misfit(self.storage.models.load(version), self.config)
        if misfit:
            raise TransitionRefusedError(f"model version {version} does not fit: {misfit}")
        self.model = self.storage.models.activate(version)
        self.resolvers.prepare(self.model, self.config)
        self.model_problem = None
        reteach.set_retrain(self, ())
        if self.states.can("model_loaded"):
            self.states.handle("model_loaded", f"model version {version} by the operator")
        self.changed()
        return version

    def _on_transition(self, t: Any) -> None:
        self.transitions[(t.source, t.event, t.target)] += 1
        for listener in self.listeners:
            listener(t)
        log.info("transition", source=t.source, trigger=t.event, target=t.target, reason=t.reason)
        self.say(
            f"  state {t.source} → {t.target} ({t.event}{': ' + t.reason if t.reason else ''})"
        )
        self.changed()

    # jobs --------------------------------------------------------------------------------
    def request(
        self, job: str, position: int | str | None = None, **options: Any
    ) -> asyncio.Task[JobResult] | None:
        """Start a job ("train", "correct" or "nominal" with ``signals``) now, for the
        position the robot names by number (None: the selected one); refused
        (TransitionRefusedError) when the cell's state has no such transition, another job
        runs or there is no such position. None: the link runs it itself (a robot program
        that drives)."""
        if self.busy:
            raise TransitionRefusedError(f"{job!r} is not possible: a job is running")
        if isinstance(position, str):  # the operator names it (vsd ctl nominal POSITION)
            self.select(name=position)
        elif position is not None:
            self.select(position)
        if job in ("correct", "nominal") and self.model is None:
            raise TransitionRefusedError(f"{job!r} is not possible: there is no model yet")
        if job == "correct" and (blocked := reteach.blocked_correction(self)):
            raise TransitionRefusedError(f"'correct' is not possible: {blocked}")
        wanted = (
            reteach.NominalRequest.checked(self.config, **options) if job == "nominal" else None
        )  # the position is selected above: the job re-teaches the selected one
        if self.link.request(job):
            return None
        reason = {"train": "training requested", "nominal": "a nominal re-teach"}
        self.states.handle(job, reason.get(job, "a production cycle"))  # refused with the reason
        self.job = asyncio.create_task(self._run(job, wanted), name=f"job {job}")
        return self.job

    async def _run(self, job: str, wanted: Any = None) -> JobResult:
        bind_context(job=job)  # this task's log lines name the job
        started = time.monotonic()
        try:
            self.link.starting()  # from the correction the robot has now (RSI: a new session)
            if job == "nominal":
                figures = await reteach.run_rsi(self, wanted)
            else:
                figures = await (self._train() if job == "train" else self._correct())
            ok = True
        except JobFailedError as exc:
            self.fail(exc)
            figures, ok = {"converged": False, **exc.figures, "reason": exc.reason}, False
        except Exception as exc:
            log.exception("job crashed", job=job)
            reason = f"{job}: internal error {type(exc).__name__}: {exc}"
            self.fail(JobFailedError("abort", reason))
            figures, ok = {"converged": False, "reason": f"internal error: {exc}"}, False
        result = self.record(job, ok, figures, time.monotonic() - started)
        self.link.finished(ok)
        self.arm.ended(job, ok, link_mark(self.link))  # after the robot was told
        return result

    def record(
        self, job: str, ok: bool, figures: Mapping[str, Any], duration_s: float | None = None
    ) -> JobResult:
        figures = dict(figures)
        figures.setdefault("position", self.position.name)
        run = figures.pop("run", None)
        result = JobResult.of(job, ok, figures, duration_s)
        self.results.append(result)
        self.job_counts[(job, "ok" if ok else "failed")] += 1
        self.position_jobs[(self.position.name, job, "ok" if ok else "failed")] += 1
        if job == "correct":
            for listener in self.finished:
                listener(result)
            if run is not None:
                if self.cell_config.positions:  # `vsd report` names it
                    run = {**run, "position": self.position.name}
                self.storage.store_run(run, bool(result.converged), result.reason)
            if run is not None and result.converged:  # between jobs: the next one uses it
                learning = self.learnings.get(self.position.name)
                if learning is None or learning.store is not self.storage.models:
                    learning = ProductionLearning(self.storage.models, self.say)
                    self.learnings[self.position.name] = learning
                self.model = learning.after_job(self.config, self.model, run) or self.model
        self.changed()
        return result

    def job_failed(self, exc: JobFailedError) -> None:
        """A job driven from elsewhere (3964R) failed: the state and the record."""
        job = exc.job or ("correct" if self.states.state == CONTROLLING else "train")
        self.fail(exc)
        self.record(job, False, {"converged": False, **exc.figures, "reason": exc.reason})

    def control_done(self, figures: Mapping[str, Any]) -> None:
        self.states.handle("converged", f"{figures['steps']} steps")
        self.record("correct", True, figures)

    def training_done(self, figures: Mapping[str, Any]) -> None:
        self.record("train", True, figures)

    def fail(self, exc: JobFailedError) -> None:
        reteach.failed(self, exc)
        event = exc.event
        if event == "timeout":
            event = "control_failed" if self.states.state == CONTROLLING else "abort"
        if not self.states.can(event):
            event = "abort"
        if self.states.can(event):  # a job refused before it began changes no state
            self.states.handle(event, exc.reason)
        models = any(p.model for p in self.positions.values())
        if self.cell_config.positions and self.states.state == IDLE and models:
            self.states.handle("model_loaded", "another position's model")  # still ready
        self.say(f"job failed: {exc.reason}")

    async def _train(self) -> dict[str, Any]:
        when = new_stamp()
        use_delays(self.hub, None, self.config)  # a training pairs with the configured ones
        run = await train_rsi(
            self.link.motion,
            self.hub,
            self.config,
            self.say,
            lambda count: self.states.handle("nominal_done", f"{count} standstill samples"),
        )
        fit = fitted_joint_map(run.poses, run.axes, self.config, self.say)
        play = None
        if fit is not None:  # after the identification: the sensors then show the arm
            robot, hub, config = self.link.motion, self.hub, self.config

            async def play(model: tuple[list[str], Any, Any]) -> dict[str, Any]:
                return await determine_play(robot, hub, config, fit, model, self.say)

        return await self.finish_training(run.trace, stamp=when, joint_play=play)

    async def finish_training(
        self,
        trace: Any,
        *,
        stop_and_go: bool = False,
        stamp: str | None = None,
        joint_play: Callable[[tuple[list[str], Any, Any]], Awaitable[dict[str, Any]]] | None = None,
    ) -> dict[str, Any]:
        """The trace is in: store it, identify (in an executor), check, determine the joint
        play (``joint_play``, given the identified DOFs, J and s0; RSI only), keep the
        model."""
        keep = self.model.trace if self.model else None
        if self.cell_config.positions:  # the trace file and `vsd report` name it
            trace.metadata["position"] = self.position.name
        path = self.storage.store_trace(trace, stamp or new_stamp(), keep)
        self.trace = trace
        self.states.handle("training_done", f"trace stored: {path} ({len(trace)} rows)")
        loop = asyncio.get_running_loop()
        result, notes = await loop.run_in_executor(
            None, lambda: identify_trace(trace, self.config, stop_and_go=stop_and_go)
        )
        check_quality(result, self.config, notes)
        record = {}
        if joint_play is not None:
            record = await joint_play((list(result.dofs), result.J, trace.s0))
        delays: dict[
            str, dict[str, Any]
        ] = {}  # a stop-and-go trace has no timing hysteresis to measure
        if not stop_and_go:
            delays = await loop.run_in_executor(None, measured_delays, trace, self.config)
        for line in delay_lines(delays):
            self.say(f"  {line}")
        extra: dict[str, object] | None = {"measured_delay": delays} if delays else None
        self.model = await loop.run_in_executor(
            None, store_model, self.storage.models, result, trace, path, self.config, extra, record
        )
        if delays:  # the next version paired with the measured delays (vsd.daemon.delays)
            args = (self.storage.models, trace, path, self.config, delays, result, self.model)
            found = await loop.run_in_executor(None, store_aligned, *args)
            for line in found[3]:
                self.say(f"  {line}")
            if found[0] is not None:
                self.model, result, trace = found[0], found[1], found[2]
        self.model_problem = None
        reteach.set_retrain(self, ())
        self.resolvers.prepare(self.model, self.config, trace)
        self.states.handle(
            "identified",
            f"model version {self.model.version}: COD {np.round(result.cod, 4).tolist()}, "
            f"κ {result.condition:.3g}; {notes[-1]}",
        )
        return {
            "trace": str(path),
            "samples": len(trace),
            "identification": {
                "method": result.method,
                "dofs": list(result.dofs),
                "signals": list(result.signals),
                "cod": [float(c) for c in result.cod],
                "cod_total": float(result.cod_total),
                "condition": float(result.condition),
                "notes": notes,
            },
        }

    async def _correct(self) -> dict[str, Any]:
        use_delays(self.hub, self.model, self.config)  # an aligned model's measured delays
        controlled = self.config.dofs.control or self.model.dofs
        play = landing_play(self.model, self.config.control)
        controller = Controller(
            self.link.motion,
            self.hub,
            ControlModel.of(self.model, controlled, self.resolvers.get(self.model, self.config)),
            self.config,
            self.say,
            arm=self.arm.for_job(play, controlled, self.position.name, link_mark(self.link)),
        )
        try:
            figures: dict[str, Any] = await controller.run()
        except JobFailedError as exc:  # its steps are stored as a converged job's are
            exc.figures.setdefault("run", controller.run_so_far())
            raise
        self.states.handle("converged", f"{figures['steps']} steps")
        return figures
