"""J without failed signals, solved by the cell's configured method (thesis 4.5.2).

For the inverse-type methods the Feature Jacobian is all that is needed: F⁺ (feature) or
W (F W)⁺ (weighted) over the working signals. The direct-type methods (direct, ridge, lasso)
solve S J = R on the training data, and the right re-solve without a signal is that solution
on the data without its column — not an inversion of F, which is another method. So the
direct-type re-solve keeps the training problem in memory and solves it again.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vsd.control.observability import Rederived, rederive
from vsd.identification.linalg import condition_number
from vsd.identification.methods import identify
from vsd.identification.problem import Deactivation, IdentificationError, IdentificationProblem

DIRECT_TYPES = ("direct", "ridge", "lasso")


@dataclass
class MethodResolver:
    """``resolver(failed)`` → Rederived, by ``method``. ``problem`` (the training data) is
    needed for the direct types; without it they fall back to W (F W)⁺ (and say so in
    ``fallback``). Results are cached per failed set (a sensor that comes and goes)."""

    method: str
    F: np.ndarray
    dofs: list[str]
    signals: list[str]
    noise: np.ndarray
    max_condition: float = 100.0
    problem: IdentificationProblem | None = None
    deactivation: Deactivation = field(default_factory=Deactivation)
    options: dict = field(default_factory=dict)  # lam / cod_drop for ridge and lasso
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def fallback(self) -> bool:
        return self.method in DIRECT_TYPES and self.problem is None

    def __call__(self, failed: set[str]) -> Rederived:
        key = frozenset(failed)
        if key not in self._cache:
            self._cache[key] = self._solve(set(failed))
        return self._cache[key]

    def _solve(self, failed: set[str]) -> Rederived:
        unknown = failed - set(self.signals)
        if unknown:
            raise ValueError(f"unknown signals: {', '.join(sorted(unknown))}")
        if self.method not in DIRECT_TYPES or self.problem is None:
            weights = None if self.method == "feature" else self.noise
            return rederive(self.F, self.dofs, self.signals, failed, self.max_condition, weights)
        # the same observability test as the inversion: a DOF no working signal sees
        seen = rederive(self.F, self.dofs, self.signals, failed, np.inf)
        if not seen.observable:
            return seen
        deactivation = Deactivation(
            self.deactivation.signals | frozenset(failed),
            self.deactivation.pairs,
            self.deactivation.dofs,
        )
        try:
            result = identify(self.problem, self.method, deactivation=deactivation, **self.options)
        except (IdentificationError, ValueError, np.linalg.LinAlgError) as exc:
            return Rederived(
                np.zeros_like(self.F.T), False, float("inf"), f"re-solve failed: {exc}"
            )
        J = _align(result, self.dofs, self.signals)
        working = np.array([s not in failed for s in self.signals])
        kappa = condition_number(J[working])
        if not kappa <= self.max_condition:
            return Rederived(
                J,
                False,
                kappa,
                f"the working signals leave J ill-conditioned (κ = {kappa:.3g} > "
                f"{self.max_condition:g})",
            )
        return Rederived(J, True, kappa, None)


def _align(result, dofs: list[str], signals: list[str]) -> np.ndarray:
    """The result's J in the model's row and column order."""
    J = np.zeros((len(signals), len(dofs)))
    rows = [result.signals.index(s) for s in signals]
    for c, dof in enumerate(dofs):
        J[:, c] = result.J[rows, result.dofs.index(dof)]
    return J
