"""The cell daemon: one cell from its YAML, on one asyncio loop — lifecycle and wiring.

It starts the sensor drivers (their samples feed the signal hub) and the robot link (a
``RobotLink`` from ``vsd.daemon.links``, whichever kind the cell file names), loads the
last good model, then looks at the robot's job requests, the fault recovery and the
health. The jobs and the state machine are the ``JobRunner``'s; what is kept on disk is
``CellStorage``'s; what operators see is the ``CellStatus`` the daemon publishes after
every change. A job's failure leaves a defined state: the link holds still on its own
(no fresh target: zero increments or the held total), a lost link or an unobservable DOF
puts the cell in ``fault`` until the link and the signals are back.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import structlog

from drivers.sensor import TickPause, driver_class
from vsd.config import CellConfig
from vsd.daemon.health_log import LINK, SENSOR, Growth, HealthLog
from vsd.daemon.links import LinkStartError, RobotLink, open_link
from vsd.daemon.reload import delays, plan, refit
from vsd.daemon.runner import JobResult, JobRunner
from vsd.daemon.signals import SignalHub
from vsd.daemon.states import FAULT, WORKING, CellStateMachine, Transition, TransitionRefusedError
from vsd.daemon.status import CellStatus, snapshot
from vsd.daemon.storage import CellStorage
from vsd.model_store import ModelStore

log = structlog.get_logger("vsd")
POLL = 0.01  # s between looks at the robot's job request while a job runs
# the same while the cell waits for a job, at the ticks of the sensors' idle reads (one
# wake-up for all); a job request is taken as soon as the link says it came (RSI: the link
# process tells), and a job that starts paces the drivers at once, not at the next look
IDLE_LOOK = 0.1
FRESH = 0.5  # s: a signal with nothing newer is stale (fault recovery waits for all)
PUBLISH = 0.25  # s between status snapshots for the counters (changes publish at once)
HEALTH = 0.1  # s between looks at the parts' health for the log
# s a stop waits for its tasks to end once cancelled: a task stuck in a call that swallowed
# the cancellation is named and left behind, so the link is still closed and the stop ends
STOP_WAIT = 10.0

__all__ = ["CellDaemon", "JobResult"]


class CellObserver(Protocol):
    """What watches the daemon from above (``vsd.ops.metrics.Metrics``): the daemon hands it
    the status snapshot and tells it of each finished job; it never imports it (imports
    point down)."""

    def control_finished(self, result: JobResult, controlled: list[str]) -> None: ...

    async def sample_latencies(self, link: RobotLink) -> None: ...

    def close(self) -> None: ...


class _Unobserved:
    """No metrics (tests, tools): the jobs run the same."""

    def control_finished(self, result: JobResult, controlled: list[str]) -> None:
        pass

    async def sample_latencies(self, link: RobotLink) -> None:
        await asyncio.Event().wait()  # nothing to sample; ends when cancelled

    def close(self) -> None:
        pass


class CellDaemon:
    def __init__(
        self,
        config: CellConfig,
        *,
        say: Callable[[str], object] = print,
        rsi_port: int | None = None,
        metrics: Callable[[Callable[[], CellStatus]], CellObserver] | None = None,
    ):
        self.config, self._say = config, say
        self.progress: list[Callable[[dict[str, Any]], object]] = []  # progress texts (the socket)
        self.listeners: list[Callable[[Transition], object]] = []  # each transition (STATUS= …)
        self.files = CellStorage(config.storage)
        self.hub = SignalHub(config.signals, delays(config))
        self.drivers = _drivers(config)
        for driver in self.drivers:
            self.hub.attach(driver)
        self.reloads: Counter[str] = Counter()  # "applied" | "refused" | "rolled_back" → count
        self._reloading = False  # a reload swaps the link or the sensors: no job begins
        self.runner = JobRunner(config, self.hub, self.files, self.say, self.listeners)
        self._link_options = {"rsi_port": rsi_port}
        self.link: RobotLink = open_link(config, self.runner, **self._link_options)
        self.link.listen(self._robot_asked)
        self.runner.link = self.link
        self._asked = False  # the link said the robot's request changed since the last look
        self._idle = TickPause()  # the idle loop's pause
        self.status: CellStatus = snapshot(self)
        self._paced: tuple[bool, int] | None = None  # what the drivers were last told
        self.runner.changed = self._changed
        # ``metrics(snapshot)``: e.g. vsd.ops.metrics.Metrics; scrapes run in their own thread
        self.metrics = metrics(lambda: self.status) if metrics else _Unobserved()
        self.runner.finished.append(lambda r: self.metrics.control_finished(r, self.controlled))
        self._tasks: list[asyncio.Task[Any]] = []
        self._published = 0.0
        self._health = HealthLog()
        self._growth = Growth()

    def _changed(self) -> None:
        """After every transition and job's end: the drivers told at once whether a job
        runs (a job wants its values now, not at the loop's next look), the status
        published."""
        self._paced = self._pace(self._paced)
        self.publish()

    def publish(self) -> CellStatus:
        """A new status snapshot, for everyone who reads it (and returned)."""
        self.status = snapshot(self)
        self._published = time.monotonic()
        return self.status

    # lifecycle -----------------------------------------------------------------------
    async def __aenter__(self) -> CellDaemon:
        self._tasks = [asyncio.create_task(d.run(), name=f"sensor {d.name}") for d in self.drivers]
        self.runner.load_model()
        try:
            self.say(await self.link.start())
        except BaseException:  # the link cannot start: leave nothing running behind
            await self.__aexit__(None, None, None)
            raise
        self._tasks.append(asyncio.create_task(self._serve(), name="loop"))
        self._tasks += self._link_tasks()
        self.publish()
        return self

    def _link_tasks(self) -> list[asyncio.Task[Any]]:
        link = self.link
        latencies = asyncio.create_task(self.metrics.sample_latencies(link), name="link latencies")
        return [latencies, *(asyncio.create_task(c, name="link jobs") for c in link.tasks())]

    async def __aexit__(self, *exc: object) -> None:
        job = self.runner.job
        tasks = [*self._tasks, *([job] if job else [])]
        for task in tasks:
            task.cancel()
        if tasks:
            _, pending = await asyncio.wait(tasks, timeout=STOP_WAIT)
            for task in tasks:
                if task in pending:
                    log.error("a task did not end when cancelled", task=task.get_name())
                elif not task.cancelled() and task.exception() is not None:
                    log.error(
                        "a task ended with an error",
                        task=task.get_name(),
                        error=repr(task.exception()),
                    )
        await self.link.close()
        self.metrics.close()

    def say(self, text: str, fraction: float | None = None) -> None:
        """Progress for people: printed, and sent to every follower (``fraction``: how
        much of the job is done, for a progress bar)."""
        self._say(text)
        for listener in list(self.progress):
            listener({"text": text, "fraction": fraction})

    # what the operator asks (the socket, the CLI) ----------------------------------------
    def request(self, job: str, **options: Any) -> asyncio.Task[JobResult] | None:
        if self._reloading:
            raise TransitionRefusedError(f"{job!r} is not possible: a reload is under way")
        return self.runner.request(job, **options)

    def use_model(self, version: int) -> int:
        return self.runner.use_model(version)

    @property
    def controlled(self) -> list[str]:
        return list(self.config.dofs.controlled)

    # configuration reload (SIGHUP) -----------------------------------------------------------
    async def reload(self, config: CellConfig) -> str:
        """Take a new, validated configuration between jobs (a running job refuses it).
        Everything but the storage, metrics and operator sections can change: a changed
        robot link (or what its process enforces) is closed and the new one started, changed
        sensors or signals get new drivers; no job begins meanwhile. A new link that cannot
        start rolls back: the old one runs again and the old configuration stays. A model
        the new signals, control signals or DOFs do not fit is no longer used."""
        if self._reloading:
            self.reloads["refused"] += 1
            return "refused: another reload is under way"
        self._reloading = True
        try:
            return await self._reload(config)
        finally:
            self._reloading = False
            self.publish()

    async def _reload(self, config: CellConfig) -> str:
        if self.runner.busy or self.runner.states.state in WORKING:
            self.reloads["refused"] += 1
            return "refused: a job is running; reload again when the cell is ready"
        changed = plan(self.config, config, type(self.link))
        if changed.refused:
            self.reloads["refused"] += 1
            return f"refused: {changed.refused}"
        drivers, hub = None, None
        if changed.sensors:
            try:
                drivers = _drivers(config)
                hub = SignalHub(config.signals, delays(config)) if changed.signals else None
            except Exception as exc:  # the running drivers stay
                self.reloads["refused"] += 1
                return f"refused: the new sensors cannot be set up ({type(exc).__name__}: {exc})"
        if changed.link and (problem := await self._swap_link(config)):
            self.reloads["rolled_back"] += 1
            log.error("reload rolled back: the running configuration stays", why=problem)
            return f"refused: {problem}"
        if drivers is not None:
            self._replace_drivers(drivers, hub)
        self.hub.delays.update(delays(config))
        self.config = self.runner.config = config
        self.reloads["applied"] += 1
        return refit(self.runner, config, changed)

    async def _swap_link(self, config: CellConfig) -> str | None:
        """Close the running link and start the one ``config`` names. None when it runs;
        else why not, after the old link (made again from the running configuration) has
        started again."""
        for task in [t for t in self._tasks if t.get_name().startswith("link ")]:
            task.cancel()
            self._tasks.remove(task)
            with contextlib.suppress(asyncio.CancelledError):
                await task
        await self.link.close()
        log.info("robot link closed (reload)", link=self.link.kind)
        # the next link counts its restarts and losses from zero: the tracker's key would
        # match, though the arm behind it is not known (another robot, or moved meanwhile)
        self.runner.arm.forget()
        try:
            self.say(await self._open_link(config))
            return None
        except (LinkStartError, OSError) as exc:
            problem = f"the new robot link cannot start ({exc})"
        try:
            self.say(await self._open_link(self.config))
            return f"{problem}; the old one runs again"
        except (LinkStartError, OSError) as exc:  # its port went meanwhile: no link now
            return f"{problem}, nor the old one ({exc}): no robot link until a restart"

    async def _open_link(self, config: CellConfig) -> str:
        link = open_link(config, self.runner, **self._link_options)
        link.listen(self._robot_asked)
        self.link = self.runner.link = link
        try:
            line = await link.start()
        except BaseException:
            await link.close()
            raise
        self._tasks += self._link_tasks()
        return line

    def _replace_drivers(self, drivers: list[Any], hub: SignalHub | None) -> None:
        """The old sensor drivers stop (their tasks end on their own), the new ones feed the
        signals (a new hub when the signals changed); between jobs, so nothing waits for a
        sample meanwhile."""
        running = bool(self._tasks)
        for task in [t for t in self._tasks if t.get_name().startswith("sensor ")]:
            task.cancel()
            self._tasks.remove(task)
        if hub is not None:
            self.hub = self.runner.hub = hub
        self.drivers = drivers
        for driver in drivers:
            self.hub.attach(driver)
            if running:
                self._tasks.append(asyncio.create_task(driver.run(), name=f"sensor {driver.name}"))
        log.info("sensors replaced (reload)", sensors=[d.name for d in drivers])

    # the loop ----------------------------------------------------------------------------
    async def _serve(self) -> None:
        looked = 0.0
        while True:
            await self._pause(self._paced is None or self._paced[0])
            self._asked = False  # this look takes what the robot asks for now
            if self._reloading:  # the link may be half swapped: no job request is taken
                continue
            try:
                self.link.poll(self.runner)  # what the robot asks for (RSI's job input)
                self._recover()
                now = time.monotonic()
                # log lines only: the jobs watch their own parts (a tenth of slack: an idle
                # look at a tick may wake a little earlier after the tick than the last one)
                if now - looked >= 0.9 * HEALTH:
                    looked = now
                    self._log_health()
                self._paced = self._pace(self._paced)
                if now - self._published >= PUBLISH:
                    self.publish()
            except Exception as exc:  # the loop must outlive any one look, and its log
                with contextlib.suppress(Exception):
                    log.exception("job loop", error=str(exc))

    async def _pause(self, working: bool) -> None:
        """Until the loop's next look: POLL while a job runs; while the cell waits, until the
        next tick of IDLE_LOOK, or until the link says the robot asked (``_robot_asked``)."""
        if working:
            await asyncio.sleep(POLL)
            return
        if not self._asked:  # else it came while the loop was looking
            await self._idle.until_tick(IDLE_LOOK)

    def _robot_asked(self) -> None:
        """The link: the robot's job request may have changed. A waiting loop looks now, a
        looking one once more."""
        self._asked = True
        self._idle.end()

    def _pace(self, paced: tuple[bool, int] | None) -> tuple[bool, int]:
        """Tell the drivers whether a job runs (they read less often while the cell waits);
        again for drivers a reload put in."""
        key = (self.runner.busy or self.runner.states.state in WORKING, id(self.drivers))
        if key != paced:
            for driver in self.drivers:
                driver.pace(key[0])
            self.hub.pace(key[0])
        return key

    def _log_health(self) -> None:
        """Info while a part is awaited, a warning when one that worked stops (HealthLog)."""
        now = time.monotonic()
        for driver in self.drivers:
            line = self._health.look(driver.name, driver.health == "streaming", now, SENSOR)
            if line is not None:
                getattr(log, line.level)(
                    line.event,
                    sensor=driver.name,
                    health=str(driver.health),
                    error=driver.counters.last_error,
                    repeat_key=driver.name,
                )
        # RSI off between jobs (after the job's Stop) is the robot program's way, no fault
        line = self._health.look("link", self.link.linked or self.link.resting, now, LINK)
        if line is not None:
            getattr(log, line.level)(line.event, link=self.link.kind, repeat_key="link")
        link = self.status.link  # its counters change with each snapshot, not every look
        if more := self._growth.grew("foreign", link.foreign, now):
            log.warning(
                "datagrams from another sender than the robot's session (never answered)",
                link=link.kind,
                new=more,
                total=link.foreign,
            )
        if more := self._growth.grew("session_moves", link.session_moves, now):
            log.warning(
                "the robot's RSI session came back from another address or port",
                link=link.kind,
                new=more,
                total=link.session_moves,
            )

    def _recover(self) -> None:
        """Out of fault once the cause is gone: the link is up and every signal has sent a
        valid value since the fault began."""
        states = self.runner.states
        if states.state != FAULT or not self.link.linked:
            return
        since = states.history[-1].at
        _, times, _ = self.hub.latest(time.monotonic(), FRESH)
        if np.any(times <= since):
            return
        self.link.recovered()
        states.handle("recovered", "the robot link and every signal are back")

    # the daemon's parts by their old names (the simulated cell and tests use them) -------
    @property
    def states(self) -> CellStateMachine:
        return self.runner.states

    @property
    def model(self) -> Any:
        return self.runner.model

    @model.setter
    def model(self, model: Any) -> None:
        self.runner.model = model

    @property
    def results(self) -> list[JobResult]:
        return self.runner.results

    @property
    def trace(self) -> Any:
        return self.runner.trace

    @property
    def store(self) -> ModelStore:
        """The selected position's models (the cell's without ``positions:``)."""
        store: ModelStore = self.runner.storage.models
        return store

    @property
    def storage(self) -> Path:
        return self.files.directory

    @property
    def link_kind(self) -> str:
        return self.link.kind

    @property
    def robot(self) -> Any:
        """The RSI link's robot (its motion), None over 3964R."""
        return self.link.motion

    @property
    def serial_link(self) -> Any:
        return getattr(self.link, "line", None)

    def link_up(self) -> bool:
        return self.link.linked

    def _retain_traces(self, newest: Path) -> None:
        keep = self.runner.model.trace if self.runner.model else None
        self.files.retain_traces(newest, keep)


def _drivers(config: CellConfig) -> list[Any]:
    """One driver per configured sensor (not started)."""
    return [driver_class(s.kind)(name, **s.settings()) for name, s in config.sensors.items()]
