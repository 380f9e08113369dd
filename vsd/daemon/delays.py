"""The sample delay each signal's training measured, offered as its ``delay``
(``vsd.hysteresis.delay_offer``): stored with the model (``quality.measured_delay``), said
in the log and shown by ``vsd ctl status``, and applied: the training's trace is paired
again with the measured delays and identified again (``aligned``); when that model passes
the same checks and is at least as good, it is stored as the next version
(``quality.aligned_delay``) and its delays are the ones the hub pairs signals with during
its correction jobs (``model_delays``). The configuration file is not changed: a person
may set the measured delay there (the changed configuration then asks for a training)."""

from __future__ import annotations

from typing import Any

import numpy as np
import structlog

from vsd.config import CellConfig
from vsd.daemon.jobs import JobFailedError
from vsd.daemon.modelling import identify_trace, quality_problems, store_model
from vsd.hysteresis import determine
from vsd.hysteresis.delay_offer import delay_offers, realigned
from vsd.identification.problem import IdentificationError
from vsd.identification.result import IdentificationResult
from vsd.model_store import ModelStore, StoredModel
from vsd.trace import Trace

# the aligned model's COD per DOF may be this much below the unaligned one's and still count
# as "as good" (the same slack the learning's held-out check allows)
COD_SLACK = 1e-4

log = structlog.get_logger("vsd")


def measured_delays(trace: Trace, config: CellConfig) -> dict[str, dict[str, Any]]:
    """Per configured signal of the trace: what was measured and what is offered (empty
    when the analysis cannot run on this trace)."""
    try:
        result = determine([trace])
    except (IdentificationError, ValueError, np.linalg.LinAlgError) as exc:
        log.info("no sample delay measured", why=str(exc))
        return {}
    except Exception:  # a measurement offered on the side never fails the training
        log.exception("the sample delay analysis failed")
        return {}
    configured = {name: s.delay for name, s in config.signals.items()}
    offers = delay_offers(result, configured)
    return {o.signal: o.as_dict() for o in offers if o.signal in configured}


def delay_lines(delays: dict[str, dict[str, Any]]) -> list[str]:
    """One line per signal with an offer, for the log and the operator."""
    lines = []
    for name, d in delays.items():
        if d.get("offered") is not None:
            lines.append(
                f"signal {name}: its data are {d['measured_age'] * 1e3:+.1f} ms older than its "
                f"delay {d['configured']:g} s assumes; set signals.{name}.delay: {d['offered']:g}"
            )
    return lines


def aligned(
    trace: Trace,
    config: CellConfig,
    delays: dict[str, dict[str, Any]],
    first: IdentificationResult,
) -> tuple[IdentificationResult, Trace, dict[str, float]] | tuple[None, None, str]:
    """The trace paired again with the offered delays and identified by the configured
    method: (result, aligned trace, the delays applied per signal) when it passes the
    training's checks and its COD of every DOF is not below ``first``'s; else
    (None, None, why)."""
    ages = {n: float(d["measured_age"]) for n, d in delays.items() if d.get("offered") is not None}
    if not ages:
        return None, None, "no delay offered"
    moved = realigned(trace, ages)
    try:
        result, _ = identify_trace(moved, config)
    except JobFailedError as exc:
        return None, None, exc.reason
    problems = quality_problems(result, config)
    if problems:
        return None, None, "; ".join(problems)
    worse = [
        f"COD of {dof} {a:.5f} < {b:.5f}"
        for dof, a, b in zip(result.dofs, result.cod, first.cod, strict=True)
        if not a >= b - COD_SLACK
    ]
    if list(result.dofs) != list(first.dofs) or worse:
        return None, None, "; ".join(worse) or "other DOFs"
    applied = {n: float(delays[n]["offered"]) for n in ages}
    return result, moved, applied


def store_aligned(
    store: ModelStore,
    trace: Trace,
    trace_path: object,
    config: CellConfig,
    delays: dict[str, dict[str, Any]],
    first: IdentificationResult,
    model: StoredModel,
) -> (
    tuple[StoredModel, IdentificationResult, Trace, list[str]] | tuple[None, None, None, list[str]]
):
    """After a training whose trace measured delays (``model``: its model, stored): the
    aligned model stored as the next version — (model, result, trace, lines to say) — or
    (None, None, None, why not). Never raises: the training's model stands without it."""
    try:
        result, moved, applied = aligned(trace, config, delays, first)
    except Exception as exc:  # an alignment offered on the side never fails the training
        log.exception("pairing the trace with the measured delays failed")
        result, moved, applied = None, None, f"{type(exc).__name__}: {exc}"
    if result is None or moved is None or not isinstance(applied, dict):
        offered = [n for n, d in delays.items() if d.get("offered") is not None]
        if not offered:
            return None, None, None, []
        return None, None, None, [f"the measured delays are not applied: {applied}"]
    ages = {n: float(delays[n]["measured_age"]) for n in applied}
    extra = {
        "measured_delay": delays,
        "aligned_delay": applied,
        "aligned_age": ages,
        "aligned_from": model.version,
    }
    # the same training's robot: its joint play stays
    stored = store_model(store, result, moved, trace_path, config, extra, model.joint_play)
    said = ", ".join(f"{n} {d:g} s" for n, d in applied.items())
    cod = np.round(result.cod, 4).tolist()
    return (
        stored,
        result,
        moved,
        [
            f"model version {stored.version}: version {model.version} paired again with the "
            f"measured delays ({said}; COD {cod}, was {np.round(first.cod, 4).tolist()}); its "
            "correction jobs pair the signals with these delays"
        ],
    )


def use_delays(hub: Any, model: Any, config: CellConfig) -> None:
    """The hub pairs signals with ``model``'s delays (None: the configured ones)."""
    delays = getattr(hub, "delays", None)
    if isinstance(delays, dict):
        delays.update(model_delays(model, config))


def model_delays(model: Any, config: CellConfig) -> dict[str, float]:
    """The delay of every configured signal to pair with while ``model`` controls: the
    configured ones, and the measured ones its version was aligned with."""
    out = {name: float(s.delay) for name, s in config.signals.items()}
    quality = getattr(model, "quality", None) or {}
    for name, delay in (quality.get("aligned_delay") or {}).items():
        if name in out and isinstance(delay, int | float) and np.isfinite(delay):
            out[name] = float(delay)
    return out
