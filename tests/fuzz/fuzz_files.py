"""Fuzz targets of what the daemon reads from files and its operator socket: the cell
configuration (only ``ConfigError``), trace CSV files (only ``TraceFormatError``), a model
file in the store (only ``ModelStoreError``, and the older model is used), and request lines
(always an answer)."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

# imported with this module, not in the target: atheris instruments what is imported while
# the targets are loaded, and code imported later runs without coverage guidance
from vsd.config import ConfigError, load_config
from vsd.model_store import ModelStore, ModelStoreError
from vsd.ops.control_socket import COMMANDS, parse_request
from vsd.trace_csv import TraceFormatError, read_trace

# files on a RAM disk where there is one: a fuzzer writes one per input
_RAM = "/dev/shm" if os.path.isdir("/dev/shm") else None
_SCRATCH = Path(tempfile.mkdtemp(prefix="vsd-fuzz-", dir=_RAM))
atexit.register(shutil.rmtree, _SCRATCH, True)


def _file(name: str, data: bytes) -> Path:
    path = _SCRATCH / name
    path.write_bytes(data)
    return path


def config(data: bytes) -> None:
    try:
        load_config(_file("cell.yaml", data))
    except ConfigError as exc:
        assert str(exc), "a ConfigError says what is wrong"


def trace_csv(data: bytes) -> None:
    try:
        trace = read_trace(_file("trace.csv", data))
    except TraceFormatError as exc:
        assert "trace.csv" in str(exc), exc  # it names the file (and the line)
        return
    assert len(trace.dofs) == trace.r.shape[1] and len(trace.signals) == trace.s.shape[1]


def _good_store() -> ModelStore:
    store = ModelStore(_SCRATCH / "models")
    if not store.versions():
        store.save(
            dofs=["X"],
            signals=["a"],
            J=np.ones((1, 1)),
            F=np.ones((1, 1)),
            s0=np.zeros(1),
            r0=np.zeros(1),
            noise=np.ones(1),
            quality={},
            trace="t.csv",
            config_hash="h",
        )
    return store


def model_store(data: bytes) -> None:
    """Any bytes as the newest model file: the store's error for that version, and the
    good older one is loaded instead."""
    store = _good_store()
    (store.directory / "model-000002.json").write_bytes(data)
    (store.directory / "current").write_text("2\n")
    try:
        model = store.load(2)
        assert np.all(np.isfinite(model.J)) and np.all(np.isfinite(model.F))
    except ModelStoreError:
        pass
    assert store.load().version in (1, 2)


def operator_line(data: bytes) -> None:
    problem, request = parse_request(data)
    if problem is None:
        assert request["cmd"] in COMMANDS and request["v"] == 1
    else:
        assert isinstance(problem, str) and problem and request == {}
        assert len(problem) <= 500, problem[:80]  # short enough for the answer and the log
