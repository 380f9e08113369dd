"""Supervision of what can die (GUIDE: "Supervise what can die"): the back-off policy, sans
I/O (``now`` is an input), and the watcher thread that restarts a child process with it.

The watcher is a thread, not an asyncio task, because the RSI link process must come back
even while the daemon's loop is busy (an identification in progress) and because its
owner (``RsiRobot``) is a plain object the daemon drives from an executor.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import structlog

log = structlog.get_logger("vsd")


@dataclass
class Backoff:
    """Restart delays: ``first`` at once after a death, doubling up to ``longest``; back to
    ``first`` once a restarted child has run for ``healthy`` seconds."""

    first: float
    longest: float = 10.0
    healthy: float = 30.0
    _delay: float | None = None
    _started: float | None = None

    def __post_init__(self) -> None:
        if not 0 < self.first <= self.longest or self.healthy <= 0:
            raise ValueError("back-off needs 0 < first <= longest and healthy > 0")

    def died(self, now: float) -> float:
        """The child died at ``now``: how long to wait before the next start."""
        if self._started is not None and now - self._started >= self.healthy:
            self._delay = None  # it had run well: this is a new trouble, not the same
        self._delay = self.first if self._delay is None else min(2 * self._delay, self.longest)
        self._started = None
        return self._delay

    def started(self, now: float) -> None:
        self._started = now


class Watcher:
    """Watches ``alive()`` every ``period`` s; when it turns false calls ``on_death()``,
    waits the back-off, calls ``restart()`` (which raises to say the start failed, and is
    then tried again after the next back-off) and finally ``on_back()``."""

    def __init__(
        self,
        name: str,
        alive: Callable[[], bool],
        restart: Callable[[], None],
        backoff: Backoff,
        *,
        clock: Callable[[], float],
        on_death: Callable[[float], None] = lambda _delay: None,
        on_back: Callable[[], None] = lambda: None,
        period: float = 0.05,
    ):
        self.name, self.alive, self.restart, self.backoff = name, alive, restart, backoff
        self.clock, self.on_death, self.on_back, self.period = clock, on_death, on_back, period
        self.restarts = 0  # successful restarts
        self.deaths = 0
        self.failed_starts = 0
        self.last_error = ""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self.backoff.started(self.clock())
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            if self.alive():
                continue
            self.deaths += 1
            delay = self.backoff.died(self.clock())
            self.on_death(delay)
            while not self._stop.wait(delay):
                try:
                    self.restart()
                except Exception as exc:  # a start that fails is retried, later
                    self.failed_starts += 1
                    delay = self.backoff.died(self.clock())
                    if str(exc) != self.last_error:  # once per kind of failure
                        log.error(
                            "restart failed", child=self.name, error=str(exc), retry_in_s=delay
                        )
                    self.last_error = str(exc)
                    continue
                self.last_error = ""
                self.backoff.started(self.clock())
                self.restarts += 1
                self.on_back()
                break
