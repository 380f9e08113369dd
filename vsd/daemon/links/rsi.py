"""The RSI link: the supervised link process (``vsd.daemon.rsi_jobs.RsiRobot``) as a
``RobotLink``. The robot asks for jobs with its job input in every telegram; the daemon
answers with the READY/BUSY/DONE/FAILED bits (the handshake in ``vsd.daemon.rsi_jobs``).
The link process tells when the job input changes (a byte on a pipe the loop watches), so
the daemon takes a request as it comes, not at its next look."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.kuka_rsi.process import LinkError
from vsd.daemon import rsi_jobs
from vsd.daemon.links.base import Counter, LinkStartError, LinkStatus, RobotLink
from vsd.daemon.states import TransitionRefusedError

COUNTERS = (
    ("telegrams", "RSI telegrams received"),
    ("replies", "RSI replies sent"),
    ("bad_telegrams", "RSI telegrams that did not parse"),
    ("unanswerable", "RSI telegrams without a readable IPOC"),
    ("missed_cycles", "RSI cycles without a telegram (IPOC gaps)"),
    ("links_lost", "RSI links lost (watchdog)"),
    ("refused_connections", "RSI connections refused (TCP)"),
    ("foreign_datagrams", "RSI datagrams from other senders than the robot's"),
    ("socket_errors", "RSI socket send, receive or accept failures"),
    ("session_moves", "RSI sessions that came back from another address or port"),
    ("framing_errors", "RSI TCP streams that did not frame"),
    ("ipoc_jumps", "RSI IPOC jumps"),
)
LATENCIES_AT_ONCE = 65536  # the link process's latency ring


class RsiRobotLink(RobotLink):
    def __init__(self, robot: rsi_jobs.RsiRobot):
        self.robot = self.motion = robot
        self.kind = robot.kind
        self._latched = 0  # DONE or FAILED until the robot takes its job request back
        self._latency_seen = 0
        self._asked: Callable[[], None] = lambda: None  # the daemon's (``listen``)
        self._watched: int | None = None  # the wake-up descriptor the loop watches

    @classmethod
    def of(cls, config: Any, jobs: Any, **options: Any) -> RsiRobotLink:
        rsi = config.robot.rsi
        port = options.get("rsi_port")  # None: the cell file's (vsd simulate binds any: 0)
        settings = rsi_jobs.link_config(rsi, config.control, port)
        if not config.positions:  # one position: whatever the robot sends there is not ours
            settings = dataclasses.replace(settings, position_input=None)
        return cls(rsi_jobs.RsiRobot(settings))

    @classmethod
    def settings(cls, config: Any) -> object:
        # the link process also enforces the envelope, the rate and the target timeout
        return cls, rsi_jobs.link_config(config.robot.rsi, config.control)

    async def start(self) -> str:
        start = asyncio.get_running_loop().run_in_executor(None, self.robot.start)
        try:
            await asyncio.shield(start)
        except LinkError as exc:
            raise LinkStartError(str(exc)) from exc
        except asyncio.CancelledError:
            # the start goes on in its thread: let it end, so that close() finds it whole
            with contextlib.suppress(Exception):
                await start
            raise
        self._watched = self.robot.wakeups
        if self._watched is not None:
            asyncio.get_running_loop().add_reader(self._watched, self._woken)
        return f"robot link {self.kind} on port {self.robot.port}"

    async def close(self) -> None:
        loop = asyncio.get_running_loop()
        if self._watched is not None:
            loop.remove_reader(self._watched)
            self._watched = None
        await loop.run_in_executor(None, self.robot.close)

    def listen(self, asked: Callable[[], None]) -> None:
        self._asked = asked

    def _woken(self) -> None:
        """The link process says the robot's job request changed."""
        self.robot.woken()
        self._asked()

    @property
    def linked(self) -> bool:
        return self.robot.linked  # the process alive and the robot linked

    @property
    def resting(self) -> bool:
        return bool(getattr(self.robot, "resting", False))

    @property
    def restarts(self) -> int:
        return self.robot.restarts

    @property
    def down_reason(self) -> str:
        return self.robot.down_reason

    def status(self) -> LinkStatus:
        alive = self.robot.link.alive
        state = self.robot.state() if alive else None
        counters: list[Counter] = [
            Counter("rsi_link_restarts", "RSI link process restarts after it died", self.restarts)
        ]
        if state is not None:
            counters += [Counter(f"rsi_{k}", doc, state.counters[k]) for k, doc in COUNTERS]
            counters.append(
                Counter(
                    "rsi_robot_delay",
                    "the robot's Delay counter (its late replies)",
                    state.counters["robot_delay"],
                    gauge=True,
                )
            )
        return LinkStatus(
            kind=self.kind,
            up=state is not None and state.link == "linked",
            resting=state is not None and state.link == "off",
            restarts=self.restarts,
            down_reason=self.down_reason,
            foreign=int(state.counters["foreign_datagrams"]) if state is not None else 0,
            session_moves=int(state.counters["session_moves"]) if state is not None else 0,
            counters=tuple(counters),
        )

    def poll(self, runner: Any) -> None:
        busy = runner.busy
        asked = self.robot.request()  # one read of the link's state per look
        if self._latched and asked.cleared:
            self._latched = 0
        job = asked.job
        if job and not busy and not self._latched:
            try:
                runner.request(job, asked.position or 0)
                busy = True
            except TransitionRefusedError as exc:
                runner.say(f"robot asked for {job}: refused ({exc})")
                self._latched = rsi_jobs.FAILED
        bits = (rsi_jobs.READY if runner.states.has_model else 0) | self._latched
        bits |= rsi_jobs.BUSY if busy else 0
        self.robot.report(bits, runner.states.state)

    def starting(self) -> None:
        # the exported program runs each job in an RSI session of its own (RSI_ON from
        # VSD_NOMINAL): the endpoint restarted its offset at zero, the last target is void;
        # the job's targets are for this session only
        self.robot.begin_job()

    def finished(self, ok: bool) -> None:
        self.robot.end_job()
        self._latched = rsi_jobs.DONE if ok else rsi_jobs.FAILED

    def recovered(self) -> None:
        self.robot.resync()

    def new_latencies(self) -> np.ndarray:
        link = self.robot.link
        if not link.alive:
            return np.zeros(0)
        count = link.state().counters["latency_count"]
        if count < self._latency_seen:  # a restarted link process counts from zero
            self._latency_seen = 0
        new = min(count - self._latency_seen, LATENCIES_AT_ONCE)
        self._latency_seen = count
        return np.asarray(link.latencies(), float)[-new:] if new > 0 else np.zeros(0)
