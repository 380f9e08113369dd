"""``load_config(path)``: the cell file → one frozen, typed ``CellConfig``, or a
``ConfigError`` with every problem found, each naming file, line and key path."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from vsd.config import checks
from vsd.config.errors import ConfigError, from_validation, place
from vsd.config.models import CellConfig
from vsd.config.source import SourceError, non_finite, read_source


def load_config(path: str | Path) -> CellConfig:
    source = str(path)
    try:
        data, lines = read_source(Path(path))
    except SourceError as exc:
        raise ConfigError([f"{source}:{max(exc.line, 1)}: {exc.text}"]) from None
    except OSError as exc:
        raise ConfigError([f"{source}:1: cannot be read: {exc.strerror or exc}"]) from None
    problems = [
        place(source, lines, p, "must be a finite number (.nan and .inf are refused)")
        for p in non_finite(data)
    ]
    try:
        config = CellConfig.model_validate({} if data is None else data)
    except ValidationError as exc:
        problems += from_validation(exc, CellConfig, source, lines)
        # the checks across sections still run on what is valid: every problem at once
        rest = _without_errors(data, exc)
        if rest is not None:
            given = data.get("sensors")
            broken = set(given) - set(rest.sensors) if isinstance(given, dict) else set()
            problems += [
                place(source, lines, p, t)
                for p, t in checks.cross_problems(rest)
                if not (p[-1] == "sensor" and rest.signals[str(p[1])].sensor in broken)
            ]
        raise ConfigError(problems) from None
    problems += [place(source, lines, p, text) for p, text in checks.cross_problems(config)]
    if problems:
        raise ConfigError(problems)
    return config.with_warnings(
        [place(source, lines, p, text) for p, text in checks.warnings(config)]
    )


ENTRIES = ("sensors", "signals", "control_signals")  # sections that are name → entry


def _without_errors(data: Any, exc: ValidationError, tries: int = 3) -> CellConfig | None:
    """The configuration with each invalid entry (a sensor, a signal) or key left out, if
    that validates; None when too much is wrong to check across sections."""
    if not isinstance(data, dict):
        return None
    data = copy.deepcopy(data)
    for _ in range(tries):
        for error in exc.errors(include_url=False):
            loc = [p for p in error["loc"] if p != "[key]"]
            if loc and loc[0] in ENTRIES:
                loc = loc[:2]
            parent = data
            for key in loc[:-1]:
                parent = parent.get(key) if isinstance(parent, dict) else None
            if isinstance(parent, dict) and loc:
                parent.pop(loc[-1], None)
        try:
            return CellConfig.model_validate(data)
        except ValidationError as again:
            exc = again
    return None
