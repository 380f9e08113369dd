"""``vsd simulate --scenario new-sensor``: a sensor changes after training and the Jacobian
learns it from production (``identification.learn``, docs/learning.md).

Train; re-adjust one laser so that it reports its changes 20 % larger (or smaller) than
at training; run the production cycles with learning on; then train afresh as the
reference. For each cycle: the model it ran on, how far that model's J is from the fresh
training's (per signal, the norm of its row's difference), the control time, steps and the
true remaining error.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from simulators.simulated_cell import DOFS, KrlProgram, Simulation, run

SIGNAL = "dz1"
FACTOR = 1.2


def learning_on(sim: Simulation) -> Simulation:
    """The scenario's configuration: the built-in cell with learning on, and the training's
    COD bar at 0.95 (a stop-and-go training on a loaded machine reaches 0.95 … 0.99; the
    scenario is about what production data add, not about the training)."""
    overrides = dict(sim.overrides)
    identification = dict(overrides.get("identification", {}))
    identification["learn"] = {"enabled": True, **identification.get("learn", {})}
    identification.setdefault("min_cod", 0.95)
    overrides["identification"] = identification
    return replace(sim, overrides=overrides)


def row_errors(J: np.ndarray, fresh: np.ndarray, names: list[str]) -> dict[str, float]:
    """Per signal: the norm of its row of J minus the fresh training's."""
    errors = np.linalg.norm(np.asarray(J) - np.asarray(fresh), axis=1)
    return {name: float(e) for name, e in zip(names, errors, strict=True)}


async def run_new_sensor(
    sim: Simulation,
    say=print,
    signal: str = SIGNAL,
    factor: float = FACTOR,
    reference: bool = True,
) -> dict:
    """The scenario's summary; ``reference=False`` skips the fresh training (and the weight
    errors, which need it)."""
    rng = np.random.default_rng(sim.seed)

    async def scenario(hardware, daemon, program) -> dict:
        trained = daemon.model
        config = daemon.config
        columns = [DOFS.index(d) for d in config.dofs.controlled]
        await hardware.acall("rescale", signal, factor)  # the robot stands at nominal
        say(f"  {signal} re-adjusted: it now reports its changes ×{factor:g}")
        cycles, models = [], []
        for _ in range(sim.cycles):
            used = daemon.model
            offset = np.zeros(6)
            offset[columns] = rng.uniform(-sim.offset, sim.offset, len(columns))
            await hardware.acall("place", offset.tolist(), {})
            result = await program.correct()
            truth = np.array(await hardware.acall("truth"))[columns]
            models.append(np.array(used.J))
            cycles.append(
                {
                    "model_version": used.version,
                    "converged": bool(result.get("converged")),
                    "steps": result.get("steps", 0),
                    "control_time_s": result.get("control_time_s"),
                    "final_error": truth.tolist(),
                    "reason": result["reason"],
                }
            )
            say(
                f"  cycle on model {used.version}: {result['reason']} after "
                f"{result.get('steps', 0)} steps, true error {np.round(truth, 4).tolist()} mm"
            )
        learnt = daemon.model
        names = list(trained.signals)
        summary = {
            "signal": signal,
            "factor": factor,
            "signals": names,
            "trained_version": trained.version,
            "learnt_version": learnt.version,
            "learned": learnt.quality.get("learned"),
            "cycles": cycles,
        }
        if not reference:
            return summary
        say("  a fresh training, the reference")
        if isinstance(program, KrlProgram):  # its program trains when the cell asks for it
            daemon.request("train")
        fresh = await program.train()
        if not fresh["ok"]:
            raise RuntimeError(f"the fresh training failed: {fresh['reason']}")
        J_fresh = np.array(daemon.model.J)
        for cycle, J in zip(cycles, models, strict=True):
            cycle["weight_error"] = row_errors(J, J_fresh, names)
        summary["weight_error_trained"] = row_errors(trained.J, J_fresh, names)
        summary["weight_error_learnt"] = row_errors(learnt.J, J_fresh, names)
        return summary

    return await run(learning_on(sim), say, scenario)


def print_summary(summary: dict, as_json: bool) -> int:
    """What ``vsd simulate --scenario new-sensor`` prints; the exit code (0: every cycle
    converged)."""
    import json

    ok = all(c["converged"] for c in summary["cycles"])
    if as_json:
        print(json.dumps(summary))
        return 0 if ok else 1
    signal = summary["signal"]
    print(
        f"{signal} ×{summary['factor']:g} after training; weight error = ‖row of J − row of "
        "a fresh training's J‖"
    )
    print(f"cycle  model  steps  time/s  error {signal}  worst other  worst true error/mm")
    for k, c in enumerate(summary["cycles"], 1):
        errors = c["weight_error"]
        other = max(v for name, v in errors.items() if name != signal)
        worst = max(abs(e) for e in c["final_error"])
        time_s = c["control_time_s"] or 0.0
        print(
            f"{k:5d}  {c['model_version']:5d}  {c['steps']:5d}  {time_s:6.2f}  "
            f"{errors[signal]:9.4f}  {other:11.4f}  {worst:.4f}"
        )
    learned = summary["learned"] or {}
    print(
        f"learnt model version {summary['learnt_version']} (trained: "
        f"{summary['trained_version']}); relearnt: {', '.join(learned.get('relearnt', [])) or '-'}"
    )
    print("all cycles converged" if ok else "some cycles did not converge")
    return 0 if ok else 1
