"""What ``vsd report`` reads besides the trace: a stored model and recorded control runs.
Each is checked completely; a file that is not what it should be is one
:class:`ReportInputError` naming the file and the problem."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

from vsd.model_store import ModelStore, ModelStoreError, StoredModel

MAX_FILE = 64 * 1024 * 1024  # bytes; a control run of thousands of steps is far below
_MODEL_NAME = re.compile(r"^model-(\d{6})\.json$")


class ReportInputError(ValueError):
    """A model or control-run file that cannot be used; the message names it and why."""


def read_model(path: Path) -> StoredModel:
    """A model file of the daemon's store (``models/model-NNNNNN.json``), with the store's
    own checks (checksum, version, every array)."""
    match = _MODEL_NAME.match(path.name)
    if not match:
        raise ReportInputError(
            f"{path}: not a stored model (a models/model-NNNNNN.json of the daemon's storage)"
        )
    if not path.is_file():
        raise ReportInputError(f"{path}: no such file")
    try:
        return ModelStore(path.parent).load(int(match.group(1)))
    except ModelStoreError as exc:
        raise ReportInputError(f"{path}: not a usable model: {_after_name(exc, path)}") from None


def _after_name(exc: Exception, path: Path) -> str:
    text = str(exc)
    return text[len(path.name) + 2 :] if text.startswith(f"{path.name}: ") else text


def read_control_run(path: Path) -> dict:
    """A recorded correction job (``controls/control-*.json``): dofs, signals and steps
    with t, error, total and ds of the right lengths, every number finite (ds may be null)."""
    document = _json(path, "a recorded control run (controls/control-*.json)")

    def bad(problem: str) -> ReportInputError:
        return ReportInputError(f"{path}: not a recorded control run: {problem}")

    if not isinstance(document, dict):
        raise bad("not a JSON object")
    names = {}
    for key in ("dofs", "signals"):
        value = document.get(key)
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise bad(f"{key!r} must be a list of names")
        names[key] = value
    steps = document.get("steps")
    if not isinstance(steps, list) or not steps:
        raise bad("'steps' must be a non-empty list")
    lengths = {"error": len(names["dofs"]), "total": len(names["dofs"])}
    for k, step in enumerate(steps, 1):
        if not isinstance(step, dict):
            raise bad(f"step {k} is not an object")
        if not _finite(step.get("t")):
            raise bad(f"step {k}: 't' must be a finite number")
        for key, length in lengths.items():
            values = step.get(key)
            if not (isinstance(values, list) and len(values) == length):
                raise bad(f"step {k}: {key!r} must be {length} numbers")
            if not all(_finite(v) for v in values):
                raise bad(f"step {k}: {key!r} must be finite numbers")
        executed = step.get("executed")  # async runs only
        if executed is not None and not (
            isinstance(executed, list)
            and len(executed) == len(names["dofs"])
            and all(_finite(v) for v in executed)
        ):
            raise bad(f"step {k}: 'executed' must be {len(names['dofs'])} finite numbers")
        ds = step.get("ds")
        if not (isinstance(ds, list) and len(ds) == len(names["signals"])):
            raise bad(f"step {k}: 'ds' must be {len(names['signals'])} numbers or null")
        if not all(v is None or _finite(v) for v in ds):
            raise bad(f"step {k}: 'ds' must be finite numbers or null")
    return document


def _finite(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _json(path: Path, what: str):
    try:
        if path.stat().st_size > MAX_FILE:
            raise ReportInputError(f"{path}: larger than {MAX_FILE} bytes: not {what}")
        return json.loads(path.read_bytes())
    except FileNotFoundError:
        raise ReportInputError(f"{path}: no such file") from None
    except OSError as exc:
        raise ReportInputError(f"{path}: {exc.strerror or exc}") from None
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, UnicodeDecodeError
        reason = str(exc).splitlines()[0][:80]
        raise ReportInputError(f"{path}: not {what}: not JSON ({reason})") from None


def model_matches(model: StoredModel, dofs: list, signals: list) -> bool:
    """Can the model's J be used on a trace of these DOFs and signals (each of its names
    is there, J has its shape)?"""
    return (
        set(model.dofs) <= set(dofs)
        and set(model.signals) <= set(signals)
        and np.shape(model.J) == (len(model.signals), len(model.dofs))
    )
