"""Identification as the daemon runs it: the configured method on the (hysteresis-
compensated) trace, the quality thresholds, and the model kept on disk.

Runs in an executor: the numerics take a while, the event loop must not wait for them.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence

import numpy as np

from vsd.config import CellConfig
from vsd.daemon.jobs import JobFailedError
from vsd.identification.configured import identify_configured
from vsd.identification.configured import quality_problems as configured_quality
from vsd.identification.linear_range import resolution
from vsd.identification.problem import IdentificationError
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
    """(result, notes): the configured identification of one trace
    (:func:`vsd.identification.configured.identify_configured`, which ``vsd identify
    --cell`` runs too); the last note names the attempt taken."""
    try:
        found = identify_configured(trace, config.identification, stop_and_go=stop_and_go)
    except IdentificationError as exc:
        raise JobFailedError("identification_failed", f"identification: {exc}") from None
    return found.result, [*found.notes, found.attempt]


def quality_problems(result: IdentificationResult, config: CellConfig) -> list[str]:
    return configured_quality(result, config.identification)


def check_quality(
    result: IdentificationResult, config: CellConfig, notes: Sequence[str] = ()
) -> None:
    """Refuse a model below the configured thresholds, saying which DOF fails and why;
    ``notes`` (``identify_trace``'s) add which attempt was the best and why the others were
    not taken (a trace whose hysteresis could not be compensated shows here)."""
    problems = quality_problems(result, config)
    if problems:
        tried = f"; the best attempt: {notes[-1]}" if notes else ""
        if len(notes) > 1:
            tried += "; " + "; ".join(notes[:-1])
        raise JobFailedError(
            "identification_failed",
            "model refused: " + "; ".join(problems) + " (the previous model stays in use)" + tried,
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
    joint_play: dict[str, object] | None = None,  # the training's JointPlayModel record
) -> StoredModel:
    noise = effective_noise(trace)
    quality = {
        "method": result.method,
        "cod": [float(c) for c in result.cod],
        "cod_total": float(result.cod_total),
        "condition": float(result.condition),
        # how it was identified: vsd identify --cell and vsd report show the same
        "identified": result.identified,
        "linear_range": {d: [float(v) for v in r] for d, r in result.linear_range.items()},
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
        joint_play=joint_play,
    )
    return store.load(version)
