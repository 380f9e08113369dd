"""The cell daemon: one cell from its YAML, on one asyncio loop.

It starts the sensor drivers (their samples feed the signal hub) and the robot link,
loads the last good model, then serves jobs — from the robot (the RSI job input; see
``rsi_robot``) or from the operator interface (``request``) — through the state machine.
Every transition is logged with its reason and counted. A job's failure leaves a defined
state: the link holds still on its own (no fresh target: zero increments or the held
total), a lost link or an unobservable DOF puts the cell in ``fault`` until the link and
the signals are back.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections import Counter
from pathlib import Path

import numpy as np
import structlog

from drivers.sensor import driver_class
from drivers.serial3964.link import RobotChannel
from vsd.cell.states import (
    CONTROLLING,
    FAULT,
    WORKING,
    CellStateMachine,
    TransitionRefusedError,
)
from vsd.config import CellConfig
from vsd.daemon import rsi_robot
from vsd.daemon.control import Controller, ControlModel
from vsd.daemon.jobs import JobFailedError
from vsd.daemon.modelling import check_quality, identify_trace, model_misfit, store_model
from vsd.daemon.serial_jobs import SerialJobs, serial_link
from vsd.daemon.signals import SignalHub
from vsd.daemon.training import train_rsi
from vsd.logs import bind_context
from vsd.model_store import ModelStore, ModelStoreError
from vsd.ops.metrics import Metrics
from vsd.trace_csv import atomic_write_text, write_trace

log = structlog.get_logger("vsd")
POLL = 0.01  # s between looks at the robot's job request
FRESH = 0.5  # s: a signal with nothing newer is stale (fault recovery waits for all)


class CellDaemon:
    def __init__(self, config: CellConfig, *, say=print, rsi_port: int | None = None):
        self.config, self._say = config, say
        self.progress: list = []  # called with every progress text (the operator socket)
        self.storage = Path(config.storage.directory)
        self.store = ModelStore(self.storage / "models")
        delays = {name: spec.delay for name, spec in config.signals.items()}
        self.hub = SignalHub(config.signals, delays)
        self.drivers = _drivers(config)
        for driver in self.drivers:
            self.hub.attach(driver)
        robot = config.robot
        self.link_kind = "3964r" if robot.link == "3964r" else f"rsi-{robot.settings.transport}"
        self.robot = None  # RSI: the link process; 3964R: the serial line and its jobs
        self.serial = None
        if robot.rsi is not None:
            self.robot = rsi_robot.RsiRobot(
                rsi_robot.link_config(robot.rsi, config.control, rsi_port)
            )
        else:
            self.serial = SerialJobs(self, config.training.points)
        self.serial_link = None
        self.transitions: Counter = Counter()
        self.job_counts: Counter = Counter()  # (job, "ok" | "failed") → count
        self.reloads: Counter = Counter()  # "applied" | "refused" → count
        self.listeners: list = []  # called with each transition (STATUS=, the socket …)
        self.metrics = Metrics(self)
        self.states = CellStateMachine(listeners=[self._on_transition])
        self.model = None
        self.model_problem: str | None = None  # why the stored model is not used
        self.results: list[dict] = []  # every finished job's result, oldest first
        self.trace = None
        self._tasks: list[asyncio.Task] = []
        self._job: asyncio.Task | None = None
        self._latched = 0  # DONE or FAILED until the robot takes its job request back

    # lifecycle -----------------------------------------------------------------------
    async def __aenter__(self) -> CellDaemon:
        loop = asyncio.get_running_loop()
        self._tasks = [asyncio.create_task(d.run(), name=f"sensor {d.name}") for d in self.drivers]
        self._load_model()
        try:
            await self._start_link(loop)
        except BaseException:  # the link cannot start: leave nothing running behind
            await self.__aexit__(None, None, None)
            raise
        return self

    async def _start_link(self, loop) -> None:
        if self.robot is not None:
            start = loop.run_in_executor(None, self.robot.start)
            try:
                await asyncio.shield(start)
            except asyncio.CancelledError:
                # the start goes on in its thread: let it end, so that close() finds it whole
                with contextlib.suppress(Exception):
                    await start
                raise
            self.say(f"robot link {self.robot.kind} on port {self.robot.port}")
            self._tasks.append(asyncio.create_task(self._serve(), name="jobs"))
            self._tasks.append(
                asyncio.create_task(self.metrics.sample_latencies(), name="latencies")
            )
        else:
            self.serial_link = await self._open_serial()
            self.say(f"robot link 3964R on {self.config.robot.settings.port}")
            channel = RobotChannel(self.serial_link)
            self._tasks.append(asyncio.create_task(self._serve(), name="recovery"))
            self._tasks.append(asyncio.create_task(self.serial.serve(channel), name="jobs"))

    async def _open_serial(self):
        link = serial_link(self.config.robot.settings)
        await link.__aenter__()
        return link

    async def __aexit__(self, *exc) -> None:
        tasks = [*self._tasks, *([self._job] if self._job else [])]
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        if self.robot is not None:
            await asyncio.get_running_loop().run_in_executor(None, self.robot.close)
        if self.serial_link is not None:
            await self.serial_link.__aexit__(None, None, None)
        self.metrics.close()

    def say(self, text: str, fraction: float | None = None) -> None:
        """Progress for people: printed, and sent to every follower (``fraction``: how
        much of the job is done, for a progress bar)."""
        self._say(text)
        for listener in list(self.progress):
            listener({"text": text, "fraction": fraction})

    def link_up(self) -> bool:
        if self.robot is not None:
            return self.robot.link.alive and self.robot.linked
        return self.serial_link is not None and not self.serial_link.port_down

    def use_model(self, version: int) -> int:
        """Accept or roll back: that stored version is used from the next job on."""
        if self.states.state in WORKING:
            raise TransitionRefusedError(
                f"a model cannot change while {self.states.state}; wait until the job ends"
            )
        misfit = model_misfit(self.store.load(version), self.config)
        if misfit:
            raise TransitionRefusedError(f"model version {version} does not fit: {misfit}")
        self.model = self.store.activate(version)
        self.model_problem = None
        if self.states.can("model_loaded"):
            self.states.handle("model_loaded", f"model version {version} by the operator")
        return version

    def _retain_traces(self, newest: Path) -> None:
        """Old traces go: beyond ``keep_traces`` or older than ``keep_days`` — never the
        newest, nor one a stored model names (the model's trace reference stays valid)."""
        storage = self.config.storage
        keep = {str(newest)} | {str(self.model.trace)} if self.model else {str(newest)}
        traces = sorted(newest.parent.glob("training-*.csv"), key=lambda p: p.stat().st_mtime)
        cutoff = time.time() - storage.keep_days * 86400
        excess = len(traces) - storage.keep_traces
        for index, path in enumerate(traces):
            if str(path) in keep:
                continue
            if index < excess or path.stat().st_mtime < cutoff:
                path.unlink(missing_ok=True)
                log.info("trace removed (retention)", trace=str(path))

    def _load_model(self) -> None:
        removed = self.store.clean()
        if removed:
            log.warning("interrupted model saves cleaned up", files=removed)
        try:
            model = self.store.load()
        except ModelStoreError as exc:
            self.say(f"no model yet ({exc}); the cell needs training")
            return
        misfit = model_misfit(model, self.config)
        if misfit:  # the cell stays idle: a model of another configuration moves wrongly
            self.model_problem = f"model version {model.version} not used: {misfit}"
            log.warning("model does not fit the configuration", version=model.version, why=misfit)
            self.say(f"{self.model_problem}; the cell needs training")
            return
        self.model = model
        self.states.handle("model_loaded", f"model version {self.model.version}")

    def _on_transition(self, t) -> None:
        self.transitions[(t.source, t.event, t.target)] += 1
        for listener in self.listeners:
            listener(t)
        log.info("transition", source=t.source, trigger=t.event, target=t.target, reason=t.reason)
        self.say(
            f"  state {t.source} → {t.target} ({t.event}{': ' + t.reason if t.reason else ''})"
        )

    # jobs ------------------------------------------------------------------------------
    def request(self, job: str) -> asyncio.Task:
        """Start a job ("train" or "correct") now; refused (TransitionRefusedError) when
        the cell's state has no such transition or another job runs."""
        if self._job is not None and not self._job.done():
            raise TransitionRefusedError(f"{job!r} is not possible: a job is running")
        if job == "correct" and self.model is None:
            raise TransitionRefusedError("'correct' is not possible: there is no model yet")
        if self.serial is not None:  # the robot program drives: it trains on its next run
            if job != "train":
                raise TransitionRefusedError(f"over 3964R the robot program runs {job!r} itself")
            self.serial.train_requested = True
            return None
        reason = "training requested" if job == "train" else "a production cycle"
        self.states.handle(job, reason)  # refused here, with the possible events
        self._job = asyncio.create_task(self._run_job(job), name=f"job {job}")
        return self._job

    async def _run_job(self, job: str) -> dict:
        bind_context(job=job)  # this task's log lines name the job
        started = time.monotonic()
        try:
            result = await (self._train() if job == "train" else self._correct())
            ok = True
        except JobFailedError as exc:
            self._fail(exc)
            result, ok = {"converged": False, "reason": exc.reason}, False
        except Exception as exc:
            log.exception("job crashed", job=job)
            reason = f"{job}: internal error {type(exc).__name__}: {exc}"
            self._fail(JobFailedError("abort", reason))
            result, ok = {"converged": False, "reason": f"internal error: {exc}"}, False
        result.update(job=job, ok=ok, duration_s=time.monotonic() - started)
        self._record(result)
        self._latched = rsi_robot.DONE if ok else rsi_robot.FAILED
        return result

    def _record(self, result: dict) -> None:
        self.results.append(result)
        job = result.get("job", "job")
        self.job_counts[(job, "ok" if result.get("ok") else "failed")] += 1
        if job == "correct":
            self.metrics.control_finished(result, self.controlled_dofs())
            self._store_run(result)

    def _store_run(self, result: dict) -> None:
        """A correction job's steps, for `vsd report --control` (kept like the traces)."""
        run = result.pop("run", None)
        if run is None:
            return
        folder = self.storage / "controls"
        record = {**run, "converged": result.get("converged"), "reason": result.get("reason")}
        path = folder / f"control-{_stamp()}.json"
        try:
            atomic_write_text(path, json.dumps(record) + "\n")
        except OSError as exc:
            log.error("control run not stored", path=str(path), error=str(exc))
            return
        runs = sorted(folder.glob("control-*.json"))
        for old in runs[: max(0, len(runs) - self.config.storage.keep_traces * 10)]:
            old.unlink(missing_ok=True)

    def controlled_dofs(self) -> list:
        return list(self.config.dofs.controlled)

    def job_failed(self, exc: JobFailedError) -> None:
        """A job driven from elsewhere (3964R) failed: the state and the record."""
        job = "correct" if self.states.state == CONTROLLING else "train"
        self._fail(exc)
        self._record({"job": job, "ok": False, "converged": False, "reason": exc.reason})

    def control_done(self, result: dict) -> None:
        self.states.handle("converged", f"{result['steps']} steps")
        self._record({**result, "job": "correct", "ok": True})

    def training_done(self, result: dict) -> None:
        self._record({**result, "job": "train", "ok": True})

    # configuration reload (SIGHUP) -----------------------------------------------------------
    def reload(self, config: CellConfig) -> str:
        """Take a new, validated configuration between jobs. What can change in place:
        control, identification, training, the signals' sample delays, the sensors (their
        drivers are replaced); a change of the robot link or the signals needs a restart and
        is refused (the running one stays)."""
        if (self._job is not None and not self._job.done()) or self.states.state in WORKING:
            self.reloads["refused"] += 1
            return "refused: a job is running; reload again when the cell is ready"
        fixed = (
            "robot",
            "signals",
            "control_signals",
            "dofs",
            "storage",
            "metrics",
            "operator",
        )
        changed = [k for k in fixed if getattr(config, k) != getattr(self.config, k)]
        if changed == ["signals"] and _without_delays(config) == _without_delays(self.config):
            changed = []  # only the sample delays: the hub takes them from the next sample on
        if changed:
            self.reloads["refused"] += 1
            return f"refused: {', '.join(changed)} changed; restart the service for that"
        if config.sensors != self.config.sensors:
            try:
                drivers = _drivers(config)
            except Exception as exc:  # the running drivers stay
                self.reloads["refused"] += 1
                return f"refused: the new sensors cannot be set up ({type(exc).__name__}: {exc})"
            self._replace_drivers(drivers)
        self.hub.delays.update({name: s.delay for name, s in config.signals.items()})
        self.config = config
        self.reloads["applied"] += 1
        misfit = model_misfit(self.model, self.config) if self.model else None
        if misfit:  # its J still holds (same signals, C, DOFs), but it is not what a restart uses
            log.warning("the model in use does not fit the new configuration", why=misfit)
            return f"applied; the model in use no longer fits ({misfit}): train the cell"
        return "applied"

    def _replace_drivers(self, drivers: list) -> None:
        """The old sensor drivers stop (their tasks end on their own), the new ones feed the
        same signals; between jobs, so nothing waits for a sample meanwhile."""
        running = bool(self._tasks)
        for task in [t for t in self._tasks if t.get_name().startswith("sensor ")]:
            task.cancel()
            self._tasks.remove(task)
        self.drivers = drivers
        for driver in drivers:
            self.hub.attach(driver)
            if running:
                self._tasks.append(asyncio.create_task(driver.run(), name=f"sensor {driver.name}"))
        log.info("sensors replaced (reload)", sensors=[d.name for d in drivers])

    def _fail(self, exc: JobFailedError) -> None:
        event = exc.event
        if event == "timeout":
            event = "control_failed" if self.states.state == CONTROLLING else "abort"
        if not self.states.can(event):
            event = "abort"
        if self.states.can(event):  # a job refused before it began changes no state
            self.states.handle(event, exc.reason)
        self.say(f"job failed: {exc.reason}")

    async def _train(self) -> dict:
        stamp = _stamp()
        trace = await train_rsi(
            self.robot,
            self.hub,
            self.config,
            self.say,
            lambda count: self.states.handle("nominal_done", f"{count} standstill samples"),
        )
        return await self.finish_training(trace, stamp=stamp)

    async def finish_training(self, trace, *, stop_and_go: bool = False, stamp=None) -> dict:
        """The trace is in: store it, identify (in an executor), check, keep the model."""
        stamp = stamp or _stamp()
        path = self.storage / "traces" / f"training-{stamp}.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_trace(trace, path)
        self._retain_traces(path)
        self.trace = trace
        self.states.handle("training_done", f"trace stored: {path} ({len(trace)} rows)")
        loop = asyncio.get_running_loop()
        result, notes = await loop.run_in_executor(
            None, lambda: identify_trace(trace, self.config, stop_and_go=stop_and_go)
        )
        check_quality(result, self.config)
        self.model = await loop.run_in_executor(
            None, store_model, self.store, result, trace, path, self.config
        )
        self.model_problem = None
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

    async def _correct(self) -> dict:
        controlled = self.config.dofs.control or self.model.dofs
        controller = Controller(
            self.robot, self.hub, ControlModel.of(self.model, controlled), self.config, self.say
        )
        result = await controller.run()
        self.states.handle("converged", f"{result['steps']} steps")
        return result

    # the loop ----------------------------------------------------------------------------
    async def _serve(self) -> None:
        while True:
            await asyncio.sleep(POLL)
            try:
                if self.robot is not None:  # RSI: the job input; 3964R: the program asks
                    self._serve_robot()
                self._recover()
                self._log_health()
            except Exception as exc:  # the loop must outlive any one look, and its log
                with contextlib.suppress(Exception):
                    log.exception("job loop", error=str(exc))

    def _serve_robot(self) -> None:
        busy = self._job is not None and not self._job.done()
        if self._latched and self.robot.job_cleared():
            self._latched = 0
        job = self.robot.job()
        if job and not busy and not self._latched:
            try:
                self.request(job)
                busy = True
            except TransitionRefusedError as exc:
                self.say(f"robot asked for {job}: refused ({exc})")
                self._latched = rsi_robot.FAILED
        bits = (rsi_robot.READY if self.states.has_model else 0) | self._latched
        bits |= rsi_robot.BUSY if busy else 0
        self.robot.report(bits, self.states.state)

    def _log_health(self) -> None:
        """Warnings for what is wrong right now, at most once per 10 s each (the limiter)."""
        for driver in self.drivers:
            if driver.health != "streaming":
                log.warning(
                    "sensor not streaming",
                    sensor=driver.name,
                    health=str(driver.health),
                    error=driver.counters.last_error,
                    repeat_key=driver.name,
                )
        if self.robot is not None and not self.robot.linked:
            log.warning("robot link down", link=self.link_kind, repeat_key="link")

    def _recover(self) -> None:
        """Out of fault once the cause is gone: the link is up and every signal has sent a
        valid value since the fault began."""
        if self.states.state != FAULT or not self.link_up():
            return
        since = self.states.history[-1].at
        _, times, _ = self.hub.latest(time.monotonic(), FRESH)
        if np.any(times <= since):
            return
        if self.robot is not None:
            self.robot.resync()
        self.states.handle("recovered", "the robot link and every signal are back")


def _without_delays(config: CellConfig) -> dict:
    return {n: s.model_copy(update={"delay": 0.0}) for n, s in config.signals.items()}


def _drivers(config: CellConfig) -> list:
    """One driver per configured sensor (not started)."""
    return [driver_class(s.kind)(name, **s.settings()) for name, s in config.sensors.items()]


def _stamp() -> str:
    """A trace's name: local time to the millisecond (two trainings never share one)."""
    now = time.time()
    return time.strftime("%Y%m%d-%H%M%S", time.localtime(now)) + f"-{int(now * 1000) % 1000:03d}"
