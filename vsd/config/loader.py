"""``load_config(path)``: the cell file → one frozen, typed ``CellConfig``, or a
``ConfigError`` with every problem found, each naming file, line and key path."""

from __future__ import annotations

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
        partial = _partial(data, exc)
        if partial is not None:
            rest, unknown = partial
            given = data.get("sensors")
            broken = set(given) - set(rest.sensors) if isinstance(given, dict) else set()
            problems += [
                place(source, lines, p, t)
                for p, t in checks.cross_problems(rest, unknown)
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
# what stands in for a required section that is wrong in itself (its checks are skipped)
PLACEHOLDERS: dict[str, Any] = {
    "cell": {"name": "?"},
    "robot": {"link": "3964r", "serial": {"port": "?"}},
    "sensors": {},
    "signals": {},
    "dofs": {"train": ["X"]},
}


def _partial(data: Any, exc: ValidationError) -> tuple[CellConfig, frozenset[str]] | None:
    """What of the file is valid, to check across sections too: a wrong sensor, signal or
    control signal is left out; a wrong section is replaced by a placeholder and named (its
    checks are skipped), and so are the checks of names when an entry is left out. None when
    the file is not a mapping of sections."""
    if not isinstance(data, dict):
        return None
    data = dict(data)
    unknown: set[str] = set()
    for error in exc.errors(include_url=False):
        loc = [p for p in error["loc"] if p != "[key]"]
        if not loc:
            return None
        section = str(loc[0])
        if section not in CellConfig.model_fields:
            data.pop(loc[0], None)  # an unknown key at the top
        elif section in ENTRIES and len(loc) >= 2 and isinstance(data.get(section), dict):
            data[section] = {k: v for k, v in data[section].items() if k != loc[1]}
            unknown.add(f"{section} names")
        else:
            unknown.add(section)
            data.pop(section, None)
            if section in PLACEHOLDERS:
                data[section] = PLACEHOLDERS[section]
    try:
        return CellConfig.model_validate(data), frozenset(unknown)
    except ValidationError:
        return None
