"""SVD-based linear algebra shared by the solution methods."""

from __future__ import annotations

import math

import numpy as np

# Singular values below this share of the largest are treated as zero. Far above rounding
# noise (1e-16) and far below any sensitivity ratio a real sensor set shows (thesis 4.4.3
# calls κ = 1000 "well-conditioned, just scaled").
PINV_RTOL = 1e-10


def pinv(A: np.ndarray, rtol: float = PINV_RTOL) -> np.ndarray:
    """Moore–Penrose pseudo-inverse via SVD (thesis 4.33), small singular values dropped."""
    A = np.asarray(A, dtype=float)
    if A.size == 0:
        return np.zeros(A.T.shape)
    U, sigma, Vt = np.linalg.svd(A, full_matrices=False)
    cutoff = rtol * sigma[0] if sigma.size else 0.0
    inverse = np.zeros_like(sigma)
    keep = sigma > cutoff
    inverse[keep] = 1.0 / sigma[keep]
    return (Vt.T * inverse) @ U.T


def condition_number(J: np.ndarray) -> float:
    """κ = σmax/σmin of J (thesis 4.53); ∞ when a column is zero or J is rank deficient."""
    J = np.asarray(J, dtype=float)
    if J.size == 0 or np.any(np.all(J == 0.0, axis=0)):
        return math.inf
    sigma = np.linalg.svd(J, compute_uv=False)
    if sigma[-1] <= PINV_RTOL * sigma[0]:
        return math.inf
    return float(sigma[0] / sigma[-1])


def lstsq(S: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Least-squares solution of S x = r through the SVD of S (never SᵀS inverted)."""
    if S.shape[1] == 0:
        return np.zeros((0, *r.shape[1:]))
    solution, *_ = np.linalg.lstsq(S, r, rcond=PINV_RTOL)
    return solution
