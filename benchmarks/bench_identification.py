"""Identification benchmarks: ``make bench`` (or ``python -m benchmarks.bench_identification``).

1. 11 signals × 5 DOFs × 700 samples per DOF step, L1 with p = 0.05: the full identification
   (linear range, F, exact LASSO path, λ per DOF) against a baseline that bisects λ with
   scikit-learn's coordinate-descent Lasso (40 fits per DOF), both in this process.
   Target: ≥ 20× faster, and λ exact (COD ratio = 1 − p to rounding).
2. 1,000,000 samples: target under 2 s and peak memory under 3× the size of S.

Figures are printed, not asserted: this machine is shared and timing is noisy.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc
import warnings

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.linear_model import Lasso as SkLasso

from vsd.identification import IdentificationProblem, identify

P = 0.05
M, N = 5, 11


def synthetic_problem(samples_per_dof: int, seed: int = 1) -> IdentificationProblem:
    """A cell like thesis 4.6.2.4's: 5 DOFs, 11 signals, mixed sensitivities and noise."""
    rng = np.random.default_rng(seed)
    F = rng.normal(size=(M, N)) * (rng.random((M, N)) < 0.45)
    F[np.arange(M), rng.choice(N, M, replace=False)] += 1.0  # every DOF seen by someone
    noise = rng.uniform(0.005, 0.05, N)
    k = samples_per_dof * M
    dR = np.zeros((k, M))
    step = np.repeat(np.arange(M), samples_per_dof)
    x = np.tile(np.sin(np.linspace(0, 2 * np.pi, samples_per_dof)) * 3.0, M)
    dR[np.arange(k), step] = x
    dR += 0.001 * rng.standard_normal(dR.shape)
    dS = dR @ F + rng.standard_normal((k, N)) * noise
    return IdentificationProblem.from_arrays(dR, dS, step, noise=noise, range_check=True)


def ours(problem: IdentificationProblem):
    fresh = IdentificationProblem(**{**problem.__dict__})  # no cached linear ranges
    fresh.__dict__.pop("signal_ranges", None)
    return identify(fresh, "lasso", cod_drop=P)


def baseline(problem: IdentificationProblem, fits: int = 40):
    """λᵢ by bisection on log λ with coordinate descent, the thesis' 'few runs' (4.92)."""
    S, R = problem.dS, problem.dR
    k = len(S)
    lambdas, cods = np.zeros(M), np.zeros(M)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        for i in range(M):
            r = R[:, i]
            tss = float(((r - r.mean()) ** 2).sum())
            beta0 = np.linalg.lstsq(S, r, rcond=None)[0]
            cod0 = 1 - float(((S @ beta0 - r) ** 2).sum()) / tss
            target = (1 - P) * cod0
            lo, hi = 1e-6, 2 * float(np.abs(S.T @ r).max())
            model = SkLasso(fit_intercept=False, warm_start=True, tol=1e-8, max_iter=10_000)
            for _ in range(fits):
                mid = np.sqrt(lo * hi)
                model.set_params(alpha=mid / (2 * k))
                model.fit(S, r)
                cod = 1 - float(((S @ model.coef_ - r) ** 2).sum()) / tss
                lo, hi = (mid, hi) if cod > target else (lo, mid)
            lambdas[i] = np.sqrt(lo * hi)
            cods[i] = cod / cod0
    return lambdas, cods


def best_of(fn, repeats: int):
    times, value = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        value = fn()
        times.append(time.perf_counter() - start)
    return min(times), value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    print("== 1. 11 signals × 5 DOFs × 700 samples per DOF step, L1 with p = 0.05")
    problem = synthetic_problem(700)
    t_ours, result = best_of(lambda: ours(problem), args.repeats)
    direct = identify(problem, "direct")
    ratio_ours = result.cod / direct.cod
    t_base, (lam_base, ratio_base) = best_of(lambda: baseline(problem), 1)
    print(
        f"vsd (exact LASSO path):    {t_ours * 1e3:9.2f} ms   "
        f"max |COD/COD(0) − (1 − p)| = {np.abs(ratio_ours - (1 - P)).max():.1e}"
    )
    print(
        f"sklearn bisection (40/DOF):{t_base * 1e3:9.2f} ms   "
        f"max |COD/COD(0) − (1 − p)| = {np.abs(ratio_base - (1 - P)).max():.1e}"
    )
    print(f"speed-up: {t_base / t_ours:.1f}×  (target ≥ 20×)")
    print(f"λ ours:     {np.array2string(result.lambdas, precision=4)}")
    print(f"λ baseline: {np.array2string(lam_base, precision=4)}")

    print("\n== 2. 1,000,000 samples (11 signals × 5 DOFs × 200,000), L1 with p = 0.05")
    big = synthetic_problem(200_000, seed=2)
    size_S = big.dS.nbytes
    ours(big)  # warm-up
    tracemalloc.start()
    start = time.perf_counter()
    big_result = ours(big)
    elapsed = time.perf_counter() - start
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    t_big, _ = best_of(lambda: ours(big), 2)
    t_big = min(t_big, elapsed)
    print(f"time: {t_big:.3f} s  (target < 2 s)")
    print(
        f"peak memory: {peak / 2**20:.1f} MiB = {peak / size_S:.2f}× the size of S "
        f"({size_S / 2**20:.1f} MiB; target < 3×)"
    )
    print(f"COD: {np.array2string(big_result.cod, precision=6)}")


if __name__ == "__main__":
    main()
