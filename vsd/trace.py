"""Trace data: what a training records (thesis 4.2), held as plain arrays.

A trace is a sequence of samples. Each sample belongs to a step: ``nominal`` (standstill at
the working point) or the name of the DOF that the step moves. Values are stored absolute,
as recorded; the working point (s0, r0) and the deviations (ΔR, ΔS) are derived from them.
Missing signal values are NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

NOMINAL = "nominal"


@dataclass(frozen=True)
class Step:
    """One training step: consecutive rows ``start:stop`` that move ``dof`` (or are nominal)."""

    name: str
    start: int
    stop: int

    @property
    def rows(self) -> slice:
        return slice(self.start, self.stop)

    def __len__(self) -> int:
        return self.stop - self.start


@dataclass(frozen=True)
class SignalStatistics:
    """Statistics of one signal over the nominal step: how good the sensor behind it is."""

    name: str
    count: int
    missing: int
    mean: float
    sigma: float
    minimum: float
    maximum: float

    @property
    def peak_to_peak(self) -> float:
        return self.maximum - self.minimum


@dataclass
class Trace:
    """Robot positions and signal values per sample, with step labels and timestamps.

    ``r`` is k×m (robot pose as reported), ``s`` is k×n (signal values, NaN = missing),
    ``t`` is k seconds, ``step_of_row`` gives for each row the index into ``steps``.
    """

    dofs: list[str]
    signals: list[str]
    t: np.ndarray
    r: np.ndarray
    s: np.ndarray
    steps: list[Step]
    metadata: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=float)
        self.r = np.asarray(self.r, dtype=float).reshape(len(self.t), len(self.dofs))
        self.s = np.asarray(self.s, dtype=float).reshape(len(self.t), len(self.signals))
        covered = sum(len(step) for step in self.steps)
        if covered != len(self.t):
            raise ValueError(f"steps cover {covered} rows, the trace has {len(self.t)}")
        for step in self.steps:
            if step.name != NOMINAL and step.name not in self.dofs:
                raise ValueError(f"step {step.name!r} names no DOF of the trace")

    # -- construction -------------------------------------------------------------------

    @classmethod
    def from_blocks(
        cls,
        dofs: list[str],
        signals: list[str],
        blocks: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]],
        metadata: dict[str, str] | None = None,
    ) -> Trace:
        """Build a trace from ``(step name, t, r, s)`` blocks in recording order."""
        steps: list[Step] = []
        start = 0
        for name, t, _, _ in blocks:
            steps.append(Step(name, start, start + len(t)))
            start += len(t)
        m, n = len(dofs), len(signals)
        return cls(
            dofs=list(dofs),
            signals=list(signals),
            t=np.concatenate([np.asarray(b[1], float) for b in blocks]) if blocks else [],
            r=np.vstack([np.asarray(b[2], float).reshape(-1, m) for b in blocks])
            if blocks
            else np.empty((0, m)),
            s=np.vstack([np.asarray(b[3], float).reshape(-1, n) for b in blocks])
            if blocks
            else np.empty((0, n)),
            steps=steps,
            metadata=dict(metadata or {}),
        )

    # -- the working point --------------------------------------------------------------

    @property
    def has_nominal(self) -> bool:
        return any(step.name == NOMINAL for step in self.steps)

    def nominal_rows(self) -> np.ndarray:
        return self._rows_of(lambda name: name == NOMINAL)

    def training_rows(self) -> np.ndarray:
        return self._rows_of(lambda name: name != NOMINAL)

    def rows_of_dof(self, dof: str) -> np.ndarray:
        return self._rows_of(lambda name: name == dof)

    def _rows_of(self, keep) -> np.ndarray:
        parts = [np.arange(st.start, st.stop) for st in self.steps if keep(st.name)]
        return np.concatenate(parts) if parts else np.empty(0, dtype=int)

    @property
    def s0(self) -> np.ndarray:
        """Nominal signal values: mean over the nominal step, 0 without one."""
        rows = self.nominal_rows()
        if len(rows) == 0:
            return np.zeros(len(self.signals))
        return _nanmean_columns(self.s[rows])

    @property
    def r0(self) -> np.ndarray:
        """Nominal robot position: mean over the nominal step, 0 without one."""
        rows = self.nominal_rows()
        if len(rows) == 0:
            return np.zeros(len(self.dofs))
        return self.r[rows].mean(axis=0)

    @property
    def noise(self) -> np.ndarray:
        """Noise σ of each signal over the nominal step (NaN where it cannot be estimated)."""
        return np.array([st.sigma for st in self.nominal_statistics()])

    def nominal_statistics(self) -> list[SignalStatistics]:
        rows = self.nominal_rows()
        values = self.s[rows]
        stats = []
        for j, name in enumerate(self.signals):
            column = values[:, j]
            present = column[~np.isnan(column)]
            count = len(present)
            stats.append(
                SignalStatistics(
                    name=name,
                    count=count,
                    missing=len(column) - count,
                    mean=float(present.mean()) if count else math.nan,
                    sigma=float(present.std(ddof=1)) if count > 1 else math.nan,
                    minimum=float(present.min()) if count else math.nan,
                    maximum=float(present.max()) if count else math.nan,
                )
            )
        return stats

    # -- deviations ---------------------------------------------------------------------

    @property
    def trained_dofs(self) -> list[str]:
        """DOFs that have at least one training step, in column order."""
        names = {st.name for st in self.steps}
        return [d for d in self.dofs if d in names]

    def deviations(self, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """ΔR and ΔS for the given rows (all training rows by default)."""
        if rows is None:
            rows = self.training_rows()
        if isinstance(rows, slice):
            rows = np.arange(len(self.t))[rows]
        rows = np.asarray(rows)
        r0, s0 = self.r0, self.s0
        one_run = rows.dtype != bool and len(rows) and rows[-1] - rows[0] + 1 == len(rows)
        if one_run and np.all(np.diff(rows) == 1):  # the usual trace: no gather
            part = slice(int(rows[0]), int(rows[-1]) + 1)
            return self.r[part] - r0, self.s[part] - s0
        dR, dS = self.r[rows], self.s[rows]  # copies; subtracted in place (big traces)
        dR -= r0
        dS -= s0
        return dR, dS

    def __len__(self) -> int:
        return len(self.t)


def _nanmean_columns(values: np.ndarray) -> np.ndarray:
    """Column means ignoring NaN; NaN (without a warning) for a column with no value."""
    present = ~np.isnan(values)
    counts = present.sum(axis=0)
    sums = np.where(present, values, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
