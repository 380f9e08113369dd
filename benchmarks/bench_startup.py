"""Start-up (``python -m benchmarks.bench_startup``): ``vsd --help`` wall time, min of 5,
against the interpreter alone (``python -c pass``, the floor). Goal ≤ 0.15 s.
``python -X importtime -m vsd.cli.main --help`` shows what is imported.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

from benchmarks.table import Row, render


def wall(argv: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    return time.perf_counter() - start


def rows(repeats: int = 5) -> list[Row]:
    vsd = str(Path(sys.executable).with_name("vsd"))
    ours, base = [], []
    for _ in range(max(5, repeats)):  # interleaved
        ours.append(wall([vsd, "--help"]))
        base.append(wall([sys.executable, "-c", "pass"]))
    return [
        Row(
            "vsd --help wall time (baseline python -c pass)",
            "≤ 0.15 s",
            min(ours),
            min(base),
            "s",
            statistics.median(ours),
            statistics.median(base),
        )
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    print(render(rows(parser.parse_args().repeats)))


if __name__ == "__main__":
    main()
