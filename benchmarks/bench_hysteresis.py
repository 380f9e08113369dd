"""Hysteresis benchmark: ``make bench`` (or ``python -m benchmarks.bench_hysteresis``).

11 signals × 5 DOFs × 12 speeds, 700 samples per DOF step: determination with Tukey IRLS
over all twelve traces plus the compensation of every trace. Target: under 0.5 s. The
baseline, in this process, is the same algorithm written the plain way (one signal at a
time, a weighted lstsq per IRLS iteration); both must agree.

Figures are printed, not asserted: this machine is shared and timing is noisy.
"""

from __future__ import annotations

import numpy as np

from vsd.hysteresis import apply_compensation, determine
from vsd.hysteresis.robust import MAD_TO_SIGMA, TUKEY_C, _huber
from vsd.hysteresis.segments import steady_motion
from vsd.trace import NOMINAL, Trace

M, N, SPEEDS, SAMPLES = 5, 11, np.linspace(0.2, 2.4, 12), 700
DOFS = ["X", "Y", "Z", "A", "B"]
CYCLE = 0.012


def synthetic_traces(seed: int = 3) -> list[Trace]:
    """One trace per speed: a delay of −78 ms, a mechanical hysteresis, noise, outliers."""
    rng = np.random.default_rng(seed)
    F = rng.normal(size=(M, N)) * (rng.random((M, N)) < 0.5)
    F[np.arange(M), rng.choice(N, M, replace=False)] += 1.0
    H0 = rng.normal(scale=0.02, size=(M, N))
    delay = 0.078
    traces = []
    for speed in SPEEDS:
        amplitude = speed * SAMPLES * CYCLE / 4.4  # about 700 samples per triangle cycle
        blocks = [
            (NOMINAL, np.arange(80) * CYCLE, np.zeros((80, M)), 0.01 * rng.standard_normal((80, N)))
        ]
        t0 = 80 * CYCLE
        for i in range(M):
            t = np.arange(SAMPLES) * CYCLE
            phase = (t * speed / amplitude) % 4
            x = amplitude * np.where(phase < 1, phase, np.where(phase < 3, 2 - phase, phase - 4))
            lagged = np.interp(t - delay, t, x)
            forward = np.gradient(x) > 0
            s = np.outer(lagged, F[i]) + np.where(forward[:, None], H0[i], -H0[i])
            s += 0.01 * rng.standard_normal(s.shape)
            s[rng.random(s.shape) < 0.01] += 0.5  # reflections
            r = np.zeros((SAMPLES, M))
            r[:, i] = x
            blocks.append((DOFS[i], t0 + t, r, s))
            t0 += SAMPLES * CYCLE + 1.0
        traces.append(Trace.from_blocks(DOFS, [f"s{j}" for j in range(N)], blocks))
    return traces


def plain_tukey(x, forward, y):
    """One signal: Huber then Tukey IRLS with weighted lstsq, the textbook way."""
    X = np.column_stack([x, forward, ~forward]).astype(float)
    beta = np.linalg.lstsq(X, y, rcond=None)[0]

    def mad(r):
        return max(MAD_TO_SIGMA * np.median(np.abs(r - np.median(r))), 1e-12)

    scale = mad(y - X @ beta)
    for weights in (_huber, None):
        for _ in range(50):
            u = (y - X @ beta) / scale
            w = (
                weights(u)
                if weights
                else np.where(np.abs(u) < TUKEY_C, (1 - (u / TUKEY_C) ** 2) ** 2, 0.0)
            )
            root = np.sqrt(w)
            new = np.linalg.lstsq(X * root[:, None], y * root, rcond=None)[0]
            done = np.max(np.abs(new - beta) / (np.abs(beta) + scale)) < 1e-8
            beta = new
            if weights:
                scale = mad(y - X @ beta)
            if done:
                break
    return (beta[1] - beta[2]) / 2


def baseline(traces: list[Trace]) -> np.ndarray:
    out = []
    for trace in traces:
        for step in trace.steps[1:]:
            rows = np.arange(step.start, step.stop)
            dr, ds = trace.deviations(rows)
            x = dr[:, trace.dofs.index(step.name)]
            motion = steady_motion(trace.t[rows], x)
            use = motion.steady & (motion.group == 0)
            out.append([plain_tukey(x[use], motion.forward[use], ds[use, j]) for j in range(N)])
    return np.array(out)


def rows(repeats: int = 3) -> list:
    """Table rows: ours and the plain IRLS baseline, interleaved, min and median."""
    from benchmarks.table import Row, interleaved, spread

    traces = synthetic_traces()
    determine(traces[:1], robust="tukey")  # warm up imports and caches

    def ours():
        result = determine(traces, robust="tukey")
        for index, trace in enumerate(traces):
            apply_compensation(trace, result, index)
        return result

    times = interleaved({"ours": ours, "base": lambda: baseline(traces)}, repeats)
    (o, om), (b, bm) = spread(times["ours"]), spread(times["base"])
    return [
        Row(
            "hysteresis Tukey, 12 traces × 5 DOFs × 11 signals × 700 (+ compensation)",
            "< 500 ms",
            o * 1e3,
            b * 1e3,
            "ms",
            om * 1e3,
            bm * 1e3,
        )
    ]


def main() -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    traces = synthetic_traces()
    result = determine(traces, robust="tukey")
    reference = baseline(traces)
    h = np.array([e.h_s for e in result.entries])
    print(f"hysteresis: {len(traces)} traces × {M} DOFs × {N} signals, {SAMPLES} samples per step")
    print(f"  largest difference in h: {np.abs(h - reference).max():.2e}")
    print(f"  sample delay found: {result.sample_delay * 1e3:.1f} ms (generated: -78.0 ms)")
    from benchmarks.table import render

    print(render(rows(max(3, args.repeats))))


if __name__ == "__main__":
    main()
