"""Sample-delay benchmark: ``python -m benchmarks.bench_sample_delay [--rounds N]``.

The scenario of the sample-delay test (in ``tests/test_simulate.py``): the simulated cell
(every sensor's data 40 ms old when sent) trains X at three speeds, once with no signal
delay configured and once with the true 40 ms. The hysteresis analysis of each training
trace measures the sample delay: the truth is −0.040 s without the configured delay and 0
with it; what load adds to the stamps shows as extra lag. Printed per training: the whole
sample delay (Δt, J-weighted over the signals) and each signal's own (ΔT_s / F for the
DOF), the camera's ``hole_x`` among them.

Each round runs the camera without its timestamp latch (stamped by the envelope of its
frames' arrivals, as before the latch) and with it, in turn, so both see the same load.
Figures are printed, not asserted: this machine is shared and timing is noisy.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from simulators.cell_hardware import HardwareSettings
from simulators.simulated_cell import CONFIG, Simulation, run
from vsd.hysteresis import determine
from vsd.trace_csv import read_trace

TRUE_DELAY = 0.04  # s: every simulated sensor's data this old when sent


@dataclass
class Measured:
    latch: bool
    configured: float
    whole: float | None
    signals: dict[str, float]
    load: float


def _quiet(_text: str) -> None:
    pass


def train(storage: Path, configured: float, latch: bool, seed: int) -> Measured:
    template = yaml.safe_load(CONFIG.read_text())
    signals = {name: {**spec, "delay": configured} for name, spec in template["signals"].items()}
    overrides = {
        "dofs": {"train": ["X"], "control": ["X"]},
        "training": {"range": {"X": 2.5}, "speeds": [1.5], "dual_speed": [1.0, 2.5]},
        "signals": signals,
    }
    sim = Simulation(
        cycles=0,
        seed=seed,
        storage=storage,
        hardware=HardwareSettings(seed=seed, delay=TRUE_DELAY, camera_latch=latch),
        overrides=overrides,
    )
    asyncio.run(run(sim, _quiet))
    (trace_file,) = (storage / "traces").glob("training-*.csv")
    result = determine([read_trace(trace_file)])
    per_signal: dict[str, float] = {}
    found = result.signal_delay()
    if found is not None:
        delays, _ = found
        for j, name in enumerate(result.signals):
            column = delays[:, j]
            if np.isfinite(column).any():
                per_signal[name] = float(np.nanmean(column))
    return Measured(latch, configured, result.sample_delay, per_signal, os.getloadavg()[0])


def _ms(value: float | None) -> str:
    return "   n/a" if value is None else f"{value * 1e3:+7.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--seed", type=int, default=2)
    args = parser.parse_args()
    rows: list[Measured] = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.rounds):
            for latch in (False, True):
                for configured in (0.0, TRUE_DELAY):
                    storage = Path(tmp) / f"{k}-{latch}-{configured}"
                    rows.append(train(storage, configured, latch, args.seed))
                    m = rows[-1]
                    signals = "  ".join(f"{n} {_ms(v)}" for n, v in sorted(m.signals.items()))
                    print(
                        f"round {k + 1} latch {'on ' if latch else 'off'} configured "
                        f"{configured * 1e3:4.0f} ms: Δt {_ms(m.whole)} ms (truth "
                        f"{(configured - TRUE_DELAY) * 1e3:+.0f})  {signals}  "
                        f"[load {m.load:.1f}]",
                        flush=True,
                    )
    print("\nmedian Δt (ms) over the rounds, truth −40 / 0:")
    for latch in (False, True):
        line = []
        for configured in (0.0, TRUE_DELAY):
            values = [
                r.whole
                for r in rows
                if r.latch == latch and r.configured == configured and r.whole is not None
            ]
            line.append(_ms(float(np.median(values))) if values else "   n/a")
        print(f"  latch {'on ' if latch else 'off'}: {' / '.join(line)}")


if __name__ == "__main__":
    main()
