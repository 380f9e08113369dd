"""What a cell keeps on disk: training traces, control runs, models, and their retention.
Everything is written atomically (temp file, fsync, rename); a crash leaves the last good
files usable."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import structlog

from vsd.config import CellConfig, StorageConfig
from vsd.daemon.modelling import model_misfit
from vsd.model_store import ModelStore, ModelStoreError, StoredModel
from vsd.trace import Trace
from vsd.trace_csv import atomic_write_text, write_trace

log = structlog.get_logger("vsd")
RUNS_PER_TRACE = 10  # control runs kept per training trace kept
POSITIONS = "positions"  # the folder of a cell's positions in its storage directory


class ModelUnfitError(ModelStoreError):
    """The stored model was made for another configuration (the message says which part)."""


class CellStorage:
    def __init__(self, settings: StorageConfig, directory: Path | None = None):
        self.settings = settings
        self.directory = Path(settings.directory) if directory is None else directory
        self.models = ModelStore(self.directory / "models")

    def position(self, name: str) -> CellStorage:
        """One position's own traces, models and control runs (``positions/NAME/``), kept
        and versioned as a cell's; a cell without ``positions:`` uses the top itself."""
        return CellStorage(self.settings, self.directory / POSITIONS / name)

    def load_model(self, config: CellConfig) -> StoredModel:
        """The model to use; ModelStoreError when there is none, ModelUnfitError when the
        stored one does not fit ``config`` (a model of another configuration moves wrongly)."""
        removed = self.models.clean()
        if removed:
            log.warning("interrupted model saves cleaned up", files=removed)
        model = self.models.load()
        misfit = model_misfit(model, config)
        if misfit:
            log.warning("model does not fit the configuration", version=model.version, why=misfit)
            raise ModelUnfitError(f"model version {model.version} not used: {misfit}")
        return model

    def store_trace(self, trace: Trace, stamp: str, keep: Path | None = None) -> Path:
        """The training trace, then the retention (``keep``: the trace the model names)."""
        path = self.directory / "traces" / f"training-{stamp}.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_trace(trace, path)
        self.retain_traces(path, keep)
        return path

    def retain_traces(self, newest: Path, keep: Path | None = None) -> None:
        """Old traces go: beyond ``keep_traces`` or older than ``keep_days`` — never the
        newest, nor ``keep`` (a stored model's trace reference stays valid)."""
        kept = {str(newest)} | ({str(keep)} if keep is not None else set())
        traces = sorted(newest.parent.glob("training-*.csv"), key=lambda p: p.stat().st_mtime)
        cutoff = time.time() - self.settings.keep_days * 86400
        excess = len(traces) - self.settings.keep_traces
        for index, path in enumerate(traces):
            if str(path) in kept:
                continue
            if index < excess or path.stat().st_mtime < cutoff:
                path.unlink(missing_ok=True)
                log.info("trace removed (retention)", trace=str(path))

    def store_run(self, run: dict[str, Any], converged: bool, reason: str) -> None:
        """A correction job's steps, for `vsd report --control` (kept like the traces)."""
        folder = self.directory / "controls"
        record = {**run, "converged": converged, "reason": reason}
        path = folder / f"control-{new_stamp()}.json"
        try:
            atomic_write_text(path, json.dumps(record) + "\n")
        except OSError as exc:
            log.error("control run not stored", path=str(path), error=str(exc))
            return
        runs = sorted(folder.glob("control-*.json"))
        for old in runs[: max(0, len(runs) - self.settings.keep_traces * RUNS_PER_TRACE)]:
            old.unlink(missing_ok=True)


def new_stamp() -> str:
    """A file's name: local time to the millisecond (two trainings never share one)."""
    now = time.time()
    return time.strftime("%Y%m%d-%H%M%S", time.localtime(now)) + f"-{int(now * 1000) % 1000:03d}"
