"""The job runner: the one owner of the cell's state machine. It runs the jobs (training,
correction) the robot or the operator asks for, keeps the model they use and make, and
ends every job with a typed ``JobResult``."""

from __future__ import annotations

import asyncio
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import structlog

from vsd.config import CellConfig
from vsd.daemon import reteach
from vsd.daemon.control import Controller, ControlModel
from vsd.daemon.delays import delay_lines, measured_delays
from vsd.daemon.jobs import JobFailedError
from vsd.daemon.learning import ProductionLearning
from vsd.daemon.modelling import check_quality, identify_trace, model_misfit, store_model
from vsd.daemon.resolving import Resolvers
from vsd.daemon.states import CONTROLLING, WORKING, CellStateMachine, TransitionRefusedError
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
        self.config, self.hub, self.storage, self.say = config, hub, storage, say
        self.listeners, self.changed = listeners, changed
        self.link: Any = None  # the daemon's RobotLink, set once it exists
        self.finished: list[Callable[[JobResult], None]] = []  # metrics
        self.transitions: Counter[tuple[str, str, str]] = Counter()
        self.job_counts: Counter[tuple[str, str]] = Counter()
        self.states = CellStateMachine(listeners=[self._on_transition])
        self.model: Any = None
        self.model_problem: str | None = None  # why the stored model is not used
        self.results: list[JobResult] = []  # every finished job's result, oldest first
        self.trace: Any = None
        self.job: asyncio.Task[JobResult] | None = None
        self.retrain: tuple[str, ...] = ()  # signals a re-teach found changed: train first
        self.learning = ProductionLearning(storage.models, say)  # identification.learn
        self.resolvers = Resolvers()  # J without a failed signal, by the configured method

    @property
    def busy(self) -> bool:
        return self.job is not None and not self.job.done()

    # the model ---------------------------------------------------------------------------
    def load_model(self) -> None:
        self.retrain = reteach.stored_retrain(self.storage)
        try:
            model = self.storage.load_model(self.config)
        except ModelUnfitError as exc:  # the cell stays idle and says which part differs
            self.model_problem = str(exc)
            self.say(f"{exc}; the cell needs training")
            return
        except ModelStoreError as exc:
            self.say(f"no model yet ({exc}); the cell needs training")
            return
        self.model = model
        self.resolvers.prepare(model, self.config)
        self.states.handle("model_loaded", f"model version {model.version}")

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
    def request(self, job: str, **options: Any) -> asyncio.Task[JobResult] | None:
        """Start a job ("train", "correct" or "nominal" with ``position`` and ``signals``)
        now; refused (TransitionRefusedError) when the cell's state has no such transition
        or another job runs. None: the link runs it itself (a robot program that drives)."""
        if self.busy:
            raise TransitionRefusedError(f"{job!r} is not possible: a job is running")
        if job in ("correct", "nominal") and self.model is None:
            raise TransitionRefusedError(f"{job!r} is not possible: there is no model yet")
        if job == "correct" and (blocked := reteach.blocked_correction(self)):
            raise TransitionRefusedError(f"'correct' is not possible: {blocked}")
        wanted = (
            reteach.NominalRequest.checked(self.config, **options) if job == "nominal" else None
        )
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
        return result

    def record(
        self, job: str, ok: bool, figures: Mapping[str, Any], duration_s: float | None = None
    ) -> JobResult:
        figures = dict(figures)
        run = figures.pop("run", None)
        result = JobResult.of(job, ok, figures, duration_s)
        self.results.append(result)
        self.job_counts[(job, "ok" if ok else "failed")] += 1
        if job == "correct":
            for listener in self.finished:
                listener(result)
            if run is not None:
                self.storage.store_run(run, bool(result.converged), result.reason)
            if run is not None and result.converged:  # between jobs: the next one uses it
                self.model = self.learning.after_job(self.config, self.model, run) or self.model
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
        self.say(f"job failed: {exc.reason}")

    async def _train(self) -> dict[str, Any]:
        when = new_stamp()
        trace = await train_rsi(
            self.link.motion,
            self.hub,
            self.config,
            self.say,
            lambda count: self.states.handle("nominal_done", f"{count} standstill samples"),
        )
        return await self.finish_training(trace, stamp=when)

    async def finish_training(
        self, trace: Any, *, stop_and_go: bool = False, stamp: str | None = None
    ) -> dict[str, Any]:
        """The trace is in: store it, identify (in an executor), check, keep the model."""
        keep = self.model.trace if self.model else None
        path = self.storage.store_trace(trace, stamp or new_stamp(), keep)
        self.trace = trace
        self.states.handle("training_done", f"trace stored: {path} ({len(trace)} rows)")
        loop = asyncio.get_running_loop()
        result, notes = await loop.run_in_executor(
            None, lambda: identify_trace(trace, self.config, stop_and_go=stop_and_go)
        )
        check_quality(result, self.config)
        delays: dict[
            str, dict[str, Any]
        ] = {}  # a stop-and-go trace has no timing hysteresis to measure
        if not stop_and_go:
            delays = await loop.run_in_executor(None, measured_delays, trace, self.config)
        for line in delay_lines(delays):
            self.say(f"  {line}")
        extra: dict[str, object] | None = {"measured_delay": delays} if delays else None
        self.model = await loop.run_in_executor(
            None, store_model, self.storage.models, result, trace, path, self.config, extra
        )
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
        controlled = self.config.dofs.control or self.model.dofs
        controller = Controller(
            self.link.motion,
            self.hub,
            ControlModel.of(self.model, controlled, self.resolvers.get(self.model, self.config)),
            self.config,
            self.say,
        )
        figures: dict[str, Any] = await controller.run()
        self.states.handle("converged", f"{figures['steps']} steps")
        return figures
