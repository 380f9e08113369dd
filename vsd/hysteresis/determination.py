"""Hysteresis determination, speed model and compensation (thesis 6.1–6.3).

Per DOF step and speed group: one line with a common slope g and separate intercepts
h_f (forward) and h_b (backward) through the constant-speed samples of every signal;
h = (h_f − h_b)/2 (signed). Rows of H_s are DOFs, columns signals. The slopes are the
hysteresis-free Feature Jacobian F, J = F⁺ takes everything to robot space (H_r = H_s J).
Over several speeds, H(v) = ΔT·v + H0 per element (6.7, 6.8): ΔT is the sample delay
(its diagonal mean Δt; positive when the robot position is sampled before the sensor
data), H0 the mechanical hysteresis of the gears.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vsd.hysteresis.robust import RobustFit, robust_fits
from vsd.hysteresis.segments import SETTLE, steady_motion
from vsd.identification.linalg import pinv
from vsd.identification.problem import IdentificationError
from vsd.trace import NOMINAL, Trace

MIN_SAMPLES_PER_DIRECTION = 5
SENSITIVITY_SHARE = 0.1  # |F| below this share of a DOF's strongest signal: no signal delay


@dataclass
class SpeedEntry:
    """The hysteresis of one DOF step at one speed (one trace's step, one speed group)."""

    dof: str
    speed: float
    h_s: np.ndarray  # n
    h_f: np.ndarray  # n intercepts of the forward line
    h_b: np.ndarray
    slope: np.ndarray  # n: the Feature Jacobian row seen at this speed
    samples: int
    trace: int  # index of the trace it came from
    step: int  # index of the step in that trace
    rows: np.ndarray = field(repr=False)  # trace rows used
    forward: np.ndarray = field(repr=False)


@dataclass
class SpeedModel:
    """H(v) = ΔT·v + H0 per element, with standard errors where there are ≥ 3 speeds."""

    dT: np.ndarray
    H0: np.ndarray
    dT_error: np.ndarray
    H0_error: np.ndarray


@dataclass
class HysteresisResult:
    dofs: list[str]
    signals: list[str]
    entries: list[SpeedEntry]
    F: np.ndarray  # m×n from the slopes
    J: np.ndarray  # n×m = F⁺
    H_s: np.ndarray  # m×n at each DOF's first speed
    H_r: np.ndarray  # m×m
    signal_model: SpeedModel | None
    robot_model: SpeedModel | None
    notes: list[str]

    @property
    def sample_delay(self) -> float | None:
        """Δt: mean of diag(ΔT_r) over the DOFs with a speed model."""
        if self.robot_model is None:
            return None
        diagonal = np.diag(self.robot_model.dT)
        diagonal = diagonal[np.isfinite(diagonal)]
        return float(diagonal.mean()) if len(diagonal) else None

    def signal_delay(self) -> tuple[np.ndarray, list[list[str | None]]] | None:
        """ΔT_s / F (m×n) where the sensitivity is large enough; NaN and a reason elsewhere."""
        if self.signal_model is None:
            return None
        out = np.full_like(self.F, np.nan)
        reasons: list[list[str | None]] = []
        for i, dof in enumerate(self.dofs):
            row = []
            strongest = np.nanmax(np.abs(self.F[i])) if np.isfinite(self.F[i]).any() else 0.0
            for j in range(len(self.signals)):
                f, dt = self.F[i, j], self.signal_model.dT[i, j]
                if not np.isfinite(dt):
                    row.append(f"no speed model for {dof}")
                elif not abs(f) >= SENSITIVITY_SHARE * strongest or f == 0:
                    row.append(f"sensitivity {f:.3g} too small for {dof}")
                else:
                    out[i, j] = dt / f
                    row.append(None)
            reasons.append(row)
        return out, reasons


def determine(
    traces: list[Trace], robust: str = "huber", settle: float = SETTLE
) -> HysteresisResult:
    """Hysteresis of one or more traces of the same cell (same DOFs and signals)."""
    if not traces:
        raise IdentificationError("no trace to analyse")
    first = traces[0]
    for index, trace in enumerate(traces[1:], start=2):
        if trace.signals != first.signals or trace.trained_dofs != first.trained_dofs:
            raise IdentificationError(
                f"trace {index} has other DOFs or signals than trace 1 "
                f"({trace.trained_dofs}/{trace.signals} vs {first.trained_dofs}/{first.signals})"
            )
    dofs, signals = list(first.trained_dofs), list(first.signals)
    if not dofs:
        raise IdentificationError("the trace has no training step (only nominal samples)")
    selections: list[_Selection] = []
    notes: list[str] = []
    for index, trace in enumerate(traces):
        for number, step in enumerate(trace.steps):
            if step.name == NOMINAL:
                continue
            found = _step_selections(trace, index, number, settle)
            if not found:
                notes.append(
                    f"trace {index + 1}, step {step.name} at rows {step.start}–"
                    f"{step.stop}: no constant-speed motion in both directions"
                )
            selections.extend(found)
    # one padded stack of all steps and speeds: a few numpy calls per iteration, not per step
    fits = robust_fits([(selection.X, selection.Y) for selection in selections], robust)
    entries = [s.entry(fit) for s, fit in zip(selections, fits, strict=True)]
    m, n = len(dofs), len(signals)
    F = np.full((m, n), np.nan)
    H_s = np.full((m, n), np.nan)
    for i, dof in enumerate(dofs):
        mine = [e for e in entries if e.dof == dof]
        if not mine:
            notes.append(f"{dof}: no hysteresis (no usable constant-speed samples)")
            continue
        counts = np.array([e.samples for e in mine], float)
        F[i] = np.average(np.array([e.slope for e in mine]), axis=0, weights=counts)
        H_s[i] = mine[0].h_s
    if np.isnan(F).all():
        raise IdentificationError("no DOF step has constant-speed motion in both directions")
    J = pinv(np.nan_to_num(F))
    H_r = H_s @ J
    signal_model, robot_model = _speed_models(dofs, entries, J)
    return HysteresisResult(
        dofs, signals, entries, F, J, H_s, H_r, signal_model, robot_model, notes
    )


@dataclass(frozen=True)
class _Selection:
    """The constant-speed samples of one DOF step at one speed, and their line problem:
    columns of X are the position, forward and backward; Y holds the signals."""

    dof: str
    speed: float
    X: np.ndarray
    Y: np.ndarray
    trace: int
    step: int
    rows: np.ndarray
    forward: np.ndarray

    def entry(self, fit: RobustFit) -> SpeedEntry:
        slope, h_f, h_b = fit.coefficients
        return SpeedEntry(
            self.dof,
            self.speed,
            (h_f - h_b) / 2,
            h_f,
            h_b,
            slope,
            len(self.rows),
            self.trace,
            self.step,
            self.rows,
            self.forward,
        )


def _step_selections(trace: Trace, index: int, number: int, settle: float) -> list[_Selection]:
    step = trace.steps[number]
    rows = np.arange(step.start, step.stop)
    dr, ds = trace.deviations(rows)
    x = dr[:, trace.dofs.index(step.name)]
    motion = steady_motion(trace.t[rows], x, settle=settle)
    out = []
    for g, speed in enumerate(motion.speeds):
        use = motion.steady & (motion.group == g)
        forward = motion.forward[use]
        if min(forward.sum(), (~forward).sum()) < MIN_SAMPLES_PER_DIRECTION:
            continue
        X = np.column_stack([x[use], forward, ~forward]).astype(float)
        out.append(
            _Selection(step.name, float(speed), X, ds[use], index, number, rows[use], forward)
        )
    return out


def _speed_models(dofs, entries, J):
    """Fit h(v) = ΔT·v + H0 per DOF over its speeds, in signal space and in robot space."""
    m = len(dofs)
    n = J.shape[0]
    parts = {
        name: np.full(shape, np.nan)
        for name, shape in (
            ("dT_s", (m, n)),
            ("H_s0", (m, n)),
            ("se_dT_s", (m, n)),
            ("se_H_s0", (m, n)),
            ("dT_r", (m, m)),
            ("H_r0", (m, m)),
            ("se_dT_r", (m, m)),
            ("se_H_r0", (m, m)),
        )
    }
    any_model = False
    for i, dof in enumerate(dofs):
        mine = [e for e in entries if e.dof == dof]
        v = np.array([e.speed for e in mine])
        if len(np.unique(np.round(v, 9))) < 2:
            continue
        any_model = True
        h_s = np.array([e.h_s for e in mine])
        for space, h in (("s", h_s), ("r", h_s @ J)):
            slope, offset, se_slope, se_offset = _line(v, h)
            parts[f"dT_{space}"][i], parts[f"H_{space}0"][i] = slope, offset
            parts[f"se_dT_{space}"][i], parts[f"se_H_{space}0"][i] = se_slope, se_offset
    if not any_model:
        return None, None
    signal = SpeedModel(parts["dT_s"], parts["H_s0"], parts["se_dT_s"], parts["se_H_s0"])
    robot = SpeedModel(parts["dT_r"], parts["H_r0"], parts["se_dT_r"], parts["se_H_r0"])
    return signal, robot


def _line(v: np.ndarray, h: np.ndarray):
    """Least-squares h = a·v + b per column; standard errors need more than two points."""
    X = np.column_stack([v, np.ones_like(v)])
    coef, *_ = np.linalg.lstsq(X, h, rcond=None)
    k = len(v)
    se = np.full((2, h.shape[1]), np.nan)
    if k > 2:
        residual = h - X @ coef
        variance = (residual * residual).sum(axis=0) / (k - 2)
        cov = np.linalg.inv(X.T @ X)
        se = np.sqrt(np.outer(np.diag(cov), variance))
    return coef[0], coef[1], se[0], se[1]


def compensate(trace: Trace, robust: str = "huber", settle: float = SETTLE):
    """Determine the hysteresis of one trace and take it out: (compensated trace, result)."""
    result = determine([trace], robust, settle)
    return apply_compensation(trace, result), result


def apply_compensation(trace: Trace, result: HysteresisResult, index: int = 0) -> Trace:
    """The trace with the hysteresis taken out (6.3.2): of every DOF step, the constant-speed
    samples with h_f subtracted from the forward and h_b from the backward ones, so both
    directions' lines run through the working point. Samples taken while the robot
    accelerated or turned are left out; the nominal step is kept as it is. A step without
    usable constant-speed motion is kept unchanged (listed in the result's notes).
    ``index`` says which of the traces given to :func:`determine` this one is."""
    entries = [e for e in result.entries if e.trace == index]
    s = trace.s.copy()
    keep = np.zeros(len(trace), bool)
    keep[trace.nominal_rows()] = True
    for entry in entries:
        shift = np.where(entry.forward[:, None], entry.h_f, entry.h_b)
        s[entry.rows] -= shift
        keep[entry.rows] = True
    analysed = {entry.step for entry in entries}
    for number, step in enumerate(trace.steps):
        if number not in analysed:
            keep[step.start : step.stop] = True  # could not be analysed: leave it as recorded
    blocks = []
    for step in trace.steps:
        rows = np.arange(step.start, step.stop)
        rows = rows[keep[rows]]
        if len(rows):
            blocks.append((step.name, trace.t[rows], trace.r[rows], s[rows]))
    metadata = dict(trace.metadata, hysteresis="compensated")
    return Trace.from_blocks(trace.dofs, trace.signals, blocks, metadata)
