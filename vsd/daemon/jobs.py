"""What every job shares: how it fails, and the checks it makes while it waits."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from typing import Any, Protocol

import numpy as np

POLL = 0.004  # s between looks at the link and the signals while a job waits


class JobFailedError(RuntimeError):
    """A job ended without its result. ``event`` is the state machine's event for it;
    ``job`` the job's name when the state does not tell it, ``figures`` what it found."""

    def __init__(
        self,
        event: str,
        reason: str,
        *,
        job: str | None = None,
        figures: dict[str, Any] | None = None,
    ):
        self.event, self.reason = event, reason
        self.job, self.figures = job, dict(figures or {})
        super().__init__(reason)


def control_signals(sensor_values: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Control signals (thesis 3.3) from sensor signal values: rows of s times C. A
    control signal is missing (NaN) only where a signal it is made of is missing: a plain
    product would spread one sensor's NaN into every control signal (NaN · 0 is NaN)."""
    values = np.asarray(sensor_values, float)
    missing = ~np.isfinite(values)
    out = np.where(missing, 0.0, values) @ C
    spoiled = missing.astype(float) @ (np.asarray(C) != 0).astype(float) > 0
    return np.where(spoiled, np.nan, out)


class Ticking(Protocol):
    """What waits a little and checks (a ``Watch``, or the control job's ``Looks``)."""

    async def tick(self, seconds: float = ...) -> None: ...


class Watch:
    """The checks between two waits: the link is up, the job has time left. A link silent
    for longer than ``grace`` (the cell's ``control.link_timeout``) ends the job: nothing
    more is sent, and the endpoint holds still on its own meanwhile (no fresh target: no
    motion)."""

    def __init__(self, robot: Any, timeout: float, what: str, grace: float = 0.1):
        self.robot, self.what, self.grace = robot, what, grace
        self.deadline = time.monotonic() + timeout
        self.timeout = timeout

    def check(self) -> None:
        silent = self.robot.silent_for()
        if silent > self.grace:
            # a supervised link says why it is down (its process died), else the silence
            why = getattr(self.robot, "down_reason", "")
            raise JobFailedError(
                "link_lost",
                f"{self.what}: {why}"
                if why
                else f"{self.what}: the robot link was lost ({silent * 1e3:.0f} ms silent)",
            )
        if time.monotonic() > self.deadline:
            raise JobFailedError("timeout", f"{self.what}: not done within {self.timeout:g} s")

    async def tick(self, seconds: float = POLL) -> None:
        self.robot.hold()
        await asyncio.sleep(seconds)
        self.check()


MIN_VALUES = 2  # fresh values per signal before a measurement uses it
FRESH_WAIT = 0.25  # s: a signal with no fresh value by then has failed


async def fresh_control_signals(
    hub: Any, C: np.ndarray, tick: Callable[[], Awaitable[None]]
) -> np.ndarray:
    """Control signals from values taken from now on (the robot stands still): each sensor
    signal's mean over its fresh values, NaN for one that delivered none in time (failed).
    ``tick()`` waits a little (and does the caller's checks)."""
    start = time.monotonic()
    late_looks = 0
    while True:
        await tick()
        counts = hub.since(start)
        if counts.min() >= MIN_VALUES:
            break
        if time.monotonic() - start > FRESH_WAIT:
            # look twice more after the deadline: after a stall of this loop the drivers'
            # samples are still queued, not missing
            late_looks += 1
            if late_looks > 2:
                break
    sensor = hub.mean_since(start)
    sensor[counts < 1] = np.nan
    return control_signals(sensor, C)


async def settle(
    robot: Any, watch: Ticking, still_for: float, on_tick: Callable[[], None] | None = None
) -> None:
    """Until the robot has been told the whole target and its pose has not changed for
    ``still_for`` seconds; ``on_tick()`` runs at every look (training records meanwhile)."""
    still_since, last = None, None
    while True:
        await watch.tick()
        if on_tick is not None:
            on_tick()
        _, pose, _ = robot.pose()
        moving = last is None or np.abs(pose - last).max() > 1e-5
        last = pose
        if moving or not robot.told_all():
            still_since = None
        elif still_since is None:
            still_since = time.monotonic()
        elif time.monotonic() - still_since >= still_for:
            return
