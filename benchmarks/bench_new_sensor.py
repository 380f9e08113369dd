"""Does a learnt model control worse? ``python -m benchmarks.bench_new_sensor [--parts N]``.

The new-sensor scenario's cell (``simulators.new_sensor``: ``dz1`` re-adjusted ×1.2 after
training, learning on) runs production cycles until the daemon has learnt a model version,
then trains afresh; then every part is corrected on each of the three models in turn — the
trained one, the learnt one, the fresh training's — the same part offset for each, the order
rotated from part to part, so that all three see the same load. Printed per model: cycles
converged, median control time and steps, the worst true error, and why the others failed.

Figures are printed, not asserted: this machine is shared and timing is noisy.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import tempfile
from pathlib import Path

import numpy as np


async def compare(sim, parts: int, learn_cycles: int, say) -> dict:
    from simulators.new_sensor import FACTOR, SIGNAL, fresh_training, learning_on
    from simulators.simulated_cell import DOFS, SimulationError, run

    rng = np.random.default_rng(sim.seed + 1)

    async def scenario(hardware, daemon, program) -> dict:
        trained = daemon.model.version
        columns = [DOFS.index(d) for d in daemon.config.dofs.controlled]
        await hardware.acall("rescale", SIGNAL, FACTOR)

        async def cycle(offset) -> dict:
            await hardware.acall("place", offset.tolist(), {})
            result = await program.correct()
            truth = np.array(await hardware.acall("truth"))[columns]
            return {
                "converged": bool(result.get("converged")),
                "reason": result["reason"],
                "steps": result.get("steps", 0),
                "time": result.get("control_time_s"),
                "true": float(np.abs(truth).max()),
                "remeasured": result.get("remeasured", 0),
                "verify_failed": result.get("verify_failed", 0),
                "failed_signals": result.get("failed_signals", []),
            }

        def part() -> np.ndarray:
            offset = np.zeros(6)
            offset[columns] = rng.uniform(-sim.offset, sim.offset, len(columns))
            return offset

        ran = 0
        while daemon.model.version == trained and ran < learn_cycles:
            await cycle(part())
            ran += 1
        learnt = daemon.model.version
        if learnt == trained:
            raise SimulationError(f"nothing learnt in {learn_cycles} cycles")
        say(f"learnt version {learnt} after {ran} cycles; a fresh training")
        await fresh_training(hardware, program)
        models = {"trained": trained, "learnt": learnt, "fresh": daemon.model.version}
        out: dict[str, list] = {name: [] for name in models}
        names = list(models)
        for k in range(parts):
            offset = part()
            for name in names[k % 3 :] + names[: k % 3]:
                daemon.use_model(models[name])
                result = await cycle(offset)
                out[name].append(result)
                say(
                    f"part {k + 1} on {name}: {result['reason']}, {result['steps']} steps, "
                    f"{result['time'] or 0:.2f} s, true {result['true']:.4f} mm, "
                    f"load {os.getloadavg()[0]:.1f}"
                )
        return {"models": models, "cycles": out}

    return await run(learning_on(sim), say, scenario)


def report(summary: dict) -> None:
    print(f"models {summary['models']}")
    for name, cycles in summary["cycles"].items():
        done = [c for c in cycles if c["converged"]]
        times = [c["time"] for c in done]
        failed = [c["reason"] for c in cycles if not c["converged"]]
        print(
            f"{name:8s} {len(done)} of {len(cycles)} converged; median "
            f"{np.median(times) if times else float('nan'):.2f} s / "
            f"{np.median([c['steps'] for c in done]) if done else float('nan'):g} steps; "
            f"worst true {max((c['true'] for c in done), default=float('nan')):.4f} mm; "
            f"remeasured {sum(c['remeasured'] for c in cycles)}, "
            f"not confirmed {sum(c['verify_failed'] for c in cycles)}; failed: {failed}"
        )


def main(argv=None) -> int:
    from simulators.simulated_cell import Simulation

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", type=int, default=12)
    parser.add_argument("--learn-cycles", type=int, default=30)
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--link", default="3964r", choices=("rsi-udp", "rsi-tcp", "3964r"))
    parser.add_argument("--storage", type=Path)
    args = parser.parse_args(argv)
    storage = args.storage or Path(tempfile.mkdtemp(prefix="vsd-bench-new-sensor-"))
    sim = Simulation(cycles=0, seed=args.seed, link=args.link, storage=storage)
    print(f"load before {os.getloadavg()}; storage {storage}")
    summary = asyncio.run(compare(sim, args.parts, args.learn_cycles, print))
    report(summary)
    print(f"load after {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
