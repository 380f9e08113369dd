"""The result of an identification and its quality measures (thesis 4.4, 4.7, 5.42)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vsd.identification.linalg import condition_number


@dataclass
class IdentificationResult:
    """J (n×m, Δr = Jᵀ Δs), the Feature Jacobian F (m×n) and how good the solution is."""

    method: str
    dofs: list[str]
    signals: list[str]
    J: np.ndarray
    F: np.ndarray
    rss: np.ndarray  # residual square sum per DOF (4.45)
    tss: np.ndarray  # total square sum per DOF about its mean
    samples: int
    samples_per_dof: np.ndarray
    s0: np.ndarray
    r0: np.ndarray
    noise: np.ndarray
    linear_range: dict[str, tuple[float, float]]
    lambdas: np.ndarray | None = None
    weights: np.ndarray | None = None
    disabled_signals: list[str] = field(default_factory=list)
    disabled_pairs: list[tuple[str, str]] = field(default_factory=list)
    disabled_dofs: list[str] = field(default_factory=list)
    identified: str = ""  # how a cell's settings got it (vsd.identification.configured)

    # -- quality ------------------------------------------------------------------------

    @property
    def cod(self) -> np.ndarray:
        """Coefficient of determination per DOF: 1 − RSS/TSS (4.49)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.tss > 0, 1.0 - self.rss / self.tss, np.nan)

    @property
    def cod_total(self) -> float:
        """Product of the per-DOF CODs (4.50)."""
        return float(np.prod(self.cod))

    @property
    def condition(self) -> float:
        """κ(J), ∞ when a column is zero (a disabled DOF)."""
        return condition_number(self.J)

    @property
    def nonzero(self) -> np.ndarray:
        """Number of non-zero weights per DOF (sparsity, 4.6.2.4)."""
        return np.count_nonzero(self.J, axis=0)

    def reconstruction_noise(self, noise: np.ndarray | None = None) -> np.ndarray:
        """σ of each reconstructed DOF from independent signal noises (5.42)."""
        sigma = self.noise if noise is None else np.asarray(noise, float)
        return np.sqrt((self.J**2 * sigma[:, None] ** 2).sum(axis=0))

    def form_sensitivity(self) -> np.ndarray:
        """Per DOF Σ|J_ji|: the largest correction a unit form deviation of the signals can
        cause. A solution that balances signals against each other (4.70) shows here."""
        return np.abs(self.J).sum(axis=0)

    # -- use ----------------------------------------------------------------------------

    def correction(self, ds: np.ndarray) -> np.ndarray:
        """Δr = Jᵀ Δs (4.13)."""
        return self.J.T @ np.asarray(ds, float)

    def to_json(self) -> dict:
        """The ``vsd identify --json`` object (docs/cli-json.md)."""
        kappa = self.condition
        return {
            "method": self.method,
            "dofs": list(self.dofs),
            "signals": list(self.signals),
            "jacobian": _matrix(self.J),
            "feature_jacobian": _matrix(self.F),
            "rss": json_vector(self.rss),
            "cod": json_vector(self.cod),
            "cod_total": json_number(self.cod_total),
            "condition": None if math.isinf(kappa) else kappa,
            "lambda": None if self.lambdas is None else json_vector(self.lambdas),
            "nonzero": [int(v) for v in self.nonzero],
            "s0": json_vector(self.s0),
            "r0": json_vector(self.r0),
            "noise": json_vector(self.noise),
            "samples": int(self.samples),
            "linear_range": {
                d: [float(lo), float(hi)] for d, (lo, hi) in self.linear_range.items()
            },
            "samples_per_dof": [int(v) for v in self.samples_per_dof],
            "reconstruction_noise": json_vector(self.reconstruction_noise()),
            "form_sensitivity": json_vector(self.form_sensitivity()),
            "weights": None if self.weights is None else json_vector(self.weights),
            "disabled": {
                "signals": list(self.disabled_signals),
                "pairs": [f"{s}:{d}" for s, d in self.disabled_pairs],
                "dofs": list(self.disabled_dofs),
            },
        }


def json_number(value: float | None):
    """A float for JSON: missing and non-finite values become null."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def json_vector(values) -> list:
    return [json_number(v) for v in np.asarray(values, float).ravel()]


def _matrix(values) -> list:
    return [json_vector(row) for row in np.atleast_2d(np.asarray(values, float))]
