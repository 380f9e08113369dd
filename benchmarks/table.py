"""``make bench``: every owned benchmark's figures in one table (figure, goal, ours,
baseline, ratio). Each benchmark module has ``rows(repeats)`` returning :class:`Row`s.

Figures are printed, not asserted: this machine is shared and timing is noisy; ratios come
from runs interleaved in one process, each figure is the minimum (and median) of repeats.
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import time
from dataclasses import dataclass

BENCHMARKS = (
    "bench_identification",
    "bench_hysteresis",
    "bench_profile",
    "bench_startup",
    "bench_idle",
)


@dataclass(frozen=True)
class Row:
    figure: str
    goal: str
    ours: float
    baseline: float | None
    unit: str
    ours_median: float | None = None
    baseline_median: float | None = None

    @property
    def ratio(self) -> float | None:
        return None if not self.baseline else self.ours / self.baseline


def spread(samples: list[float]) -> tuple[float, float]:
    """(min, median) of repeated measurements."""
    return min(samples), statistics.median(samples)


def interleaved(functions: dict, repeats: int, clock=time.perf_counter) -> dict[str, list[float]]:
    """Time of each function by ``clock`` (wall time; ``time.process_time`` for the CPU
    this process used, which waiting for a busy machine's cores does not inflate), the
    functions taking turns ``repeats`` times."""
    times: dict[str, list[float]] = {name: [] for name in functions}
    for _ in range(repeats):
        for name, fn in functions.items():
            start = clock()
            fn()
            times[name].append(clock() - start)
    return times


def render(rows: list[Row]) -> str:
    def number(value, median=None):
        if value is None:
            return "—"
        text = f"{value:.4g}"
        return text if median is None else f"{text} ({median:.4g})"

    table = [("figure", "goal", "ours min (median)", "baseline min (median)", "ratio")]
    for r in rows:
        table.append(
            (
                f"{r.figure} [{r.unit}]",
                r.goal,
                number(r.ours, r.ours_median),
                number(r.baseline, r.baseline_median),
                "—" if r.ratio is None else f"{r.ratio:.2f}×",
            )
        )
    widths = [max(len(row[i]) for row in table) for i in range(5)]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)) for row in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--only", choices=BENCHMARKS, action="append")
    args = parser.parse_args()
    rows: list[Row] = []
    for name in args.only or BENCHMARKS:
        module = importlib.import_module(f"benchmarks.{name}")
        try:
            found = module.rows(max(3, args.repeats))
        except Exception as exc:  # one benchmark's trouble must not lose the others' rows
            print(f"# {name}: failed ({type(exc).__name__}: {exc})", flush=True)
            continue
        rows += found
        print(f"# {name}: done", flush=True)
    print(render(rows))


if __name__ == "__main__":
    main()
