"""Robot links by the cell file's ``robot.link`` (a string-keyed registry, as the sensor
drivers have in ``drivers.sensor``): the module is imported only when a cell uses it."""

from __future__ import annotations

import importlib
from typing import Any

from vsd.daemon.links.base import Counter, LinkStartError, LinkStatus, RobotLink

LINKS = {
    "rsi": "vsd.daemon.links.rsi:RsiRobotLink",
    "3964r": "vsd.daemon.links.serial:SerialRobotLink",
}

__all__ = [
    "LINKS",
    "Counter",
    "LinkStartError",
    "LinkStatus",
    "RobotLink",
    "link_class",
    "open_link",
]


def link_class(kind: str) -> type[RobotLink]:
    try:
        module, _, name = LINKS[kind].partition(":")
    except KeyError:
        raise ValueError(f"unknown robot link {kind!r}; known: {', '.join(LINKS)}") from None
    cls: type[RobotLink] = getattr(importlib.import_module(module), name)
    return cls


def open_link(config: Any, jobs: Any, **options: Any) -> RobotLink:
    """The (not started) link of a ``CellConfig``; ``jobs`` is the cell's job runner."""
    return link_class(config.robot.link).of(config, jobs, **options)
