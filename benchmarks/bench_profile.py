"""Stripe profile evaluation (``python -m benchmarks.bench_profile``): edge position and
base-line angle of one 1,280-point profile (a lap joint, noise, a few spikes), p50 of the
CPU time per profile over many profiles. Goal p50 ≤ 0.15 ms. Two baselines, interleaved:

- the same two figures as a competent numpy user writes them: the same algorithm with
  numpy's own tools (``np.percentile``, ``np.median``, masks over the whole profile, the
  repeated-median start as one slope matrix with ``np.nanmedian``, the Tukey passes by
  explicit weighted sums) — the strongest baseline that does the same job;
- numpy's least-squares line (``np.polyfit``, one pass, not robust, no edge): the floor of
  numpy's own line fit.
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


def plain_numpy(x, z) -> tuple[float, float]:
    """Edge and angle as a numpy user writes the same algorithm (the baseline)."""
    keep = np.isfinite(x) & np.isfinite(z)
    x, z = x[keep], z[keep]
    low, high = np.percentile(z, [2, 98])
    near = z < (low + high) / 2
    changes = np.flatnonzero(np.diff(near))
    contrast = [
        abs(np.median(z[max(c - 9, 0) : c + 1]) - np.median(z[c + 1 : c + 11])) for c in changes
    ]
    i = changes[np.argmax(contrast)]
    corner = i if near[i] else i + 1
    close = np.abs(x - x[corner]) <= 5.0
    near_z, far_z = np.median(z[close & near]), np.median(z[close & ~near])
    margin = 0.2 * (far_z - near_z)
    wall = close & (z > near_z + margin) & (z < far_z - margin)
    if np.count_nonzero(wall) >= 2:
        edge = np.median(x[wall])
    else:  # half a near-plateau spacing beyond the corner, towards the far side
        beyond = [k for k in (corner - 1, corner + 1) if abs(z[k] - far_z) < margin]
        steps = np.diff(x[close & (np.abs(z - near_z) < margin)])
        spacing = np.median(steps[steps > 0])
        side = np.sign(x[beyond[0]] - x[corner]) if beyond else np.nan  # nan: none beyond
        edge = x[corner] + side * spacing / 2
    # the angle: repeated-median start on 32 points, then Tukey's bisquare
    xc = x - x.mean()
    pick = np.linspace(0, len(xc) - 1, 32).astype(int)
    dx = xc[pick][None, :] - xc[pick][:, None]
    np.fill_diagonal(dx, np.nan)
    b = np.median(np.nanmedian((z[pick][None, :] - z[pick][:, None]) / dx, axis=1))
    a = np.median(z[::4] - b * xc[::4])
    r = z[::4] - a - b * xc[::4]
    scale = 1.4826 * np.median(np.abs(r - np.median(r)))
    for _ in range(8):
        u = (z - a - b * xc) / (4.685 * scale)
        a_new, b_new = _weighted_line(np.where(np.abs(u) < 1, (1 - u**2) ** 2, 0.0), xc, z)
        if abs(b_new - b) <= 1e-6 + 1e-5 * abs(b) and abs(a_new - a) <= 1e-3:
            a, b = a_new, b_new
            break
        a, b = a_new, b_new
    return float(edge), float(np.degrees(np.arctan(b)))


def _weighted_line(w, x, z) -> tuple[float, float]:
    """Weighted least-squares line (offset, slope) by the closed form of its sums."""
    sw, sx, sz, sxx, sxz = w.sum(), w @ x, w @ z, w @ (x * x), w @ (x * z)
    slope = (sw * sxz - sx * sz) / (sw * sxx - sx * sx)
    return (sz - slope * sx) / sw, slope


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

    def polyfit(x, z):
        np.polyfit(x, z, 1)

    p50: dict[str, list[float]] = {"ours": [], "plain": [], "polyfit": []}
    for _ in range(repeats):  # interleaved
        p50["ours"] += percentile_50(ours, items, 1)
        p50["plain"] += percentile_50(plain_numpy, items, 1)
        p50["polyfit"] += percentile_50(polyfit, items, 1)
    ms = {name: (min(v) * 1e3, statistics.median(v) * 1e3) for name, v in p50.items()}
    figure = "stripe profile edge + angle p50 (CPU), 1,280 points (baseline: {})"
    baselines = {"plain": "the same in plain numpy", "polyfit": "np.polyfit, not robust"}
    return [
        Row(
            figure.format(text),
            "≤ 0.15 ms",
            ms["ours"][0],
            ms[name][0],
            "ms",
            ms["ours"][1],
            ms[name][1],
        )
        for name, text in baselines.items()
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    print(render(rows(max(3, parser.parse_args().repeats))))


if __name__ == "__main__":
    main()
