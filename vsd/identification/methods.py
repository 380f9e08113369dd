"""The five solution methods (thesis 4.3, 4.6.2), each an estimator with ``fit(problem)``.

- ``FeatureInverse``  J = F⁺, F from per-DOF-step regressions through the origin (4.3.2)
- ``WeightedInverse`` J = W (F W)⁺, W = diag(1/w), w = noise σ or user weights (4.3.3)
- ``DirectLeastSquares`` S J = R in the least-squares sense over all steps (4.3.1)
- ``Ridge``  min ‖S j − r‖² + λ ‖j‖² per DOF (4.6.2.3)
- ``Lasso``  min ‖S j − r‖² + λ ‖j‖₁ per DOF, λ given or from a COD drop share p (4.6.2.4)

All return an :class:`IdentificationResult` of the same shape.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vsd.identification.lasso_path import lasso_path
from vsd.identification.linalg import PINV_RTOL, lstsq, pinv
from vsd.identification.linear_range import resolution
from vsd.identification.problem import Deactivation, IdentificationError, IdentificationProblem
from vsd.identification.result import IdentificationResult

DEFAULT_COD_DROP = 0.05  # the thesis' example share (4.6.2.4)

# A signal whose noise σ estimate is exactly 0 (a quantised value that never changed at
# standstill) gets this share of the largest σ, so that 1/σ stays finite.
_ZERO_NOISE_SHARE = 1e-6


@dataclass(frozen=True)
class _Setup:
    """What every method needs after deactivation and range selection."""

    problem: IdentificationProblem
    deactivation: Deactivation
    used: np.ndarray  # bool n: signals used at all
    active: np.ndarray  # bool n×m: signal j used for DOF i
    rows: np.ndarray  # bool k: training rows inside the linear ranges
    F: np.ndarray  # m×n Feature Jacobian (zero columns for unused signals)
    ranges: dict[str, tuple[float, float]]
    missing: np.ndarray  # bool k×n: NaN in ΔS
    _row_masks: dict = field(default_factory=dict, compare=False, repr=False)

    def dof_rows(self, i: int) -> np.ndarray:
        """Rows used for DOF i: in range and with every signal active for i present (one
        mask per set of active signals, shared by the DOFs that have it)."""
        key = self.active[:, i].tobytes()
        if key not in self._row_masks:
            absent = self.missing[:, self.active[:, i]].any(axis=1)
            self._row_masks[key] = self.rows & ~absent if absent.any() else self.rows
        return self._row_masks[key]


def _setup(problem: IdentificationProblem, deactivation: Deactivation, allow_pairs: bool):
    for name in deactivation.signals:
        problem.signal_index(name)
    for name in deactivation.dofs:
        problem.dof_index(name)
    if deactivation.pairs and not allow_pairs:
        raise IdentificationError(
            "deactivating a signal for one DOF only works with the direct, ridge and lasso "
            "methods: the inversion of F cannot be split per DOF (thesis 4.5.2)"
        )
    used = np.array([s not in deactivation.signals for s in problem.signals])
    if not used.any():
        raise IdentificationError("every signal is deactivated")
    active = np.repeat(used[:, None], problem.m, axis=1)
    for signal, dof in deactivation.pairs:
        active[problem.signal_index(signal), problem.dof_index(dof)] = False
    missing = np.isnan(problem.dS)
    _check_signals_present(problem, used, missing)
    ranges = problem.linear_ranges(used)
    _check_ranges(problem, used, ranges)
    rows = problem.rows_in_range(used, ranges)
    F = feature_jacobian(problem, rows, used)
    return _Setup(problem, deactivation, used, active, rows, F, ranges, missing)


def _take(A: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """A[rows][:, cols] without copying when everything is selected (big traces)."""
    all_rows = rows.dtype == bool and rows.all()
    all_cols = len(cols) == A.shape[1] and np.array_equal(cols, np.arange(A.shape[1]))
    if all_rows and all_cols:
        return A
    if all_rows:
        return A[:, cols]
    return A[rows][:, cols] if not all_cols else A[rows]


def _check_signals_present(
    problem: IdentificationProblem, used: np.ndarray, missing: np.ndarray
) -> None:
    steps = np.bincount(problem.step_dof, minlength=problem.m)
    if not missing.any() and steps.min(initial=2) >= 2:  # every value, ≥ 2 samples a step
        return
    for i, dof in enumerate(problem.dofs):
        step = problem.step_dof == i
        counts = (~missing[step]).sum(axis=0)
        for j in np.flatnonzero(used & (counts < 2)):
            raise _no_values(problem.signals[j], dof)


def _no_values(signal: str, dof: str) -> IdentificationError:
    return IdentificationError(
        f"signal {signal!r} has no values in the {dof} step: "
        f"deactivate it (--disable-signal {signal})"
    )


def _check_ranges(problem, used, ranges) -> None:
    if not problem.range_check:
        return
    for dof, (lo, hi) in ranges.items():
        if hi > lo:
            continue
        culprits = [
            f"{r.signal} ({r.low_reason}/{r.high_reason} at {r.low:.3f} … {r.high:.3f})"
            for r, u in zip(problem.signal_ranges[dof], used, strict=True)
            if u and r.carries and not (r.high > r.low)
        ]
        raise IdentificationError(
            f"no linear range is left for {dof}: "
            + (", ".join(culprits) if culprits else "the signals' ranges do not overlap")
            + "; deactivate the signal, fix the sensor or retrain"
        )


def feature_jacobian(
    problem: IdentificationProblem, rows: np.ndarray, used: np.ndarray
) -> np.ndarray:
    """F (m×n): per DOF step, the slope of each signal over the moved DOF, through the
    origin (4.37), using the samples where that signal is present."""
    F = np.zeros((problem.m, problem.n))
    cols = np.flatnonzero(used)
    for i, dof in enumerate(problem.dofs):
        sel = rows & (problem.step_dof == i)
        x = problem.dR[sel, i]
        if len(x) < 2 or not np.any(x != 0.0):
            raise IdentificationError(
                f"the {dof} step has no movement inside its linear range "
                f"({int(sel.sum())} samples): retrain {dof} or check the sensors"
            )
        Y = problem.dS[sel] if len(cols) == problem.n else problem.dS[sel][:, cols]
        ok = ~np.isnan(Y)
        if ok.all():
            numerator, denominator = x @ Y, np.full(len(cols), float(x @ x))
        else:
            for j in cols[ok.sum(axis=0) < 2]:
                raise _no_values(problem.signals[j], dof)
            numerator = x @ np.where(ok, Y, 0.0)
            denominator = (x * x) @ ok
        if np.any(denominator == 0.0):
            raise IdentificationError(f"the {dof} step does not move where signals have values")
        F[i, cols] = numerator / denominator
    return F


def _finish(setup: _Setup, method: str, J: np.ndarray, **extra) -> IdentificationResult:
    """Apply DOF deactivation and evaluate the quality on the rows each DOF used."""
    p = setup.problem
    J = J.copy()
    for dof in setup.deactivation.dofs:
        J[:, p.dof_index(dof)] = 0.0
    rss = np.zeros(p.m)
    tss = np.zeros(p.m)
    counts = np.zeros(p.m, int)
    union = np.zeros(len(p.dR), bool)
    for dofs, cols, sel in _groups(setup):  # one product for DOFs with the same rows
        union |= sel
        R = _take(p.dR, sel, np.asarray(dofs))
        E = _take(p.dS, sel, cols) @ J[np.ix_(cols, dofs)] - R
        counts[dofs] = int(sel.sum())
        rss[dofs] = np.einsum("ij,ij->j", E, E)
        if len(R):
            centred = R - R.mean(axis=0)
            tss[dofs] = np.einsum("ij,ij->j", centred, centred)
    d = setup.deactivation
    return IdentificationResult(
        method=method,
        dofs=list(p.dofs),
        signals=list(p.signals),
        J=J,
        F=setup.F,
        rss=rss,
        tss=tss,
        samples=int(union.sum()),
        samples_per_dof=counts,
        s0=p.s0,
        r0=p.r0,
        noise=p.noise,
        linear_range=setup.ranges,
        disabled_signals=sorted(d.signals),
        disabled_pairs=sorted(d.pairs),
        disabled_dofs=sorted(d.dofs),
        **extra,
    )


def _groups(setup: _Setup):
    """DOFs that share their active signals and rows, so they share one factorisation."""
    groups: dict[bytes, list[int]] = {}
    masks = {}
    for i in range(setup.problem.m):
        key = setup.active[:, i].tobytes()  # the same active signals give the same rows
        groups.setdefault(key, []).append(i)
        masks[key] = setup.dof_rows(i)
    for key, dofs in groups.items():
        cols = setup.active[:, dofs[0]]
        yield dofs, np.flatnonzero(cols), masks[key]


class Method:
    """Base of the estimators: ``fit(problem, deactivation)`` → IdentificationResult."""

    name = "method"
    allows_pair_deactivation = True

    def fit(
        self, problem: IdentificationProblem, deactivation: Deactivation | None = None
    ) -> IdentificationResult:
        setup = _setup(problem, deactivation or Deactivation(), self.allows_pair_deactivation)
        return self._solve(setup)

    def _solve(self, setup: _Setup) -> IdentificationResult:
        raise NotImplementedError


class FeatureInverse(Method):
    """J = F⁺ (4.39); a deactivated signal's column of F is zero before the inversion."""

    name = "feature"
    allows_pair_deactivation = False

    def _solve(self, setup):
        return _finish(setup, self.name, pinv(setup.F))


class WeightedInverse(Method):
    """J = W (F W)⁺ with W = diag(1/w) (4.43). ``weights`` are σ-like (larger = trusted
    less; ``inf`` suppresses a signal); without them, the nominal noise σ of each signal."""

    name = "weighted"
    allows_pair_deactivation = False

    def __init__(self, weights: np.ndarray | None = None):
        self.weights = None if weights is None else np.asarray(weights, float)

    def _solve(self, setup):
        p = setup.problem
        w = self._weights(p, setup.used)
        W = np.diag(np.where(setup.used, 1.0 / w, 0.0))
        J = W @ pinv(setup.F @ W)
        return _finish(setup, self.name, J, weights=w)

    def _weights(self, p: IdentificationProblem, used: np.ndarray) -> np.ndarray:
        if self.weights is not None:
            w = self.weights
            if w.shape != (p.n,):
                raise IdentificationError(f"{len(w)} weights given for {p.n} signals")
            bad = [p.signals[j] for j in range(p.n) if not (w[j] > 0)]
            if bad:
                raise IdentificationError(
                    f"weights must be > 0 (inf suppresses a signal): {', '.join(bad)}"
                )
            return w.copy()
        w = p.noise.copy()
        missing = [p.signals[j] for j in range(p.n) if used[j] and not np.isfinite(w[j])]
        if missing:
            raise IdentificationError(
                "no noise estimate for " + ", ".join(missing) + ": the trace needs a nominal "
                "step with at least two values per signal, or give weights"
            )
        # a quantised signal (a profile edge that jumps from laser point to laser point)
        # can look noise-free at standstill, but is uncertain by its step: σ = q/√12
        for j in range(p.n):
            if used[j]:
                q = resolution(np.sort(p.dS[:, j][np.isfinite(p.dS[:, j])]))
                w[j] = max(w[j], q / np.sqrt(12.0)) if np.isfinite(w[j]) else w[j]
        largest = float(np.nanmax(np.where(used, w, np.nan)))
        floor = _ZERO_NOISE_SHARE * largest if largest > 0 else 1.0
        return np.where(np.isfinite(w), np.maximum(w, floor), 1.0)


class DirectLeastSquares(Method):
    """S J = R, least squares over all training samples (4.17), via the SVD of S."""

    name = "direct"

    def _solve(self, setup):
        p = setup.problem
        J = np.zeros((p.n, p.m))
        for dofs, cols, rows in _groups(setup):
            S = _take(p.dS, rows, cols)
            J[np.ix_(cols, dofs)] = lstsq(S, p.dR[rows][:, dofs])
        return _finish(setup, self.name, J)


class _Regularised(Method):
    """Ridge and lasso: per DOF a λ, given or chosen for a COD drop share p."""

    def __init__(self, lam=None, cod_drop: float | None = None):
        if (lam is None) == (cod_drop is None):
            raise IdentificationError("give either λ or a COD drop share p, not both")
        if cod_drop is not None and not (0.0 <= cod_drop < 1.0):
            raise IdentificationError(f"the COD drop share p must be in [0, 1), got {cod_drop}")
        self.lam = lam
        self.cod_drop = cod_drop

    def _solve(self, setup):
        p = setup.problem
        given = None if self.lam is None else _per_dof(self.lam, p)
        J = np.zeros((p.n, p.m))
        lambdas = np.zeros(p.m)
        for dofs, cols, rows in _groups(setup):
            if len(cols) == 0:
                continue
            R = p.dR[rows][:, dofs]
            group = self._prepare(_take(p.dS, rows, cols), R)
            for pos, i in enumerate(dofs):
                lam = None if given is None else given[i]
                lambdas[i], J[cols, i] = self._column(group, pos, R[:, pos], lam)
        return _finish(setup, self.name, J, lambdas=lambdas)

    def _target_rss(self, r: np.ndarray, rss_at_zero: float) -> float:
        """The RSS at which COD = (1 − p)·COD(0)."""
        tss = float(((r - r.mean()) ** 2).sum())
        cod0 = 1.0 - rss_at_zero / tss if tss > 0 else 0.0
        return tss * (1.0 - (1.0 - self.cod_drop) * cod0)

    def _prepare(self, S: np.ndarray, R: np.ndarray):
        raise NotImplementedError

    def _column(self, group, pos: int, r: np.ndarray, lam: float | None):
        raise NotImplementedError


class Ridge(_Regularised):
    """Tikhonov: j = V diag(σ/(σ² + λ)) Uᵀ r per DOF (4.81, computed through the SVD).

    λ is given, or found per DOF for a COD drop share p like the lasso's (the ridge RSS
    grows strictly with λ, so the root is unique; found to rounding by Brent's method)."""

    name = "ridge"

    def _prepare(self, S, R):
        U, sigma, Vt = np.linalg.svd(S, full_matrices=False)
        sigma = np.where(sigma > PINV_RTOL * sigma[0], sigma, 0.0)
        return sigma, Vt, U.T @ R

    def _column(self, group, pos, r, lam):
        sigma, Vt, UtR = group
        Utr = UtR[:, pos]
        perp = max(float(r @ r) - float(Utr @ Utr), 0.0)

        def rss(lam: float) -> float:
            shrink = np.divide(lam, sigma**2 + lam, out=np.ones_like(sigma), where=sigma > 0)
            return float(((shrink * Utr) ** 2).sum()) + perp

        if lam is None:
            lam = self._lambda_for(rss, self._target_rss(r, rss(0.0)), float(r @ r), sigma)
        denom = sigma**2 + lam
        factor = np.divide(sigma, denom, out=np.zeros_like(sigma), where=denom > 0)
        return lam, Vt.T @ (factor * Utr)

    @staticmethod
    def _lambda_for(rss, target: float, rss_of_zero: float, sigma) -> float:
        if target <= rss(0.0):
            return 0.0
        if target >= rss_of_zero:
            raise IdentificationError("the COD drop asks for less than the zero solution gives")
        from scipy.optimize import brentq  # 0.13 s to import, for ridge with a COD drop only

        hi = max(float(sigma.max()) ** 2, 1e-300)
        while rss(hi) < target:
            hi *= 10.0
        return float(
            brentq(lambda lam: rss(lam) - target, 0.0, hi, xtol=1e-300, rtol=1e-15, maxiter=500)
        )


class Lasso(_Regularised):
    """L1: λ per DOF given, or each λᵢ with CODᵢ(λᵢ) = (1 − p)·CODᵢ(0) exactly, found in
    closed form on the exact LASSO path (see ``lasso_path``)."""

    name = "lasso"

    def _prepare(self, S, R):
        return S.T @ S, S.T @ R  # the Gram matrix is shared by the DOFs of this group

    def _column(self, group, pos, r, lam):
        G, C = group
        path = lasso_path(G, C[:, pos], float(r @ r))
        if lam is None:
            lam = path.lambda_for_rss(self._target_rss(r, path.rss_end))
        return lam, path.solution(lam)


def _per_dof(lam, p: IdentificationProblem) -> np.ndarray:
    values = np.broadcast_to(np.asarray(lam, float), (p.m,)).copy()
    if not np.all(np.isfinite(values)) or np.any(values < 0):
        raise IdentificationError(f"λ must be finite and ≥ 0, got {lam!r}")
    return values


METHODS = {
    "feature": FeatureInverse,
    "weighted": WeightedInverse,
    "direct": DirectLeastSquares,
    "ridge": Ridge,
    "lasso": Lasso,
}


def identify(
    problem: IdentificationProblem,
    method: str = "lasso",
    *,
    lam=None,
    cod_drop: float | None = None,
    weights=None,
    deactivation: Deactivation | None = None,
) -> IdentificationResult:
    """One call for every method; the defaults follow the CLI contract (lasso, p = 0.05).
    Ridge and lasso take λ (one for all DOFs or one per DOF) or a COD drop share p."""
    if method == "feature":
        estimator: Method = FeatureInverse()
    elif method == "weighted":
        estimator = WeightedInverse(weights)
    elif method == "direct":
        estimator = DirectLeastSquares()
    elif method in ("ridge", "lasso"):
        if lam is None and cod_drop is None:
            cod_drop = DEFAULT_COD_DROP
        estimator = (Ridge if method == "ridge" else Lasso)(lam=lam, cod_drop=cod_drop)
    else:
        raise IdentificationError(f"unknown method {method!r}: one of {', '.join(METHODS)}")
    return estimator.fit(problem, deactivation)
