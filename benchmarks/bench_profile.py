"""Stripe profile evaluation (``python -m benchmarks.bench_profile``): edge position and
base-line angle of one 1,280-point profile (a lap joint, noise, a few spikes), p50 over many
profiles. Goal p50 ≤ 0.15 ms. Baseline: numpy's least-squares line (``np.polyfit``, one
pass, not robust) on the same points, the floor any line fit pays.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from benchmarks.table import Row, render
from vsd.evaluation.profile import base_line_angle, edge_position

POINTS = 1280


def profiles(count: int, seed: int = 5) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        # a lap joint: the base plate (two thirds of the view, tilted) and the upper
        # sheet beyond the edge; laser noise and a few spikes
        x = np.linspace(-32.0, 32.0, POINTS)
        edge = rng.uniform(8.0, 12.0)
        base = 100.0 + np.tan(np.radians(rng.uniform(-3.0, 3.0))) * x
        z = np.where(x < edge, base, 80.0) + 0.01 * rng.standard_normal(POINTS)
        z[rng.choice(POINTS, 5, replace=False)] += 20.0
        out.append((x, z))
    return out


def percentile_50(fn, items, repeats: int) -> list[float]:
    """p50 of the per-profile CPU time (a shared machine's waits are not ours), once per
    repeat."""
    medians = []
    for _ in range(repeats):
        times = []
        for x, z in items:
            start = time.process_time()
            fn(x, z)
            times.append(time.process_time() - start)
        medians.append(statistics.median(times))
    return medians


def rows(repeats: int = 3) -> list[Row]:
    items = profiles(500)

    def ours(x, z):
        edge_position(x, z)
        base_line_angle(x, z)

    def base(x, z):
        np.polyfit(x, z, 1)

    ours_p50, base_p50 = [], []
    for _ in range(repeats):  # interleaved
        ours_p50 += percentile_50(ours, items, 1)
        base_p50 += percentile_50(base, items, 1)
    return [
        Row(
            "stripe profile edge + angle p50 (CPU), 1,280 points (baseline np.polyfit)",
            "≤ 0.15 ms",
            min(ours_p50) * 1e3,
            min(base_p50) * 1e3,
            "ms",
            statistics.median(ours_p50) * 1e3,
            statistics.median(base_p50) * 1e3,
        )
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    print(render(rows(max(3, parser.parse_args().repeats))))


if __name__ == "__main__":
    main()
