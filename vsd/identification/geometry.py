"""Form deviations of the work object (thesis 4.7)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def form_deviation(J: np.ndarray, F: np.ndarray, ds: np.ndarray) -> np.ndarray:
    """s_e = (J F)ᵀ Δs − Δs (4.104): the signal deviation left after the correction Jᵀ Δs.

    Zero when Δs is fully explained by a robot displacement; what remains is the share of
    the deviation that no robot movement can remove — a form deviation of the part.
    """
    ds = np.asarray(ds, float)
    return (J @ F).T @ ds - ds


@dataclass(frozen=True)
class FormCheck:
    """Per-signal limits for the expected form deviation (4.7)."""

    signals: list[str]
    limits: np.ndarray  # |s_e| allowed per signal (inf: not checked)

    def violations(self, s_e: np.ndarray) -> list[tuple[str, float, float]]:
        """``(signal, s_e, limit)`` for every signal whose |s_e| exceeds its limit."""
        s_e = np.asarray(s_e, float)
        return [
            (name, float(value), float(limit))
            for name, value, limit in zip(self.signals, s_e, self.limits, strict=True)
            if abs(value) > limit
        ]

    def check(self, J: np.ndarray, F: np.ndarray, ds: np.ndarray):
        """The form deviation of Δs and the list of violated limits."""
        s_e = form_deviation(J, F, ds)
        return s_e, self.violations(s_e)
