"""Many weighted least-squares problems as one padded stack, solved together.

Problem b fits Y_b[:, j] ≈ X_b β_bj (k_b samples, p coefficients, n_b signals). The stack
pads every problem to K samples and n signals; a padded or missing value (NaN, ±inf) is
never valid, so it gets weight 0 and is left out of every median. Arrays are laid out
(problem, signal, sample), so that sums and sorts run along the contiguous last axis, and
every step is a handful of numpy calls for all problems at once instead of per problem.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vsd.hysteresis.medians import sorted_median, sorted_median_distance
from vsd.robust_scale import MAD_TO_SIGMA

RCOND = 1e-12  # singular values below this share of the largest count as zero
# Normal matrices whose condition is surely below this are solved by LU, which agrees with
# the pseudo-inverse to about cond × 1e-16 at an eighth of its cost; the others get pinv.
WELL_CONDITIONED = 1e6
# Values (problems × signals × samples) in one stack: a dozen arrays of this size (8 MiB
# each) bound the memory that long steps take (12 steps of 50,000 samples × 11 signals:
# 89 MiB at the peak, the per-problem code 81 MiB); the benchmark's 60 problems are 0.4 M.
STACK_VALUES = 2**20

Problem = tuple[np.ndarray, np.ndarray]  # (X: k × p, Y: k × n or k)


@dataclass(frozen=True)
class ProblemStack:
    XT: np.ndarray  # B × p × K: the design matrices transposed, 0 on padding
    outer: np.ndarray  # B × K × p², each sample's x xᵀ: the normal matrices by one product
    Y0: np.ndarray  # B × n × K, 0 where not valid
    mask: np.ndarray  # 1.0 where valid, else 0.0: the weights of a plain least-squares fit
    missing: np.ndarray  # 0.0 where valid, NaN elsewhere: added to leave values out of medians
    counts: np.ndarray  # B × n valid samples
    floor: np.ndarray  # B × n: the smallest scale, relative to the values
    samples: np.ndarray  # B: k_b
    signals: np.ndarray  # B: n_b

    @classmethod
    def of(cls, problems: Sequence[Problem]) -> ProblemStack:
        """The stack of problems that :func:`checked` has passed."""
        Xs, Ys = [X for X, _ in problems], [Y for _, Y in problems]
        B, p = len(Xs), Xs[0].shape[1]
        samples = np.array([len(X) for X in Xs])
        signals = np.array([Y.shape[1] for Y in Ys])
        K, n = int(samples.max()), int(signals.max())
        X = np.zeros((B, K, p))
        Y = np.full((B, n, K), np.nan)
        for b, (Xb, Yb) in enumerate(zip(Xs, Ys, strict=True)):
            X[b, : len(Xb)] = Xb
            Y[b, : Yb.shape[1], : len(Yb)] = Yb.T
        valid = np.isfinite(Y)
        Y0 = np.where(valid, Y, 0.0)
        largest = np.max(np.abs(Y0), axis=2, initial=0.0)
        return cls(
            XT=np.ascontiguousarray(X.transpose(0, 2, 1)),
            outer=(X[..., :, None] * X[..., None, :]).reshape(B, K, p * p),
            Y0=Y0,
            mask=valid.astype(float),
            missing=np.where(valid, 0.0, np.nan),
            counts=valid.sum(axis=2),
            floor=1e-9 * np.maximum(1.0, largest),
            samples=samples,
            signals=signals,
        )

    def __len__(self) -> int:
        return len(self.XT)

    def take(self, keep: np.ndarray) -> ProblemStack:
        """The stack of the problems selected by ``keep`` (a mask or indices)."""
        return ProblemStack(**{name: value[keep] for name, value in vars(self).items()})

    def weighted_least_squares(self, W: np.ndarray, scratch: np.ndarray) -> np.ndarray:
        """β (B × n × p) minimising Σ_k W[b, j, k] (Y0[b, j, k] − X[b, k] β[b, j])² for every
        problem and signal. A singular system (too few weighted samples) gets its
        minimum-norm solution. ``scratch`` is a B × n × K work array."""
        B, n, _ = W.shape
        p = self.XT.shape[1]
        A = (W @ self.outer).reshape(B, n, p, p)  # one p×p normal matrix per signal
        rhs = np.multiply(W, self.Y0, out=scratch) @ self.XT.transpose(0, 2, 1)
        return solve_normal_equations(A, rhs)

    def residuals(self, beta: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Y0 − X β (B × n × K) into ``out``; meaningless where not valid."""
        np.matmul(beta, self.XT, out=out)
        return np.subtract(self.Y0, out, out=out)

    def scale(self, residuals: np.ndarray, scratch: np.ndarray) -> np.ndarray:
        """Robust σ of each problem's and signal's residuals (MAD), never exactly zero.
        ``scratch`` is a B × n × K work array."""
        r = np.add(residuals, self.missing, out=scratch)  # NaN where not valid
        r.sort(axis=-1)  # in place; the MAD does not care for the order
        centre = sorted_median(r, self.counts)
        scale = MAD_TO_SIGMA * sorted_median_distance(r, centre, self.counts)
        scale = np.nan_to_num(scale)  # a signal without values
        return np.maximum(scale, self.floor)


def solve_normal_equations(A: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """pinv(A) rhs for a stack of symmetric positive semi-definite p×p matrices A (… × p × p)
    and right-hand sides (… × p). LU where cond(A) ≤ tr(A)ᵖ / det(A) (true of every such
    matrix) is below WELL_CONDITIONED, the pseudo-inverse elsewhere (singular ones)."""
    p = A.shape[-1]
    sign, log_det = np.linalg.slogdet(A)
    trace = np.trace(A, axis1=-2, axis2=-1)
    with np.errstate(divide="ignore", invalid="ignore"):  # a zero matrix: log 0 − log 0
        log_bound = p * np.log(trace) - log_det
    good = (sign > 0) & (log_bound < np.log(WELL_CONDITIONED))
    if good.all():  # the usual case: no copies
        return np.linalg.solve(A, rhs[..., None])[..., 0]
    beta = np.empty(rhs.shape)
    beta[good] = np.linalg.solve(A[good], rhs[good][..., None])[..., 0]
    bad = ~good
    beta[bad] = (np.linalg.pinv(A[bad], rcond=RCOND) @ rhs[bad][..., None])[..., 0]
    return beta


def stack_groups(problems: Sequence[Problem], budget: int = STACK_VALUES) -> list[list[int]]:
    """The problems' indices in groups to stack: similar numbers of samples together (the
    longest first), a group's padded size (problems × signals × samples) within ``budget``
    unless one problem alone is larger."""
    order = sorted(range(len(problems)), key=lambda i: -len(problems[i][0]))
    groups: list[list[int]] = []
    samples = signals = 0  # of the group being filled
    for i in order:
        X, Y = problems[i]
        wider = max(signals, Y.shape[1])
        if groups and (len(groups[-1]) + 1) * wider * samples <= budget:
            groups[-1].append(i)
            signals = wider
        else:
            groups.append([i])
            samples, signals = len(X), Y.shape[1]
    return groups


def checked(problems: Sequence[Problem]) -> list[Problem]:
    """The problems as float arrays, Y as columns; refused where the shapes do not fit or
    the design matrix has a non-finite value (missing values belong in Y only)."""
    out: list[Problem] = []
    for number, (X, Y) in enumerate(problems, start=1):
        X, Y = np.asarray(X, float), np.asarray(Y, float)
        Y = Y[:, None] if Y.ndim == 1 else Y
        if X.ndim != 2 or Y.ndim != 2:
            raise ValueError(
                f"problem {number}: X is k × p and Y k × n or k, not {X.shape} and {Y.shape}"
            )
        if len(X) != len(Y):
            raise ValueError(f"problem {number}: {len(X)} rows in the design matrix, {len(Y)} in Y")
        if out and X.shape[1] != out[0][0].shape[1]:
            raise ValueError(
                f"problem {number}: {X.shape[1]} coefficients, problem 1 has {out[0][0].shape[1]}"
            )
        if not np.all(np.isfinite(X)):
            raise ValueError(f"problem {number}: the design matrix has non-finite values")
        out.append((X, Y))
    return out
