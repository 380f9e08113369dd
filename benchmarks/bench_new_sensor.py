"""Does a learnt model control worse? ``python -m benchmarks.bench_new_sensor [--parts N]``.

The new-sensor scenario's cell (``simulators.new_sensor``: ``dz1`` re-adjusted ×1.2 after
training, learning on) runs production cycles until the daemon has learnt a model version,
then trains afresh; then every part is corrected on each of the three models in turn — the
trained one, the learnt one, the fresh training's — the same part offset for each, the order
rotated from part to part, so that all three see the same load. Printed per model: cycles
converged, median control time and steps, the worst true error, and why the others failed.

``--models DIR --versions 1,2,3``: instead, in-process and without timing, the same three
models control a linear cell whose truth is the trained F with ``dz1``'s column ×1.2, with
the simulated robot's joint play (0.05 mm per joint, its joint map), repeatability and the
stop-and-go law (Kp 0.7, tolerance 0.005, a confirming measurement): steps per part over
400 parts, and Jᵀ F_trueᵀ (1 on the diagonal: the estimate is right; above: it steers more
than Kp says).

Figures are printed, not asserted: this machine is shared and timing is noisy.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import tempfile
from pathlib import Path

import numpy as np

NAMES = ("trained", "learnt", "fresh")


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
        await fresh_training(hardware, program, nominal=True)  # it controls with it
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


def in_process(directory: Path, versions: list[int], parts: int = 400) -> None:
    """The ``--models`` comparison (see the module's doc)."""
    from collections import Counter

    from simulators.new_sensor import FACTOR, SIGNAL
    from simulators.physics.play import JointPlay, typical_joint_map
    from vsd.model_store import ModelStore

    store = ModelStore(directory)
    models = {name: store.load(v) for name, v in zip(NAMES, versions, strict=True)}
    trained = models["trained"]
    truth = np.array(trained.F)
    truth[:, list(trained.signals).index(SIGNAL)] *= FACTOR
    noise = np.array([0.01 if name == "edge_x" else 0.0003 for name in trained.signals])

    def control(J: np.ndarray, seed: int) -> tuple[int | None, float]:
        rng = np.random.default_rng(seed)
        part = np.zeros(6)
        part[:3] = rng.uniform(-0.5, 0.5, 3)
        repeat = np.zeros(6)
        repeat[:3] = rng.normal(0.0, 0.15, 3)
        play = JointPlay([0.05] * 6, typical_joint_map())
        play.reset(rng.uniform(-0.05, 0.05, 6))  # the play as the approach left it
        command = np.zeros(6)
        pose = play.follow(command) + repeat
        measuring = np.random.default_rng(seed + 1000)

        def error() -> np.ndarray:
            ds = truth.T @ (pose[:3] - part[:3]) + measuring.normal(size=len(noise)) * noise
            return J.T @ ds

        for step in range(40):
            e = error()
            if np.all(np.abs(e) <= 0.005):
                e = error()  # the confirming measurement
                if np.all(np.abs(e) <= 0.005):
                    return step, float(np.abs(pose[:3] - part[:3]).max())
            command[:3] -= 0.7 * e
            pose = play.follow(command) + repeat
        return None, float(np.abs(pose[:3] - part[:3]).max())

    for name, model in models.items():
        J = np.asarray(model.J)
        runs = [control(J, seed) for seed in range(parts)]
        steps = [s for s, _ in runs if s is not None]
        print(
            f"{name:8s} version {model.version}: Jᵀ F_trueᵀ diagonal "
            f"{np.round(np.diag(J.T @ truth.T), 4).tolist()}; {len(steps)} of {parts} "
            f"converged, mean {np.mean(steps):.2f} steps, "
            f"{sorted(Counter(steps).items())[:4]} …; worst true error "
            f"{max(e for _, e in runs):.4f} mm"
        )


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
    parser.add_argument("--models", type=Path, help="in-process on these stored models")
    parser.add_argument("--versions", default="1,2,3", help="trained, learnt, fresh")
    args = parser.parse_args(argv)
    if args.models is not None:
        in_process(args.models, [int(v) for v in args.versions.split(",")])
        return 0
    storage = args.storage or Path(tempfile.mkdtemp(prefix="vsd-bench-new-sensor-"))
    sim = Simulation(cycles=0, seed=args.seed, link=args.link, storage=storage)
    print(f"load before {os.getloadavg()}; storage {storage}")
    summary = asyncio.run(compare(sim, args.parts, args.learn_cycles, print))
    report(summary)
    print(f"load after {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
