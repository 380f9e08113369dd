"""The exact LASSO path (LARS with the lasso modification) on a Gram matrix.

Objective per DOF (thesis 4.83, λ on the scale of a plain sum of squares):

    min_j  ‖S j − r‖² + λ ‖j‖₁

With G = SᵀS, c = Sᵀr and μ = λ/2 the optimality conditions are c_A − G_AA j_A = μ·sign(j_A)
on the active set and |c_i − G_iA j_A| ≤ μ elsewhere, so j is piecewise linear in μ and the
residual sum of squares is piecewise quadratic: on a segment that starts at μ_k,

    RSS(μ_k − γ) = RSS_k − 2 γ μ_k q + γ² q,      q = sign_Aᵀ G_AA⁻¹ sign_A > 0.

That makes the λ for a target RSS (hence a target COD) a closed-form root on one segment:
no repeated runs as in the thesis (4.92). G is shared by all DOFs; only c differs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Relative tolerance below which a step length counts as zero (ties and rounding).
_EPS = 1e-12


@dataclass(frozen=True)
class PathSegment:
    """The path from μ = ``mu`` down to μ = ``mu − length``, starting at ``beta``."""

    mu: float
    length: float
    beta: np.ndarray  # full-length coefficients at the start of the segment
    active: np.ndarray  # indices of the active set on the segment
    direction: np.ndarray  # d j_A / d γ on the segment
    rss: float  # RSS at the start of the segment
    q: float  # sign_Aᵀ d, the curvature of RSS on the segment

    def beta_at(self, gamma: float) -> np.ndarray:
        beta = self.beta.copy()
        beta[self.active] += gamma * self.direction
        return beta

    def rss_at(self, gamma: float) -> float:
        return self.rss - 2.0 * gamma * self.mu * self.q + gamma * gamma * self.q


@dataclass(frozen=True)
class LassoPath:
    """The whole path for one right-hand side, from λ_max (j = 0) down to λ = 0."""

    segments: list[PathSegment]
    n: int
    rss_zero: float  # RSS of j = 0, i.e. rᵀr
    rss_end: float  # RSS at λ = 0 (least squares on the allowed signals)
    beta_end: np.ndarray

    @property
    def lambda_max(self) -> float:
        return 2.0 * self.segments[0].mu if self.segments else 0.0

    def knots(self) -> np.ndarray:
        """λ at every breakpoint, decreasing, ending with 0."""
        return np.array([2.0 * s.mu for s in self.segments] + [0.0])

    def solution(self, lam: float) -> np.ndarray:
        """Coefficients at a given λ ≥ 0."""
        if lam < 0 or not math.isfinite(lam):
            raise ValueError(f"λ must be a finite number ≥ 0, got {lam!r}")
        mu = lam / 2.0
        if not self.segments or mu >= self.segments[0].mu:
            return np.zeros(self.n)
        for seg in self.segments:
            if mu >= seg.mu - seg.length:
                return seg.beta_at(seg.mu - mu)
        return self.beta_end.copy()

    def rss(self, lam: float) -> float:
        mu = lam / 2.0
        if not self.segments or mu >= self.segments[0].mu:
            return self.rss_zero
        for seg in self.segments:
            if mu >= seg.mu - seg.length:
                return seg.rss_at(seg.mu - mu)
        return self.rss_end

    def lambda_for_rss(self, target: float) -> float:
        """The unique λ with RSS(λ) = target, for rss_end ≤ target ≤ rss_zero (clamped)."""
        if not self.segments or target >= self.rss_zero:
            return self.lambda_max
        if target <= self.rss_end:
            return 0.0
        for seg in self.segments:
            rss_stop = seg.rss_at(seg.length)
            if target >= rss_stop:
                # q γ² − 2 μ q γ + (RSS_k − target) = 0, the root inside [0, length]
                disc = seg.mu * seg.mu - (seg.rss - target) / seg.q
                gamma = seg.mu - math.sqrt(max(disc, 0.0))
                gamma = min(max(gamma, 0.0), seg.length)
                return 2.0 * (seg.mu - gamma)
        return 0.0


def lasso_path(
    G: np.ndarray, c: np.ndarray, rr: float, allowed: np.ndarray | None = None
) -> LassoPath:
    """Compute the exact path for Gram matrix G, correlations c = Sᵀr and rr = rᵀr.

    ``allowed`` (bool, length n) restricts the solution to a subset of signals: the others
    stay exactly zero (per-DOF signal deactivation, thesis 4.5.2).
    """
    n = len(c)
    allowed = np.ones(n, bool) if allowed is None else np.asarray(allowed, bool).copy()
    scale = float(np.max(np.abs(np.diag(G)))) if n else 0.0
    beta = np.zeros(n)
    rss = float(rr)
    segments: list[PathSegment] = []
    corr = np.where(allowed, c, 0.0)
    if n == 0 or not np.any(allowed) or np.max(np.abs(corr)) <= _EPS * max(scale, 1e-300):
        return LassoPath(segments, n, float(rr), float(rr), beta)

    first = int(np.argmax(np.abs(corr)))
    mu = float(abs(corr[first]))
    excluded = ~allowed  # never join: deactivated, or collinear with the active set
    # The active set, its signs and the inverse of G_AA, kept up to date by rank-one
    # updates as signals join and leave (a dozen small solves per path otherwise).
    A = np.array([first])
    s_A = np.array([np.sign(corr[first])])
    inverse = np.array([[1.0 / G[first, first]]])
    corr = np.array(c, dtype=float)  # c − G β, updated along the path
    signed = np.array([1.0, -1.0])
    diagonal = np.diag(G).copy()
    candidate = ~excluded  # may join: neither active nor excluded
    candidate[first] = False
    with np.errstate(divide="ignore", invalid="ignore"):
        for _ in range(20 * n + 20):
            d = inverse @ s_A
            q = float(s_A @ d)
            a = G[:, A] @ d
            # every inactive signal's step to joining with either sign, in the order a
            # loop over (signal, +, −) would meet them: the first strictly shortest wins
            denom = 1.0 - a[:, None] * signed
            g = (mu - corr[:, None] * signed) / denom
            ok = denom > _EPS  # (a where instead of a masked store: fewer passes)
            ok &= g > _EPS * mu
            ok &= g < mu
            ok &= candidate[:, None]
            g = np.where(ok, g, np.inf)
            pick = int(g.argmin())  # (the method: np.argmin adds a Python wrapper)
            gamma, event, who = mu, "end", -1
            if g.flat[pick] < gamma:
                gamma, event, who = float(g.flat[pick]), "join", pick // 2
            drop = -beta[A] / d
            if (drop > _EPS * mu).any():  # an active coefficient heads for zero
                ok = drop > _EPS * mu
                ok &= drop < gamma
                ok &= d != 0.0
                drop = np.where(ok, drop, np.inf)
                place = int(drop.argmin())
                if drop[place] < gamma:
                    gamma, event, who = float(drop[place]), "drop", int(A[place])

            segments.append(PathSegment(mu, gamma, beta.copy(), A, d, rss, q))
            beta[A] += gamma * d
            corr -= gamma * a
            rss = segments[-1].rss_at(gamma)
            mu -= gamma
            if event == "end" or mu <= _EPS * segments[0].mu:
                mu = 0.0
                break
            if event == "join":
                v = G[A, who]
                u = inverse @ v
                schur = float(G[who, who] - v @ u)
                # collinear with the active set (κ of the grown G_AA ≥ its largest diagonal
                # over this Schur complement > 1e12): adds no information, keep it at zero
                if not schur > 1e-12 * max(float(G[who, who]), float(diagonal[A].max())):
                    excluded[who] = True
                    candidate[who] = False
                    continue
                k = len(A)
                grown = np.empty((k + 1, k + 1))
                grown[:k, :k] = inverse + u[:, None] * u / schur
                grown[:k, k] = grown[k, :k] = -u / schur
                grown[k, k] = 1.0 / schur
                inverse = grown
                A = np.concatenate((A, [who]))
                s_A = np.concatenate((s_A, [np.sign(corr[who])]))
                candidate[who] = False
            else:
                keep = who != A
                p = int(np.flatnonzero(~keep)[0])
                column = inverse[keep, p]
                inverse = inverse[np.ix_(keep, keep)] - column[:, None] * column / inverse[p, p]
                A, s_A = A[keep], s_A[keep]
                beta[who] = 0.0
                candidate[who] = not excluded[who]
    # RSS at the end from the coefficients themselves (avoids accumulated rounding).
    rss_end = float(rr - 2.0 * c @ beta + beta @ G @ beta)
    return LassoPath(segments, n, float(rr), max(rss_end, 0.0), beta)
