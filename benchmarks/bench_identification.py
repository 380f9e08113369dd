"""Identification benchmarks against the strongest plain baseline (``make bench``, or
``python -m benchmarks.bench_identification``).

Baseline (``benchmarks/baseline_identify.py``): numpy reads the CSV, scikit-learn's exact
LASSO path (``lars_path`` on the Gram matrix, method='lasso'), the λ for a COD drop
p = 0.05 in closed form on that path; no linear range.

1. Whole processes, interleaved: ``vsd identify --method lasso --cod-drop 0.05 --json``
   against the baseline script, on ~3,800 rows (5 DOFs × 740 + 100 nominal, 11 signals)
   and on 1,020,000 rows. Goals: ≤ 1× the baseline's time at 3,800 rows; ≤ 1.5× its time
   and ≤ 1.5× its peak memory (max RSS) at 1e6 rows.
2. In this process (CPU time), 11 signals × 5 DOFs × 700 samples: identification with the
   linear range (F, exact path, λ per DOF) against the baseline's path and crossing alone.
   Goal ≤ 1.5×. Both give the same λ (to rounding).

Figures are printed, not asserted: this machine is shared and timing is noisy.
"""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.baseline_identify import crossing
from benchmarks.table import Row, interleaved, render, spread
from vsd.identification import IdentificationProblem, identify
from vsd.trace import Trace

P = 0.05
M, N = 5, 11
DOFS = ["X", "Y", "Z", "A", "B"]


def synthetic_problem(samples_per_dof: int, seed: int = 1) -> IdentificationProblem:
    """A cell like thesis 4.6.2.4's: 5 DOFs, 11 signals, mixed sensitivities and noise."""
    trace = synthetic_trace(samples_per_dof, seed)
    return IdentificationProblem.from_trace(trace, range_check=True)


def synthetic_trace(samples_per_dof: int, seed: int = 1) -> Trace:
    rng = np.random.default_rng(seed)
    F = rng.normal(size=(M, N)) * (rng.random((M, N)) < 0.45)
    F[np.arange(M), rng.choice(N, M, replace=False)] += 1.0  # every DOF seen by someone
    noise = rng.uniform(0.005, 0.05, N)
    r0, s0 = np.array([1200.0, -350.0, 900.0, 10.0, 20.0]), np.full(N, 50.0)
    blocks, t0 = [], 0.0
    for name, dR in [("nominal", np.zeros((max(100, samples_per_dof // 10), M)))] + [
        (d, _step(i, samples_per_dof)) for i, d in enumerate(DOFS)
    ]:
        t = t0 + np.arange(len(dR)) * 0.004
        t0 = float(t[-1]) + 0.004
        dR = dR + 0.001 * rng.standard_normal(dR.shape) * (name != "nominal")
        blocks.append((name, t, r0 + dR, s0 + dR @ F + rng.standard_normal((len(dR), N)) * noise))
    return Trace.from_blocks(DOFS, [f"s{j + 1}" for j in range(N)], blocks)


def _step(i: int, samples: int) -> np.ndarray:
    dR = np.zeros((samples, M))
    dR[:, i] = np.sin(np.linspace(0, 2 * np.pi, samples)) * 3.0
    return dR


def trace_file(samples_per_dof: int) -> Path:
    """The synthetic trace as CSV, written once into the temp folder (by a child process,
    so that this one stays small: a child's peak memory starts from its parent's)."""
    path = Path(tempfile.gettempdir()) / f"vsd-bench-trace-{samples_per_dof}.csv"
    if not path.exists():
        code = (
            "import sys; from benchmarks.bench_identification import synthetic_trace; "
            "from vsd.trace_csv import write_trace; "
            f"write_trace(synthetic_trace({samples_per_dof}), sys.argv[1])"
        )
        subprocess.run([sys.executable, "-c", code, str(path)], check=True)
    return path


# Runs a command and prints its peak resident memory (KiB) and wall time: measured in a
# small process, since a child's maximum RSS counts what it inherited at fork.
_MEASURE = (
    "import resource, subprocess, sys, time; start = time.perf_counter(); "
    "subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, check=True); "
    "print(time.perf_counter() - start, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
)


def run_process(argv: list[str]) -> tuple[float, float]:
    """(wall seconds, peak RSS in MiB) of one process."""
    done = subprocess.run(
        [sys.executable, "-c", _MEASURE, *argv], capture_output=True, text=True, check=True
    )
    seconds, kib = done.stdout.split()
    return float(seconds), float(kib) / 1024


def whole_process(samples_per_dof: int, repeats: int) -> dict:
    path = str(trace_file(samples_per_dof))
    vsd = Path(sys.executable).with_name("vsd")
    ours = [str(vsd), "identify", path, "--method", "lasso", "--cod-drop", str(P), "--json"]
    base = [sys.executable, "-m", "benchmarks.baseline_identify", path, str(P)]
    runs: dict[str, list[tuple[float, float]]] = {"ours": [], "baseline": []}
    for _ in range(repeats):
        runs["ours"].append(run_process(ours))
        runs["baseline"].append(run_process(base))
    return {name: {"time": [t for t, _ in v], "rss": [m for _, m in v]} for name, v in runs.items()}


def path_only(problem: IdentificationProblem) -> list[tuple[float, float]]:
    S, R = problem.dS, problem.dR
    G = S.T @ S
    return [crossing(S, R[:, i], G, S.T @ R[:, i], P) for i in range(R.shape[1])]


def ours_in_process(problem: IdentificationProblem):
    fresh = dataclasses.replace(problem)  # the same data, nothing cached (linear ranges)
    return identify(fresh, "lasso", cod_drop=P)


def rows(repeats: int = 3) -> list[Row]:
    out = []
    problem = synthetic_problem(700)
    result, reference = ours_in_process(problem), path_only(problem)
    lam_error = float(np.max(np.abs(result.lambdas / [lam for lam, _ in reference] - 1)))
    times = interleaved(
        {"ours": lambda: ours_in_process(problem), "base": lambda: path_only(problem)},
        max(repeats, 20),
        clock=time.process_time,  # CPU time: a shared machine's waits are not ours
    )
    (o, om), (b, bm) = spread(times["ours"]), spread(times["base"])
    out.append(
        Row(
            f"identify in process (CPU), 5×11×700, linear range (λ rel. diff {lam_error:.0e})",
            "≤ 1.5× path only",
            o * 1e3,
            b * 1e3,
            "ms",
            om * 1e3,
            bm * 1e3,
        )
    )
    for samples, goal_t, goal_m in ((740, "≤ 1×", None), (200_000, "≤ 1.5×", "≤ 1.5×")):
        runs = whole_process(samples, repeats)
        rows_ = samples * M + max(100, samples // 10)
        (o, om), (b, bm) = spread(runs["ours"]["time"]), spread(runs["baseline"]["time"])
        out.append(Row(f"vsd identify process, {rows_:,} rows", goal_t, o, b, "s", om, bm))
        if goal_m:
            (o, om) = spread(runs["ours"]["rss"])
            (b, bm) = spread(runs["baseline"]["rss"])
            out.append(Row(f"vsd identify peak RSS, {rows_:,} rows", goal_m, o, b, "MiB", om, bm))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(render(rows(max(3, args.repeats))))


if __name__ == "__main__":
    main()
