"""Frames exposed on request: a camera configured ``trigger: software`` exposes one frame
while a synchronous measurement runs, after the robot has settled, so the measurement has
a frame of the standing robot instead of waiting for the driver's next timed trigger (or
taking one exposed while the robot still moved)."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Iterable
from typing import Any, TypeVar

from drivers.sensor import DriverError

T = TypeVar("T")


def software_triggered(driver: Any) -> bool:
    """A driver the daemon triggers itself at each measurement."""
    return getattr(driver, "trigger_mode", None) == "software" and hasattr(driver, "trigger")


async def trigger_frames(cameras: Iterable[Any]) -> list[str]:
    """One frame now from each camera (each driver's ``trigger()`` returns once its frame is
    in); the names of those that gave none. A camera that gives none is not an error here:
    its signals then have no fresh value and the measurement treats them as failed."""
    cameras = list(cameras)
    results: list[Any]
    results = await asyncio.gather(*(c.trigger() for c in cameras), return_exceptions=True)
    failed = []
    for camera, result in zip(cameras, results, strict=True):
        if isinstance(result, DriverError):
            failed.append(camera.name)
        elif isinstance(result, BaseException):
            raise result
    return failed


async def with_frames(hub: Any, measurement: Awaitable[T]) -> T:
    """The measurement, with a frame of every software-triggered camera of the hub exposed
    once it has started (it counts what arrives from its start on)."""
    cameras = list(getattr(hub, "triggered", ()))
    if not cameras:
        return await measurement
    task = asyncio.ensure_future(measurement)
    await asyncio.sleep(0)  # the measurement takes its start time first
    try:
        await trigger_frames(cameras)
    except BaseException:
        task.cancel()
        raise
    return await task
