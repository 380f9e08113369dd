"""The robot-link interface (python-can's ``BusABC``): what the daemon needs of a link to
the robot, whichever kind it is. Code above this seam never asks which kind it holds.

A link is started and closed by the daemon, says whether it is up (``linked``), why not
(``down_reason``), how often its supervisor restarted it and the senders it turned away,
and its counters (``status``). The robot asks for jobs through it (``poll`` — RSI: the job
input of every telegram; 3964R: the robot program's requests, served by its own task) and
a finished job's result goes back through it (``finished`` — RSI: the DONE/FAILED bits;
3964R: answered in line, so nothing more).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class LinkStartError(RuntimeError):
    """The link cannot start (its port is taken, its serial port cannot be opened …)."""


@dataclass(frozen=True)
class Counter:
    """One number of a link for Prometheus: ``vsd_<name>`` (counter or gauge)."""

    name: str
    doc: str
    value: float
    gauge: bool = False


@dataclass(frozen=True)
class LinkStatus:
    """A link as operators see it (the daemon's ``CellStatus`` carries one)."""

    kind: str  # "rsi-udp", "rsi-tcp", "3964r"
    up: bool
    resting: bool = False  # down as expected: RSI off between jobs (after the job's Stop)
    restarts: int = 0  # the link's process or port came back after it died / went away
    down_reason: str = ""  # why it is down right now ("" while it is up or just silent)
    foreign: int = 0  # datagrams or connections from other senders than the robot
    session_moves: int = 0  # the robot's session came back from another address or port
    counters: tuple[Counter, ...] = field(default_factory=tuple)


class RobotLink(ABC):
    """One robot link of one cell. ``motion`` is what an asynchronous job moves the robot
    with (RSI: targets every cycle), None for a link whose robot program moves itself."""

    kind: str = ""
    motion: Any = None

    @classmethod
    @abstractmethod
    def of(cls, config: Any, jobs: Any, **options: Any) -> RobotLink:
        """The (not started) link of a ``CellConfig``; ``jobs``: the cell's job runner."""

    @classmethod
    def settings(cls, config: Any) -> object:
        """What of a ``CellConfig`` this kind of link is made from: a reload restarts the
        link when it differs (another kind of link always differs)."""
        return cls, config.robot

    @abstractmethod
    async def start(self) -> str:
        """Open the link; a line for people saying where it listens. LinkStartError when
        it cannot."""

    @abstractmethod
    async def close(self) -> None:
        """Close whatever ``start`` opened (also after a failed start)."""

    @property
    @abstractmethod
    def linked(self) -> bool:
        """The robot is connected right now."""

    @property
    def resting(self) -> bool:
        """No link now, as expected: the robot program ended the link after a job (RSI_OFF
        between jobs), not a fault."""
        return False

    @property
    def restarts(self) -> int:
        return 0

    @property
    def down_reason(self) -> str:
        return ""

    @abstractmethod
    def status(self) -> LinkStatus:
        """The link's counters, read now."""

    def tasks(self) -> list[Coroutine[Any, Any, None]]:
        """What runs beside the daemon's loop while the link is open."""
        return []

    def poll(self, runner: Any) -> None:
        """Every look of the daemon's loop: take the robot's job request to ``runner``
        (``runner.request``) and tell the robot how things stand."""
        return  # this kind of link has nothing to do here

    def listen(self, asked: Callable[[], None]) -> None:
        """Call ``asked`` (in the daemon's loop) whenever the robot's job request may have
        changed, so that the daemon looks at once instead of waiting for its next look (RSI:
        the link process says so when the job input changes). A link whose robot's requests
        reach its own task (3964R) has nothing to say here."""
        return

    def request(self, job: str) -> bool:
        """The operator asked for ``job``: True when the link takes it itself (the robot
        program runs it on its next run); raise TransitionRefusedError to refuse it; False:
        the daemon runs it now."""
        return False

    def starting(self) -> None:
        """A job the daemon runs begins: start from the correction the robot really has (a
        new RSI session starts from zero), never from an earlier job's target."""
        return  # this kind of link has nothing to do here

    def finished(self, ok: bool) -> None:
        """A job the daemon ran ended: tell the robot."""
        return  # this kind of link has nothing to do here

    def recovered(self) -> None:
        """The cell leaves fault: continue from what the robot was actually told."""
        return  # this kind of link has nothing to do here

    def new_latencies(self) -> np.ndarray:
        """Reply latencies (s) measured since the last call (for the histogram)."""
        return np.zeros(0)
