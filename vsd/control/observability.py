"""When sensors fail during control (thesis 7.2): deactivate their signals, re-derive J from
the Feature Jacobian in memory, and say whether every controlled DOF is still observable."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vsd.identification.linalg import condition_number, pinv


@dataclass(frozen=True)
class Rederived:
    J: np.ndarray  # n×m with zero rows for the deactivated signals
    observable: bool
    condition: float
    reason: str | None


def rederive(
    F: np.ndarray,
    dofs: list[str],
    signals: list[str],
    failed: set[str],
    max_condition: float = 1e3,
    weights=None,
) -> Rederived:
    """J = W (F W)⁺ over the signals still working (W: 1/σ weights when given), with the
    failed signals' rows zero. Not observable when a DOF no longer moves any working signal,
    or the remaining problem is too ill-conditioned to trust."""
    F = np.asarray(F, float)
    unknown = set(failed) - set(signals)
    if unknown:
        raise ValueError(f"unknown signals: {', '.join(sorted(unknown))}")
    working = np.array([s not in failed for s in signals])
    w = np.ones(len(signals)) if weights is None else 1.0 / np.asarray(weights, float)
    Fw = F[:, working] * w[working]
    J = np.zeros((len(signals), len(dofs)))
    if not working.any():
        return Rederived(J, False, float("inf"), "no working signal left")
    blind = [d for d, row in zip(dofs, Fw, strict=True) if not np.any(np.abs(row) > 1e-12)]
    if blind:
        return Rederived(J, False, float("inf"), f"no working signal sees {', '.join(blind)}")
    J[working] = w[working][:, None] * pinv(Fw)
    # fewer working signals than DOFs: rank deficient, though the SVD of so few rows
    # (as many singular values as rows) would call it well conditioned
    kappa = condition_number(J[working]) if working.sum() >= len(dofs) else float("inf")
    if not kappa <= max_condition:
        # the DOF the working signals see least (its column of J is the largest: small
        # signal changes would mean large moves)
        weakest = dofs[int(np.argmax(np.linalg.norm(J[working], axis=0)))]
        return Rederived(
            J,
            False,
            kappa,
            f"the working signals leave J ill-conditioned (κ = {kappa:.3g} > {max_condition:g});"
            f" {weakest} is barely seen by them",
        )
    return Rederived(J, True, kappa, None)
