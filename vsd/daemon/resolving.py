"""The re-solve a correction job uses when a signal fails (``vsd.identification.resolve``),
with the training data it needs kept in memory.

The direct-type methods re-solve on the training data without the failed signal. Which
data: the trace the model was identified from, prepared the way the identification that
made the model prepared it (``identify_trace`` tries the hysteresis-compensated trace, the
linear range, the whole range — the one whose solution is the stored J is the one). That
takes a while (an identification or three), so it runs in an executor after a training or
when a model is loaded; until it is ready, and for a model no training data reproduces (a
model learnt from production), the re-solve is W (F W)⁺ from the model's F.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import structlog

from vsd.config import CellConfig
from vsd.hysteresis import compensate
from vsd.hysteresis.delay_offer import realigned
from vsd.identification.methods import identify
from vsd.identification.problem import Deactivation, IdentificationError, IdentificationProblem
from vsd.identification.resolve import DIRECT_TYPES, MethodResolver
from vsd.trace import Trace
from vsd.trace_csv import read_trace

log = structlog.get_logger("vsd")


def quick_resolver(model: Any, config: CellConfig) -> MethodResolver:
    """Without training data: the method's inversion of F (W (F W)⁺ for the direct types)."""
    return MethodResolver(
        config.identification.method,
        model.F,
        list(model.dofs),
        list(model.signals),
        model.noise,
        config.identification.max_condition,
    )


def full_resolver(model: Any, config: CellConfig, trace: Trace | None = None) -> MethodResolver:
    """With the training data of ``model`` (``trace``, or read from the model's trace file)
    for the direct types; the quick one when those data do not give the model's J."""
    settings = config.identification
    quick = quick_resolver(model, config)
    if settings.method not in DIRECT_TYPES:
        return quick
    try:
        if trace is None:  # as stored: a version aligned with measured delays re-pairs it
            ages = (getattr(model, "quality", None) or {}).get("aligned_age") or {}
            trace = realigned(read_trace(Path(model.trace)), ages)
    except (OSError, ValueError) as exc:
        log.warning("re-solve falls back to W(FW)+: trace unreadable", error=str(exc))
        return quick
    deactivation = Deactivation.of(
        signals=settings.disable_signals, pairs=settings.pairs(), dofs=settings.disable_dofs
    )
    options = {"cod_drop": settings.cod_drop} if settings.method in ("ridge", "lasso") else {}
    candidates: list[tuple[Callable[[], Trace], bool]] = [
        (lambda: compensate(trace)[0], True),
        (lambda: trace, True),
        (lambda: trace, False),
    ]
    for prepared, range_check in candidates:
        try:
            problem = IdentificationProblem.from_trace(prepared(), range_check=range_check)
            result = identify(problem, settings.method, deactivation=deactivation, **options)
        except (IdentificationError, ValueError, np.linalg.LinAlgError):
            continue
        same = list(result.signals) == list(model.signals) and list(result.dofs) == list(model.dofs)
        if same and np.allclose(result.J, model.J, rtol=1e-9, atol=1e-12):
            return MethodResolver(
                settings.method,
                model.F,
                list(model.dofs),
                list(model.signals),
                model.noise,
                settings.max_condition,
                problem=problem,
                deactivation=deactivation,
                options=options,
            )
    log.info("re-solve uses W(FW)+: no training data give this model's J", version=model.version)
    return quick


class Resolvers:
    """The re-solve of each model version: the quick one at once, the one with the training
    data when its executor job is done."""

    def __init__(self) -> None:
        # by model identity: positions number their versions apart, so a version alone
        # could hand one position's re-solve to another's model
        self.ready: dict[tuple[int, str], MethodResolver] = {}
        self.pending: set[tuple[int, str]] = set()

    def prepare(self, model: Any, config: CellConfig, trace: Trace | None = None) -> None:
        """Start preparing ``model``'s (in an executor; nothing when no loop runs)."""
        if model is None or _key(model) in self.ready or _key(model) in self.pending:
            return
        if config.identification.method not in DIRECT_TYPES:
            return
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return
        version = _key(model)
        self.pending.add(version)
        future = loop.run_in_executor(None, full_resolver, model, config, trace)

        def done(f: asyncio.Future[Any]) -> None:
            self.pending.discard(version)
            if not f.cancelled() and f.exception() is None:
                self.ready[version] = f.result()
            elif not f.cancelled():
                log.warning("re-solve preparation failed", error=str(f.exception()))

        future.add_done_callback(done)

    def get(self, model: Any, config: CellConfig) -> MethodResolver:
        found = self.ready.get(_key(model))
        if found is not None and found.method == config.identification.method:
            return found
        return quick_resolver(model, config)


def _key(model: Any) -> tuple[int, str]:
    return int(model.version), str(getattr(model, "trace", ""))
