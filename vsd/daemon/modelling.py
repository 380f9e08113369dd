"""Identification as the daemon runs it: the configured method on the (hysteresis-
compensated) trace, the quality thresholds, and the model kept on disk.

Runs in an executor: the numerics take a while, the event loop must not wait for them.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable

import numpy as np

from vsd.config import CellConfig
from vsd.daemon.jobs import JobFailedError
from vsd.hysteresis import compensate
from vsd.identification.linear_range import resolution
from vsd.identification.methods import identify
from vsd.identification.problem import Deactivation, IdentificationError, IdentificationProblem
from vsd.identification.result import IdentificationResult
from vsd.model_store import ModelStore, StoredModel
from vsd.trace import Trace


def _digest(value: object) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:12]


def config_parts(config: CellConfig) -> dict[str, str]:
    """A hash of each part of the configuration a model depends on: the signals (sensor,
    evaluation, parameters, delay), the control signals, C, the trained DOFs, the method
    and its settings (deactivation included)."""
    settings = config.identification
    return {
        "signals": _digest(
            {n: [s.sensor, s.evaluation, s.params, s.delay] for n, s in config.signals.items()}
        ),
        "control_signals": _digest(list(config.control_signal_names)),
        "C": _digest(np.asarray(config.C).tolist()),
        "dofs": _digest(list(config.dofs.train)),
        "method": _digest(
            settings.model_dump(
                include={
                    "method",
                    "cod_drop",
                    "compensate_hysteresis",
                    "disable_signals",
                    "disable",
                    "disable_dofs",
                }
            )
        ),
    }


def config_hash(config: CellConfig) -> str:
    """What a stored model records: one digest, then each part's (``model_misfit``)."""
    parts = config_parts(config)
    return _digest(parts) + "|" + ",".join(f"{k}={v}" for k, v in parts.items())


def model_misfit(model: StoredModel, config: CellConfig) -> str | None:
    """Why a stored model must not be used with this configuration, or None if it fits."""
    _, _, recorded = model.config_hash.partition("|")
    stored = dict(p.split("=", 1) for p in recorded.split(",") if "=" in p)
    if not stored:
        return "it records no per-part configuration hash (stored by an older vsd)"
    differ = [k for k, v in config_parts(config).items() if stored.get(k) != v]
    if differ:
        return f"{', '.join(differ)} changed since it was trained"
    if list(model.signals) != list(config.control_signal_names):
        return "its control signals are not the configured ones"
    return None


def identify_trace(
    trace: Trace, config: CellConfig, *, stop_and_go: bool = False
) -> tuple[IdentificationResult, list[str]]:
    """(result, notes): the configured identification of one trace.

    Tried in this order, the first that passes the quality thresholds is taken (else the
    best, for the refusal's report): the hysteresis-compensated trace (6.3.2); the trace
    as recorded with the automatic linear range (4.2); the trace as recorded over the
    whole trained range. Compensation keeps only constant-speed samples, and the linear
    range can mistake a play's kink for the end of the linear range: an engineer would try
    the same, in this order. Stop-and-go traces (3964R) have no timing hysteresis and too
    few samples per DOF for the automatic range: only the last applies."""
    settings = config.identification
    deactivation = Deactivation.of(
        signals=settings.disable_signals, pairs=settings.pairs(), dofs=settings.disable_dofs
    )
    kwargs: dict[str, float] = (
        {"cod_drop": settings.cod_drop} if settings.method in ("lasso", "ridge") else {}
    )

    def solve(used: Trace, range_check: bool) -> IdentificationResult:
        problem = IdentificationProblem.from_trace(used, range_check=range_check)
        return identify(problem, settings.method, deactivation=deactivation, **kwargs)

    attempts: list[tuple[str, Callable[[], IdentificationResult]]] = []
    if settings.compensate_hysteresis and not stop_and_go:
        attempts.append(("hysteresis compensated", lambda: solve(compensate(trace)[0], True)))
    if not stop_and_go:
        attempts.append(("as recorded, linear range", lambda: solve(trace, True)))
    attempts.append(("as recorded, the whole trained range", lambda: solve(trace, False)))
    notes: list[str] = []
    failures: list[str] = []
    best: tuple[IdentificationResult, str] | None = None
    for name, attempt in attempts:
        try:
            result = attempt()
        except (IdentificationError, ValueError, np.linalg.LinAlgError) as exc:
            failures.append(f"{name}: {exc}")
            continue
        if quality_problems(result, config) == []:
            return result, [*failures, name]
        notes.append(f"{name}: {'; '.join(quality_problems(result, config))}")
        if best is None or result.cod_total > best[0].cod_total:
            best = (result, name)
    if best is None:
        raise JobFailedError("identification_failed", "identification: " + "; ".join(failures))
    return best[0], [*failures, *notes, best[1]]


def quality_problems(result: IdentificationResult, config: CellConfig) -> list[str]:
    settings = config.identification
    problems = []
    for dof, cod in zip(result.dofs, result.cod, strict=True):
        if not cod >= settings.min_cod:
            problems.append(f"COD of {dof} is {cod:.4f} < {settings.min_cod}")
    if not result.condition <= settings.max_condition:
        problems.append(f"condition κ = {result.condition:.3g} > {settings.max_condition:g}")
    return problems


def check_quality(result: IdentificationResult, config: CellConfig) -> None:
    """Refuse a model below the configured thresholds, saying which DOF fails and why."""
    problems = quality_problems(result, config)
    if problems:
        raise JobFailedError(
            "identification_failed",
            "model refused: " + "; ".join(problems) + " (the previous model stays in use)",
        )


def effective_noise(trace: Trace) -> np.ndarray:
    """Each signal's σ at standstill, but never below its quantisation (q/√12) nor zero:
    these are the weights J is re-derived with when a sensor fails."""
    sigma = np.array([s.sigma for s in trace.nominal_statistics()], float)
    for j in range(len(sigma)):
        column = trace.s[:, j]
        q = resolution(np.sort(column[np.isfinite(column)]))
        sigma[j] = max(sigma[j] if np.isfinite(sigma[j]) else 0.0, q / np.sqrt(12.0))
    positive = sigma[sigma > 0]
    floor = 1e-6 * float(positive.max()) if len(positive) else 1.0
    noise: np.ndarray = np.maximum(sigma, floor)
    return noise


def store_model(
    store: ModelStore,
    result: IdentificationResult,
    trace: Trace,
    trace_path: object,
    config: CellConfig,
    extra: dict[str, object] | None = None,  # more for the quality record (the measured delays …)
) -> StoredModel:
    noise = effective_noise(trace)
    quality = {
        "method": result.method,
        "cod": [float(c) for c in result.cod],
        "cod_total": float(result.cod_total),
        "condition": float(result.condition),
        **(extra or {}),
    }
    version = store.save(
        dofs=result.dofs,
        signals=result.signals,
        J=result.J,
        F=result.F,
        s0=trace.s0,
        r0=trace.r0[[trace.dofs.index(d) for d in result.dofs]],
        noise=noise,
        quality=quality,
        trace=str(trace_path),
        config_hash=config_hash(config),
    )
    return store.load(version)
