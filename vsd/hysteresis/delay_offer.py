"""The sample delay a training measured, offered per signal as its ``delay`` (thesis 6.3.3).

The speed model of the hysteresis analysis (two or more speeds per DOF: several speeds or
the dual-speed plan) gives each signal's delay ΔT_s/F per DOF that sees it well — how much
older its data are than the robot pose they were paired with, *after* the configured delay
was taken out (the trace is recorded with it). So the delay to configure is the configured
one plus the measured age.

Offered only when the measurement is sure: the age is larger than ``resolution`` (else
nothing to change), and either its standard error (three or more speeds) puts it at least
``sigmas`` away from zero, or two estimates agree within ``agree``: two or more DOFs that
see the signal, or the signal's own and the robot model's sample delay Δt (−diag ΔT_r, an
estimate from every signal at once); and the delay offered lies in the configurable range
[0, 1] s.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from vsd.hysteresis.determination import HysteresisResult
from vsd.trace import Trace


@dataclass(frozen=True)
class DelayOffer:
    signal: str
    configured: float  # s
    age: float | None  # s the data are older than the configured delay assumed (NaN: none)
    stderr: float | None  # s, with three or more speeds
    dofs: int  # DOFs that measured it
    offered: float | None  # the delay to configure; None: not sure enough (``reason``)
    reason: str

    def as_dict(self) -> dict:
        return {
            "configured": self.configured,
            "measured_age": self.age,
            "stderr": self.stderr,
            "dofs": self.dofs,
            "offered": self.offered,
            "reason": self.reason,
        }


def delay_offers(
    result: HysteresisResult,
    configured: dict[str, float],
    *,
    sigmas: float = 3.0,
    agree: float = 0.005,
    resolution: float = 0.002,
) -> list[DelayOffer]:
    """One offer (or the reason for none) per signal of ``result``."""
    found = result.signal_delay()
    out = []
    for j, name in enumerate(result.signals):
        base = float(configured.get(name, 0.0))
        if found is None:
            out.append(DelayOffer(name, base, None, None, 0, None, "one speed per DOF"))
            continue
        delays, _ = found
        model = result.signal_model
        assert model is not None  # signal_delay() is None without it
        ages, errors = [], []
        for i in range(len(result.dofs)):
            if np.isfinite(delays[i, j]):
                ages.append(-float(delays[i, j]))  # ΔT_s/F < 0: the data are older
                f = abs(float(result.F[i, j]))
                errors.append(float(model.dT_error[i, j]) / f if f > 0 else np.nan)
        whole = None if result.sample_delay is None else -result.sample_delay
        limits = (sigmas, agree, resolution)
        out.append(_offer(name, base, np.array(ages), np.array(errors), whole, *limits))
    return out


def _offer(name, base, ages, errors, whole, sigmas, agree, resolution) -> DelayOffer:
    if not len(ages):
        return DelayOffer(name, base, None, None, 0, None, "no DOF moves it enough")
    stderr = None
    if np.all(np.isfinite(errors)) and np.all(errors > 0):
        weights = 1.0 / errors**2
        age = float(weights @ ages / weights.sum())
        stderr = float(np.sqrt(1.0 / weights.sum()))
    else:
        age = float(np.mean(ages))
    n = len(ages)

    def offer(offered, reason):
        return DelayOffer(name, base, age, stderr, n, offered, reason)

    if abs(age) < resolution:
        return offer(None, f"measured age {age * 1e3:+.1f} ms: the configured delay fits")
    sure_by_error = stderr is not None and abs(age) >= sigmas * stderr
    sure_by_dofs = n >= 2 and float(np.ptp(ages)) <= agree
    sure_by_robot = whole is not None and abs(age - whole) <= agree
    if not (sure_by_error or sure_by_dofs or sure_by_robot):
        why = f"± {stderr * 1e3:.1f} ms" if stderr is not None else f"{n} DOF(s)"
        if whole is not None:
            why += f", the robot model's {whole * 1e3:+.1f} ms"
        return offer(None, f"measured age {age * 1e3:+.1f} ms is not sure ({why})")
    offered = base + age
    if not 0.0 <= offered <= 1.0:
        return offer(None, f"delay {offered * 1e3:+.1f} ms is outside 0 … 1 s")
    return offer(round(offered, 4), f"measured: set delay {offered:.4f} s")


def realigned(trace: Trace, ages: dict[str, float]) -> Trace:
    """The trace with each named signal paired with the pose it belongs to: its data are
    ``ages[name]`` s older than the trace's pairing assumed, so the value that belongs to
    the pose of the row at t is the one stamped t + age — interpolated on the signal's
    values within the row's step (a step's ends are the robot dwelling: held there).
    Missing values stay missing; the others are copied."""
    s = trace.s.copy()
    for name, age in ages.items():
        if not np.isfinite(age):
            raise ValueError(f"signal {name}: the age must be finite, got {age!r}")
        j = trace.signals.index(name)
        for step in trace.steps:
            t, values = trace.t[step.rows], trace.s[step.rows, j]
            have = np.isfinite(values)
            if have.sum() >= 2:
                shifted = np.interp(t + age, t[have], values[have])
                s[step.rows, j] = np.where(have, shifted, np.nan)
    metadata = {**trace.metadata, "realigned": ", ".join(f"{n}:{a:+.4f}" for n, a in ages.items())}
    return replace(trace, s=s, metadata=metadata)
