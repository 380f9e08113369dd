"""Robust straight-line fits for hysteresis determination (thesis 6.3.1, Fig. 6.12).

Least squares, or M-estimation by iteratively re-weighted least squares (IRLS): Huber, and
Tukey's bisquare started from the Huber fit (its objective is not convex, so it needs a good
start). The scale is robust (MAD of the residuals). Missing values (NaN, ±inf) get weight 0.
Every problem's signals are solved together, and :func:`robust_fits` solves many problems
as one padded stack (vsd.hysteresis.stack), a few numpy calls per iteration for all of them:
each iterates until it has converged and is frozen then, so each gets the fit it would get
alone.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from vsd.hysteresis.stack import MAD_TO_SIGMA, Problem, ProblemStack, checked, stack_groups

__all__ = ["MAD_TO_SIGMA", "ROBUST_METHODS", "RobustFit", "robust_fit", "robust_fits"]

ROBUST_METHODS = ("none", "huber", "tukey")
HUBER_C = 1.345  # 95 % efficiency at the normal distribution
TUKEY_C = 4.685
MAX_ITERATIONS = 50
TOLERANCE = 1e-8  # relative change of the coefficients that ends the iteration


@dataclass(frozen=True)
class RobustFit:
    """Coefficients (p × n: one column per signal), robust scale and final weights."""

    coefficients: np.ndarray
    scale: np.ndarray
    weights: np.ndarray
    iterations: int


def robust_fit(X: np.ndarray, Y: np.ndarray, method: str = "huber") -> RobustFit:
    """Fit Y[:, j] ≈ X β_j for every column j."""
    return robust_fits([(X, Y)], method)[0]


def robust_fits(problems: Sequence[Problem], method: str = "huber") -> list[RobustFit]:
    """:func:`robust_fit` of every (X, Y) problem; all must have the same number of
    coefficients (columns of X)."""
    if method not in ROBUST_METHODS:
        raise ValueError(f"unknown robust method {method!r}; known: {', '.join(ROBUST_METHODS)}")
    problems = checked(problems)
    fits: dict[int, RobustFit] = {}
    for group in stack_groups(problems):
        stacked = _fit_stack(ProblemStack.of([problems[i] for i in group]), method)
        fits.update(zip(group, stacked, strict=True))
    return [fits[i] for i in range(len(problems))]


def _fit_stack(stack: ProblemStack, method: str) -> list[RobustFit]:
    work = _Work.like(stack)
    beta = stack.weighted_least_squares(stack.mask, work.scratch)
    scale = stack.scale(stack.residuals(beta, work.residuals), work.scratch)
    fit = _Stacked(beta, scale, stack.mask, np.zeros(len(stack), int))
    if method != "none":
        fit = _irls(stack, fit, _huber, update_scale=True, work=work)
    if method == "tukey":
        fit = _irls(stack, fit, _bisquare, update_scale=False, work=work)
    return [fit.of_problem(stack, b) for b in range(len(stack))]


@dataclass(frozen=True)
class _Work:
    """B × n × K arrays that the iterations compute in, made once: a fresh large array
    costs page faults every time, more than the arithmetic in it. A stack that has shrunk
    uses their first rows."""

    residuals: np.ndarray
    weights: np.ndarray
    scratch: np.ndarray

    @classmethod
    def like(cls, stack: ProblemStack) -> _Work:
        shape = stack.Y0.shape
        return cls(np.empty(shape), np.empty(shape), np.empty(shape))


@dataclass
class _Stacked:
    """The fits of a stack so far: β (B × n × p), scale (B × n), weights (B × n × K)."""

    beta: np.ndarray
    scale: np.ndarray
    weights: np.ndarray
    iterations: np.ndarray

    def of_problem(self, stack: ProblemStack, b: int) -> RobustFit:
        k, n = stack.samples[b], stack.signals[b]
        return RobustFit(
            self.beta[b, :n].T.copy(),
            self.scale[b, :n].copy(),
            self.weights[b, :n, :k].T,  # a view: a copy of every problem's costs page faults
            int(self.iterations[b]),
        )


def _huber(u: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    a = np.divide(np.abs(u, out=out), HUBER_C, out=out)
    return np.divide(1.0, np.maximum(a, 1.0, out=a), out=a)


def _bisquare(u: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    a = np.square(np.divide(u, TUKEY_C, out=out), out=out)
    np.subtract(1.0, a, out=a)
    return np.square(np.maximum(a, 0.0, out=a), out=a)  # 0 from |u| = TUKEY_C on


def _irls(
    stack: ProblemStack,
    start: _Stacked,
    weight_function: Callable[..., np.ndarray],
    update_scale: bool,
    work: _Work,
) -> _Stacked:
    """Iterate every problem from ``start`` until its coefficients change by less than
    TOLERANCE (or a degenerate system appears: the last good fit is kept), at most
    MAX_ITERATIONS times. A finished problem's fit is kept as it is then; the finished
    ones are taken out of the stack that goes on once they are half of it (before, the
    copy of a smaller stack costs more than the arithmetic it saves)."""
    done = _Stacked(
        start.beta.copy(), start.scale.copy(), np.empty_like(start.weights), start.iterations.copy()
    )
    active = np.arange(len(stack))  # which problems the shrinking ``part`` holds
    part, beta, scale = stack, start.beta, start.scale
    going = np.ones(len(part), bool)  # the problems of ``part`` not finished yet
    residuals = part.residuals(beta, work.residuals)
    for iteration in range(1, MAX_ITERATIONS + 1):
        beta, scale, weights, ended = _iterate(
            part, beta, scale, residuals, weight_function, update_scale, work
        )
        finished = going & (ended | (iteration == MAX_ITERATIONS))
        if not finished.any():
            continue
        which = active[finished]
        done.beta[which], done.scale[which] = beta[finished], scale[finished]
        done.weights[which] = weights[finished]
        done.iterations[which] += iteration
        going &= ~finished
        if not going.any():
            break
        if going.sum() <= len(part) // 2:
            active, part = active[going], part.take(going)
            beta, scale, going = beta[going], scale[going], going[going]
            residuals = part.residuals(beta, work.residuals[: len(part)])
    return done


def _iterate(
    part: ProblemStack,
    beta: np.ndarray,
    scale: np.ndarray,
    residuals: np.ndarray,
    weight_function: Callable[..., np.ndarray],
    update_scale: bool,
    work: _Work,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One IRLS iteration of a stack from ``beta`` and its ``residuals``: the new β, scale
    and weights (these in the work array, good until the next iteration), and which
    problems it ended (converged, or degenerate: the last good fit is kept). The new
    residuals are written over ``residuals``."""
    m = len(part)
    weights = np.divide(residuals, scale[..., None], out=work.weights[:m])
    weights = np.multiply(weight_function(weights, out=weights), part.mask, out=weights)
    new = part.weighted_least_squares(weights, work.scratch[:m])
    degenerate = ~np.all(np.isfinite(new), axis=(1, 2))
    with np.errstate(invalid="ignore"):  # inf − inf in a degenerate problem
        relative = np.abs(new - beta) / (np.abs(beta) + scale[..., None])
    change = np.max(relative, axis=(1, 2), initial=0.0)
    beta = np.where(degenerate[:, None, None], beta, new)
    part.residuals(beta, residuals)
    if update_scale:
        scale = np.where(degenerate[:, None], scale, part.scale(residuals, work.scratch[:m]))
    return beta, scale, weights, degenerate | (change < TOLERANCE)
