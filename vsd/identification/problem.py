"""An identification problem: the trace data a solution method needs, kept in memory.

Everything a reconfiguration needs (after a sensor failure, thesis 4.5) lives here — the
deviations of every training sample, the per-signal linear ranges, the working point and
the noise — so the Jacobian can be re-derived without reading the trace again.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from vsd.identification.linear_range import SignalRange, step_ranges
from vsd.trace import SignalStatistics, Trace


class IdentificationError(ValueError):
    """The data or the request cannot give a Jacobian; the message says why."""


@dataclass(frozen=True)
class Deactivation:
    """What to leave out (thesis 4.5): signals for all DOFs, signal/DOF pairs, DOFs."""

    signals: frozenset[str] = frozenset()
    pairs: frozenset[tuple[str, str]] = frozenset()  # (signal, dof)
    dofs: frozenset[str] = frozenset()

    @classmethod
    def of(cls, signals=(), pairs=(), dofs=()) -> Deactivation:
        return cls(frozenset(signals), frozenset(tuple(p) for p in pairs), frozenset(dofs))

    def is_empty(self) -> bool:
        return not (self.signals or self.pairs or self.dofs)


@dataclass
class IdentificationProblem:
    """Training deviations ΔR (k×m), ΔS (k×n), the DOF each row's step moves, and context."""

    dofs: list[str]
    signals: list[str]
    dR: np.ndarray
    dS: np.ndarray
    step_dof: np.ndarray  # for each row, the index of the DOF its step moves
    s0: np.ndarray
    r0: np.ndarray
    noise: np.ndarray
    nominal: list[SignalStatistics] = field(default_factory=list)
    range_check: bool = True

    @classmethod
    def from_trace(
        cls, trace: Trace, *, range_check: bool = True, exclude_dofs=()
    ) -> IdentificationProblem:
        """Set up from a trace. ``exclude_dofs`` re-identifies without those DOFs' data
        (their steps and their columns removed, thesis 4.61)."""
        unknown = set(exclude_dofs) - set(trace.dofs)
        if unknown:
            raise IdentificationError(f"unknown DOF(s) to exclude: {', '.join(sorted(unknown))}")
        dofs = [d for d in trace.trained_dofs if d not in set(exclude_dofs)]
        if not dofs:
            raise IdentificationError("the trace has no training step (only nominal samples)")
        columns = [trace.dofs.index(d) for d in dofs]
        blocks = [trace.rows_of_dof(d) for d in dofs]
        rows = np.concatenate(blocks)
        step_dof = np.concatenate([np.full(len(b), i) for i, b in enumerate(blocks)])
        dR_all, dS = trace.deviations(rows)
        stats = trace.nominal_statistics()  # σ is NaN without a nominal step
        noise = np.array([st.sigma for st in stats])
        nominal = stats if trace.has_nominal else []
        return cls(
            dofs=dofs,
            signals=list(trace.signals),
            dR=np.ascontiguousarray(dR_all[:, columns]),
            dS=np.ascontiguousarray(dS),
            step_dof=step_dof,
            s0=trace.s0,
            r0=trace.r0[columns],
            noise=noise,
            nominal=nominal,
            range_check=range_check,
        )

    @classmethod
    def from_arrays(
        cls,
        dR: np.ndarray,
        dS: np.ndarray,
        step_dof: np.ndarray,
        *,
        dofs: list[str] | None = None,
        signals: list[str] | None = None,
        noise: np.ndarray | None = None,
        range_check: bool = False,
    ) -> IdentificationProblem:
        """Set up from plain deviation arrays (a notebook, a test, the daemon's buffers)."""
        dR = np.asarray(dR, float)
        dS = np.asarray(dS, float)
        if dR.ndim == 1:
            dR = dR[:, None]
        m, n = dR.shape[1], dS.shape[1]
        return cls(
            dofs=list(dofs or [f"dof{i + 1}" for i in range(m)]),
            signals=list(signals or [f"s{j + 1}" for j in range(n)]),
            dR=dR,
            dS=dS,
            step_dof=np.asarray(step_dof, int),
            s0=np.zeros(n),
            r0=np.zeros(m),
            noise=np.full(n, np.nan) if noise is None else np.asarray(noise, float),
            range_check=range_check,
        )

    @property
    def m(self) -> int:
        return len(self.dofs)

    @property
    def n(self) -> int:
        return len(self.signals)

    def dof_index(self, dof: str) -> int:
        try:
            return self.dofs.index(dof)
        except ValueError:
            raise IdentificationError(
                f"unknown DOF {dof!r} (trained: {', '.join(self.dofs)})"
            ) from None

    def signal_index(self, signal: str) -> int:
        try:
            return self.signals.index(signal)
        except ValueError:
            raise IdentificationError(
                f"unknown signal {signal!r} (known: {', '.join(self.signals)})"
            ) from None

    def without_dof(self, dof: str) -> IdentificationProblem:
        """The same problem without a DOF's training step and column (thesis 4.61)."""
        i = self.dof_index(dof)
        keep_rows = self.step_dof != i
        keep_cols = [c for c in range(self.m) if c != i]
        step_dof = self.step_dof[keep_rows]
        return IdentificationProblem(
            dofs=[self.dofs[c] for c in keep_cols],
            signals=list(self.signals),
            dR=self.dR[keep_rows][:, keep_cols],
            dS=self.dS[keep_rows],
            step_dof=np.where(step_dof > i, step_dof - 1, step_dof),
            s0=self.s0,
            r0=self.r0[keep_cols],
            noise=self.noise,
            nominal=self.nominal,
            range_check=self.range_check,
        )

    # -- linear ranges (4.2) ------------------------------------------------------------

    @cached_property
    def signal_ranges(self) -> dict[str, list[SignalRange]]:
        """Per DOF, where each signal is linear in it, and whether it carries the DOF."""
        steps = []
        for i in range(self.m):
            rows = np.flatnonzero(self.step_dof == i)
            if len(rows) and rows[-1] - rows[0] + 1 == len(rows):
                rows = slice(int(rows[0]), int(rows[-1]) + 1)  # one block: views, no copies
            steps.append((self.dR[rows, i], self.dS[rows]))
        found = step_ranges(steps)
        return {
            dof: [
                SignalRange(signal, *limits, carries=bool(step.carries[j]))
                for j, (signal, limits) in enumerate(zip(self.signals, step.ranges, strict=True))
            ]
            for dof, step in zip(self.dofs, found, strict=True)
        }

    def trained_range(self, dof: str) -> tuple[float, float]:
        return self._trained_ranges[self.dof_index(dof)]

    @cached_property
    def _trained_ranges(self) -> list[tuple[float, float]]:
        out = []
        for i in range(self.m):
            x = self.dR[self.step_dof == i, i]
            out.append((float(x.min()), float(x.max())) if len(x) else (0.0, 0.0))
        return out

    def linear_ranges(self, used_signals: np.ndarray) -> dict[str, tuple[float, float]]:
        """Per DOF the range where every used signal that carries the DOF is linear (the
        intersection); the trained range without the range check (nothing is computed)."""
        out = {}
        for dof in self.dofs:
            lo, hi = self.trained_range(dof)
            if self.range_check:
                for j, rng in enumerate(self.signal_ranges[dof]):
                    if used_signals[j] and rng.carries:
                        lo, hi = max(lo, rng.low), min(hi, rng.high)
            out[dof] = (lo, hi) if lo <= hi else (0.0, 0.0)
        return out

    def rows_in_range(self, used_signals: np.ndarray, ranges=None) -> np.ndarray:
        """Boolean mask of the training rows that lie inside their DOF's linear range
        (``ranges`` as from :meth:`linear_ranges`, computed when not given)."""
        if not self.range_check:
            return np.ones(len(self.dR), bool)
        ranges = self.linear_ranges(used_signals) if ranges is None else ranges
        keep = np.zeros(len(self.dR), bool)
        for i, dof in enumerate(self.dofs):
            lo, hi = ranges[dof]
            rows = self.step_dof == i
            x = self.dR[:, i]
            keep |= rows & (x >= lo) & (x <= hi)
        return keep
