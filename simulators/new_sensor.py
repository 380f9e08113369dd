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

from simulators.simulated_cell import DOFS, Simulation, SimulationError, run

SIGNAL = "dz1"
FACTOR = 1.2


def learning_on(sim: Simulation) -> Simulation:
    """The scenario's configuration: the built-in cell with learning on, sync control, and
    the training's COD bar at 0.95 (a stop-and-go training on a loaded machine reaches
    0.95 … 0.99; the scenario is about what production data add, not about the training)."""
    overrides = dict(sim.overrides)
    identification = dict(overrides.get("identification", {}))
    identification["learn"] = {"enabled": True, **identification.get("learn", {})}
    identification.setdefault("min_cod", 0.95)
    overrides["identification"] = identification
    # parts within ±0.5 mm: the changed laser misreads 20 % of its deviation, which past
    # about 1 mm the form check (limit 0.3) takes for a different part and ends the job;
    # sync control unless asked otherwise: the learning skips async jobs (their samples are
    # taken while the robot moves)
    mode = sim.control_mode or "sync"
    return replace(sim, overrides=overrides, offset=min(sim.offset, 0.5), control_mode=mode)


def row_errors(J: np.ndarray, fresh: np.ndarray, names: list[str]) -> dict[str, float]:
    """Per signal: the norm of its row of J minus the fresh training's."""
    errors = np.linalg.norm(np.asarray(J) - np.asarray(fresh), axis=1)
    return {name: float(e) for name, e in zip(names, errors, strict=True)}


def column_errors(F: np.ndarray, fresh: np.ndarray, names: list[str]) -> dict[str, float]:
    """Per signal: the norm of its column of F minus the fresh training's."""
    errors = np.linalg.norm(np.asarray(F) - np.asarray(fresh), axis=0)
    return {name: float(e) for name, e in zip(names, errors, strict=True)}


def fresh_weights(fresh, noise: np.ndarray, method: str) -> np.ndarray:
    """The J a fresh training gives, with the weights of the model it is compared with:
    the weighted method's J depends on each signal's σ at standstill, which two trainings
    on a loaded machine measure very differently (0.0006 and 0.046 for the same laser), so
    its rows are compared at the same σ — W (F_fresh W)⁺ (the fresh J itself otherwise)."""
    from vsd.identification.online import _weighted_without

    if method != "weighted":
        return np.asarray(fresh.J)
    return _weighted_without(np.asarray(fresh.F), np.asarray(noise), np.ones(len(noise), bool))


def before_after(cycles: list[dict], trained_version: int) -> dict:
    """Control time and accuracy of the cycles on the trained model and on learnt ones."""

    def figures(group: list[dict]) -> dict:
        done = [c for c in group if c["converged"]]
        times = [c["control_time_s"] for c in done if c["control_time_s"] is not None]
        return {
            "cycles": len(group),
            "converged": len(done),
            "median_control_time_s": float(np.median(times)) if times else None,
            "median_steps": float(np.median([c["steps"] for c in done])) if done else None,
            "worst_true_error_mm": (
                float(max(np.abs(c["final_error"]).max() for c in done)) if done else None
            ),
        }

    return {
        "trained": figures([c for c in cycles if c["model_version"] == trained_version]),
        "learnt": figures([c for c in cycles if c["model_version"] != trained_version]),
    }


async def fresh_training(hardware, program, nominal: bool = False) -> dict:
    """The reference training. It is trained on the last cycle's part, which lies off
    nominal: its s0 takes that offset (its model would "converge" the next part by as much
    off: 0.39 mm in benchmarks/bench_new_sensor), which the scenario's figures (F and J)
    do not use. ``nominal``: on a nominal part placed anew (the benchmark, which controls
    with the fresh model). Over 3964R with seed 2 a training on the nominal part placed anew
    was refused twice ("edge_x has no values": the stripe's edge was not found in the whole
    nominal step, nor at X = 0 of the X step — the new approach's repeatability error, it
    seems, put the edge where its evaluation finds none)."""
    if nominal:
        await hardware.acall("place", [0.0] * 6, {})
    fresh = await program.train()  # over 3964R it asks as an operator would
    if not fresh["ok"]:
        raise SimulationError(f"the fresh training failed: {fresh['reason']}")
    return fresh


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
        await hardware.acall("rescale", signal, factor)  # about its nominal reading
        say(f"  {signal} re-adjusted: it now reports its changes ×{factor:g}")
        cycles, models = [], []
        for _ in range(sim.cycles):
            used = daemon.model
            offset = np.zeros(6)
            offset[columns] = rng.uniform(-sim.offset, sim.offset, len(columns))
            await hardware.acall("place", offset.tolist(), {})
            result = await program.correct()
            truth = np.array(await hardware.acall("truth"))[columns]
            models.append((np.array(used.J), np.array(used.F)))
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
            "before_after": before_after(cycles, trained.version),
        }
        if not reference:
            return summary
        say("  a fresh training, the reference")
        try:
            await fresh_training(hardware, program)
        except SimulationError as exc:  # the figures without the reference, and why
            say(f"  no reference: {exc}")
            summary["reference_failed"] = str(exc)
            return summary
        J_fresh = fresh_weights(daemon.model, trained.noise, config.identification.method)
        F_fresh = np.array(daemon.model.F)
        for cycle, (J, F) in zip(cycles, models, strict=True):
            cycle["weight_error"] = row_errors(J, J_fresh, names)
            cycle["column_error"] = column_errors(F, F_fresh, names)
        summary["fresh_version"] = daemon.model.version
        summary["weight_error_trained"] = row_errors(trained.J, J_fresh, names)
        summary["weight_error_learnt"] = row_errors(learnt.J, J_fresh, names)
        summary["column_error_trained"] = column_errors(trained.F, F_fresh, names)
        summary["column_error_learnt"] = column_errors(learnt.F, F_fresh, names)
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
        f"{signal} ×{summary['factor']:g} after training; F error = ‖column of F − the fresh "
        "training's‖, J error = ‖row of J − the fresh training's (at the model's σ)‖"
    )
    print(
        f"cycle  model  steps  time/s  F error {signal}  J error {signal}  worst other J  "
        "true error/mm"
    )
    for k, c in enumerate(summary["cycles"], 1):
        errors = c.get("weight_error") or {}
        other = max((v for name, v in errors.items() if name != signal), default=float("nan"))
        column = (c.get("column_error") or {}).get(signal, float("nan"))
        worst = max(abs(e) for e in c["final_error"])
        time_s = c["control_time_s"] or 0.0
        print(
            f"{k:5d}  {c['model_version']:5d}  {c['steps']:5d}  {time_s:6.2f}  "
            f"{column:9.4f}  {errors.get(signal, float('nan')):9.4f}  {other:13.4f}  "
            f"{worst:.4f}{'' if c['converged'] else '  ' + c['reason']}"
        )
    for name, f in summary["before_after"].items():
        print(
            f"on the {name} model: {f['converged']} of {f['cycles']} converged, median "
            f"{_or(f['median_control_time_s'], '.2f')} s / {_or(f['median_steps'], 'g')} steps, "
            f"worst true error {_or(f['worst_true_error_mm'], '.4f')} mm"
        )
    learned = summary["learned"] or {}
    print(
        f"learnt model version {summary['learnt_version']} (trained: "
        f"{summary['trained_version']}); relearnt: {', '.join(learned.get('relearnt', [])) or '-'}"
    )
    if "reference_failed" in summary:
        print(f"no weight errors: {summary['reference_failed']}")
    print("all cycles converged" if ok else "some cycles did not converge")
    return 0 if ok else 1


def _or(value, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def linear_replay(model, signal: str = SIGNAL, factor: float = FACTOR, jobs: int = 12, seed=0):
    """The learning on a linear cell with a trained model's F and noise (no wire, no timing):
    the sensor ``signal`` scaled by ``factor``, parts off by up to ±1 mm per DOF, the
    proportional controller (gain 0.7, tolerance 0.005) of the cell file. Per job: the
    model version it ran on, its steps, the weight error of ``signal``'s row and the worst
    other row against W (F W)⁺ of the changed F (what a fresh weighted training gives)."""
    from vsd.identification.online import LearnSettings, OnlineJacobian, _weighted_without

    F, noise = np.asarray(model.F), np.asarray(model.noise)
    names = list(model.signals)
    j = names.index(signal)
    F_true = F.copy()
    F_true[:, j] *= factor
    fresh = _weighted_without(F_true, noise, np.ones(len(names), bool))
    tau = np.full(len(model.dofs), 1.5**2 / 3)
    online = OnlineJacobian(model.J, F, noise, model.dofs, names, model.dofs, tau, LearnSettings())
    rng = np.random.default_rng(seed)
    J, version, rows = np.asarray(model.J), 1, []
    for _ in range(jobs):
        part = rng.uniform(-1, 1, len(model.dofs))
        pose, steps = np.zeros(len(model.dofs)), []
        for _ in range(60):
            ds = F_true.T @ (pose - part) + rng.normal(size=len(names)) * noise
            error = J.T @ ds
            move = np.zeros_like(error) if np.abs(error).max() <= 0.005 else -0.7 * error
            steps.append(
                {"ds": ds.tolist(), "correction": move.tolist(), "total": (pose + move).tolist()}
            )
            pose = pose + move
            if not move.any():
                break
        errors = row_errors(J, fresh, names)
        rows.append(
            {
                "version": version,
                "steps": len(steps) - 1,
                "error": errors[signal],
                "other": max(v for k, v in errors.items() if k != signal),
                "true_error": float(np.abs(pose - part).max()),
            }
        )
        online.add_job(online.pairs(steps))
        candidate = online.candidate()
        accepted = candidate is not None and online.judge(candidate, J).accepted
        if accepted and np.abs(candidate.J - J).max() > 0.01 * np.abs(J).max():
            J, version = candidate.J, version + 1
            online.changed |= set(candidate.relearnt)  # as the daemon does
    return rows


if __name__ == "__main__":  # python -m simulators.new_sensor MODEL.json: the linear replay
    import sys

    from vsd.model_store import ModelStore

    path = sys.argv[1]
    store = ModelStore(path.rsplit("/", 1)[0])
    version = int(path.rsplit("-", 1)[1].split(".")[0])
    print("job  model  steps  error dz1  worst other  true error/mm")
    for k, r in enumerate(
        linear_replay(store.load(version), seed=int(sys.argv[2]) if len(sys.argv) > 2 else 0), 1
    ):
        print(
            f"{k:3d}  {r['version']:5d}  {r['steps']:5d}  {r['error']:9.4f}  {r['other']:11.4f}"
            f"  {r['true_error']:.4f}"
        )
