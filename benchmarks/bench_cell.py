"""Control benchmark: ``python -m benchmarks.bench_cell [--cycles N] [--sweep R]``.

The simulated cell (robot over RSI UDP, 4 ms; repeatability 0.15 mm, play 0.05 mm; five
optoNCDT lasers and a Gocator) is trained once; then N production cycles run with the
shipped controller settings and, on the same model and the same parts (same seed, same
count), N cycles with the thesis' gain Kp = 0.2 (its Fig. 7.4 setting) as the baseline. Each
part lies up to ±1 mm off nominal in X, Y and Z. Printed per run: control time and the true
final error (from the simulator) as median, p95 and maximum, the share of cycles within
±0.01 mm, and the false "converged": cycles that ended converged with a true error over the
tolerance (the sweep's 0.01 mm; the shipped settings' goal of 0.01 mm; must be 0), and over
twice it (a gross one, like the 0.416 mm cycle of issue 19).
Then the ratios of our control time to the baseline's and to the thesis' 3.2 s (7.2: 0.01 mm
reached at Kp = 0.2 in 3.2 s, on a KR C2 whose RSI cycle was 12 ms; ours is 4 ms).

``--mode sync|async|both``: instead, the shipped settings in each mode (issue 20) on the same
parts and model: control time, true final error, false "converged", and the ratio of each
cycle's control time to its physical limit (its largest |offset| over that DOF's rate
limit, plus the hold time) and to its travel limit (the same for the correction the job
made, from the correction it started at). Async also prints the
pace floor (``pace_floor``: the first sample of every signal, one straight move at the
rate limit, the settle, the hold and a sample's latency) over both limits, and the
control time over the floor; and the frame floor (``frame_floor``: the same one perfect
decision, the hold then met only by a frame of the slowest signal, on the job's own frame
grid) over the issue's limit, and the control time over it.

``--camera-rate HZ``: the production cycles with the simulated camera (and the cell file's
camera) at that frame rate instead of the built-in 10 Hz: how the pace the camera sets
weighs in the control time.

The modes take turns, one run of ``CHUNK`` cycles each, so that both see the same load.

``--stop thesis`` with ``--mode``: the thesis' stop criterion (0.01 mm held 0.12 s) instead
of the shipped one.

``--sweep R``: R rounds of five cycles each at Kp 0.1, 0.2, 0.35, 0.5, 0.7 and 1.0 with
tolerance 0.01 mm and hold 0.12 s on the one model (the sweep that found the 0.416 mm cycle);
with ``--mode``, in each mode.

``--methods``: the table of identification method (feature, weighted, direct, ridge, lasso)
× mode (sync, async; or ``--mode``'s): a model trained with each method (the same seed: the
same training), N cycles each on the same parts, the thesis' stop criterion.

``--schedule``: the adaptive gain (``control.gain_schedule``) against fixed gains, async.

``--variants JSON``: named async control settings (``{"Kp 0.7": {"gain": 0.7}, ...}``, over
the thesis' stop criterion) against each other, taking turns run by run on the same parts,
with the medians of the first step, the robot's last motion, the steps and the reversals of
the commanded total from each job's run record; ``--dump PATH`` writes every cycle with its
record as JSON. ``--keep DIR`` copies the trained cell there, for ``--trained DIR``.

Figures are printed, not asserted: this machine is shared and timing is noisy.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import yaml

THESIS_TIME = 3.2  # s to 0.01 mm at Kp = 0.2 (thesis 7.2), at the KR C2's 12 ms RSI cycle
# mm: the simulated cell's goal for the true error (its control.tolerance, 0.005 mm, is on
# the estimate, so that the true error stays within this)
GOAL = 0.01
SWEEP_GAINS = (0.1, 0.2, 0.35, 0.5, 0.7, 1.0)
METHODS = ("feature", "weighted", "direct", "ridge", "lasso")  # identification.method's
# Imports of the simulated cell are made inside the functions: the RSI link process is
# spawned and imports this module again, which on a starved machine must stay light (its
# start has 15 s).


def _quiet(_text: str) -> None:
    pass


CHUNK = 20  # cycles per simulated run: a run that breaks (a robot that stopped RSI on a
# starved machine) costs these, not the whole benchmark
failures: list[str] = []
ATTEMPTS = 3  # starts of a simulated run (the RSI link process may not start on a starved machine)


# Hz: ``--camera-rate``, the simulated camera's frame rate and the cell file's (None: the
# built-in cell's 10 Hz) — the pace async decides at
CAMERA_RATE: float | None = None


def camera_at(rate: float | None, overrides: dict, seed: int) -> tuple[dict, object]:
    """The overrides and hardware settings of a cell whose camera runs at ``rate``."""
    from simulators.cell_hardware import HardwareSettings
    from simulators.simulated_cell import CONFIG

    if rate is None:
        return overrides, None
    camera = {**yaml.safe_load(CONFIG.read_text())["sensors"]["camera"], "rate": rate}
    sensors = {**overrides.get("sensors", {}), "camera": camera}
    return {**overrides, "sensors": sensors}, HardwareSettings(seed=seed, camera_rate=rate)


def cycles(storage: Path, count: int, seed: int, overrides: dict, mode=None) -> list[dict]:
    """``count`` cycles in runs of ``CHUNK``, the k-th run's parts placed by ``seed + k``
    (the same seed and count place the same parts)."""
    from simulators.simulated_cell import Simulation, run

    out = []
    for k, start in enumerate(range(0, count, CHUNK)):
        n = min(CHUNK, count - start)
        settings, hardware = camera_at(CAMERA_RATE, overrides, seed + k)
        sim = Simulation(
            cycles=n,
            seed=seed + k,
            storage=storage,
            retrain=False,
            overrides=settings,
            hardware=hardware,
            control_mode=mode,
        )
        for attempt in range(ATTEMPTS):
            try:
                result = asyncio.run(run(sim, _quiet))
            except (RuntimeError, TimeoutError) as exc:
                # a link that did not start on a starved machine: its run is tried again
                lost = f"{n} cycles (seed {seed + k}, {overrides or 'shipped'}, {mode}): {exc}"
                if attempt == ATTEMPTS - 1 or "did not start" not in str(exc):
                    failures.append(lost)
                    break
                continue
            for cycle in result["cycles"]:
                cycle["limit_s"] = physical_limit(cycle, result["control"])
                cycle["control"] = result["control"]  # for the limits from the run record
            out += result["cycles"]
            break
    return out


def physical_limit(cycle: dict, control: dict) -> float:
    """The shortest time the cycle can take: its largest |offset| over that DOF's rate
    limit, plus the hold time (NaN without rates: 3964R)."""
    rates = control["rate_per_s"]
    if not rates:
        return float("nan")
    travel = max(abs(o) / rates[d] for d, o in zip(control["dofs"], cycle["offset"], strict=True))
    return travel + control["hold"]


def travel_limit(cycle: dict, control: dict) -> float:
    """The shortest time for the correction the job made: its largest |final − starting
    total correction| over that DOF's rate limit, plus the hold. It equals the issue's
    limit when the job starts from zero correction (an RSI session per job, as the exported
    program runs it); a job that starts from an earlier correction (a program that keeps
    RSI on) travels farther. NaN without rates (3964R) or a run record."""
    rates = control["rate_per_s"]
    steps = (cycle.get("record") or {}).get("steps") or []
    if not rates or not steps:
        return float("nan")
    start = np.asarray(steps[0]["total"], float) - np.asarray(steps[0]["correction"], float)
    end = np.asarray(steps[-1]["total"], float)
    travel = max(abs(e - s) / rates[d] for d, s, e in zip(control["dofs"], start, end, strict=True))
    return float(travel + control["hold"])


def pace_floor(cycle: dict, control: dict) -> float:
    """Async: the earliest a loop that decides on samples of every signal could end the
    job — the first such sample received (s since the job began), one straight move over
    the job's travel at the rate limit, ``SETTLE``, the hold, and one sample's latency (its
    receive time less its data time, the job's median). A lower bound: it assumes that
    first decision perfect (the play included) and the hold's last data on time."""
    from vsd.daemon.async_control import SETTLE

    timeline = (cycle.get("record") or {}).get("timeline") or []
    samples = [e for e in timeline if e["event"] == "sample"]
    limit = travel_limit(cycle, control)
    if not samples or not np.isfinite(limit):
        return float("nan")
    latency = float(np.median([e["at"] - e["data"] for e in samples]))
    return float(samples[0]["at"] + limit + SETTLE + latency)


def frame_floor(cycle: dict, control: dict) -> float:
    """Async: ``pace_floor`` on the slowest signal's frames — the one perfect decision on
    the first sample, the straight move, ``SETTLE``; then the hold runs from there and is
    met only by a frame (a sample's data instant, on the job's own frame grid: its first
    sample's instant plus whole periods) at least the hold time later; plus the latency.
    What the stop criterion costs at this sample rate even with no second decision."""
    from vsd.daemon.async_control import SETTLE

    timeline = (cycle.get("record") or {}).get("timeline") or []
    samples = [e for e in timeline if e["event"] == "sample"]
    limit = travel_limit(cycle, control)
    if len(samples) < 2 or not np.isfinite(limit):
        return float("nan")
    instants = np.array([e["data"] for e in samples], float)
    largest = float(np.diff(instants).max())
    frames = [float(instants[0])]
    for t in instants[1:]:  # a second sample of one frame is not a frame
        if t - frames[-1] > 0.5 * largest:
            frames.append(float(t))
    period = float(np.median(np.diff(frames))) if len(frames) > 1 else largest
    latency = float(np.median([e["at"] - e["data"] for e in samples]))
    since = samples[0]["at"] + (limit - control["hold"]) + SETTLE
    count = np.ceil((since + control["hold"] - frames[0]) / period)
    return float(frames[0] + count * period + latency)


def compare_modes(storage: Path, count: int, seed: int, modes: list[str], stop=None) -> None:
    # the modes take turns run by run (the k-th run of each places the same parts): on a
    # shared machine both then see the same load, not one the quiet hour and one the busy
    by_mode: dict[str, list[dict]] = {mode: [] for mode in modes}
    loads = [os.getloadavg()[0]]
    for k, start in enumerate(range(0, count, CHUNK)):
        for mode in modes:
            n = min(CHUNK, count - start)
            by_mode[mode] += records_of(storage, n, seed + k, stop or {}, mode)
            loads.append(os.getloadavg()[0])
    print(f"\nload average (1 min) after each run: {min(loads):.1f} … {max(loads):.1f}")
    medians = {}
    for mode in modes:
        runs = by_mode[mode]
        print()
        medians[mode] = summary(f"{mode} ({'thesis stop' if stop else 'shipped'})", runs, GOAL)
        print_limit_ratio(runs)
    if len(medians) == 2:
        print(f"\nasync median control time: {medians['async'] / medians['sync']:.2f}× sync's")


def _ratios(runs: list[dict], over, under) -> list[float]:
    out = []
    for c in runs:
        top = over(c) if callable(over) else c[over]
        bottom = under(c) if callable(under) else c[under]
        if top is not None and np.isfinite(top) and np.isfinite(bottom) and bottom > 0:
            out.append(top / bottom)
    return out


def print_limit_ratio(runs: list[dict]) -> None:
    """Each cycle's control time over its physical limit (the issue's: the part's largest
    |offset|; the travel the job made), and, async, its pace floor over both limits and the
    control time over the floor: median, p95, max."""
    travel = lambda c: travel_limit(c, c["control"]) if "control" in c else np.nan  # noqa: E731
    floor = lambda c: pace_floor(c, c["control"]) if "control" in c else np.nan  # noqa: E731
    frames = lambda c: frame_floor(c, c["control"]) if "control" in c else np.nan  # noqa: E731
    rows = {
        "time / physical limit": _ratios(runs, "control_time_s", "limit_s"),
        "time / travel limit": _ratios(runs, "control_time_s", travel),
        "pace floor / physical lim.": _ratios(runs, floor, "limit_s"),
        "pace floor / travel limit": _ratios(runs, floor, travel),
        "time / pace floor": _ratios(runs, "control_time_s", floor),
        "frame floor / phys. lim.": _ratios(runs, frames, "limit_s"),
        "time / frame floor": _ratios(runs, "control_time_s", frames),
    }
    for name, ratio in rows.items():
        if ratio:
            print(
                f"{'':<22} {name:<26} median {np.median(ratio):.2f}  "
                f"p95 {np.percentile(ratio, 95):.2f}  max {max(ratio):.2f}"
            )


def false_converged(runs: list[dict], tolerance: float) -> tuple[int, int]:
    """Cycles that ended converged with a true error over ``tolerance``, and over twice it."""
    worst = [np.abs(c["final_error"]).max() for c in runs if c["converged"]]
    return sum(w > tolerance for w in worst), sum(w > 2 * tolerance for w in worst)


def summary(name: str, runs: list[dict], tolerance: float) -> float:
    if not runs:
        print(f"{name:<22} no cycles")
        return float("nan")
    # a failed job may report no control time (it ended before control began)
    times = np.array([c["control_time_s"] for c in runs if c["control_time_s"] is not None])
    times = times if len(times) else np.array([np.nan])
    errors = np.array([np.abs(c["final_error"]).max() for c in runs])
    converged = sum(c["converged"] for c in runs)
    over, gross = false_converged(runs, tolerance)
    print(
        f"{name:<22} {len(runs):>4} cycles, converged {converged}/{len(runs)}, within "
        f"±0.01 mm {np.mean(errors < 0.01):.0%}\n"
        f"{'':<22} control time  median {np.median(times):.2f} s  p95 "
        f"{np.percentile(times, 95):.2f} s  max {times.max():.2f} s\n"
        f"{'':<22} final error   median {np.median(errors) * 1e3:.1f} µm  p95 "
        f"{np.percentile(errors, 95) * 1e3:.1f} µm  max {errors.max() * 1e3:.1f} µm\n"
        f"{'':<22} false converged: {over} over the tolerance ({tolerance:g} mm), "
        f"{gross} over twice it"
    )
    return float(np.median(times))


STOP = {"tolerance": dict.fromkeys("XYZ", 0.01), "hold": 0.12}  # the thesis' stop criterion


def sweep(storage: Path, rounds: int, seed: int, modes=(None,)) -> None:
    """Kp 0.1 … 1.0, per mode (None: the cell's default), with the thesis' stop criterion."""
    for mode in modes:
        print(f"\nsweep ({mode or 'default mode'}): {rounds} × 5 cycles per gain, {STOP}")
        totals = {gain: [] for gain in SWEEP_GAINS}
        for r in range(rounds):
            for gain in SWEEP_GAINS:
                control = {"gain": gain, **STOP}
                totals[gain] += cycles(storage, 5, seed + 100 * r, {"control": control}, mode)
        for gain, runs in totals.items():
            summary(f"{mode or ''} Kp {gain:g}", runs, 0.01)


def methods_table(trained: Path, seed: int, count: int, modes: list[str]) -> None:
    """Thesis 8.3: identification method × controller mode on the same parts: the one
    training trace identified with each method, N cycles per method and mode."""
    from vsd.config import load_config
    from vsd.daemon.modelling import identify_trace, store_model
    from vsd.model_store import ModelStore
    from vsd.trace_csv import read_trace

    trace_path = sorted((trained / "traces").glob("training-*.csv"))[-1]
    trace = read_trace(trace_path)

    rows = []
    for method in METHODS:
        storage = Path(tempfile.mkdtemp(prefix=f"vsd-bench-{method}-"))
        try:
            shutil.copytree(trained, storage, dirs_exist_ok=True)
            config = load_config(storage / "cell.yaml")
            settings = config.identification.model_copy(update={"method": method})
            config = config.model_copy(update={"identification": settings})
            result, _ = identify_trace(trace, config)
            store_model(ModelStore(storage / "models"), result, trace, trace_path, config)
            overrides = {"identification": {"method": method}, "control": dict(STOP)}
            for mode in modes:
                rows.append((method, mode, cycles(storage, count, seed, overrides, mode)))
        finally:
            shutil.rmtree(storage, ignore_errors=True)
    print(
        "\n| method | mode | cycles | converged | control time median / max (s) | "
        "true error median / max (µm) | false converged |"
    )
    print("|---|---|---|---|---|---|---|")
    for method, mode, runs in rows:
        times = [c["control_time_s"] for c in runs if c["control_time_s"] is not None]
        errors = [np.abs(c["final_error"]).max() * 1e3 for c in runs]
        over, _ = false_converged(runs, 0.01)
        converged = sum(c["converged"] for c in runs)
        t = f"{np.median(times):.2f} / {max(times):.2f}" if times else "–"
        e = f"{np.median(errors):.1f} / {max(errors):.1f}" if errors else "–"
        print(f"| {method} | {mode} | {len(runs)} | {converged} | {t} | {e} | {over} |")


def schedule_compare(storage: Path, count: int, seed: int) -> None:
    """The adaptive gain against fixed gains, async, the thesis' stop criterion."""
    print(f"\ngain schedule (async, {STOP}):")
    variants = {
        "Kp 0.7": {"gain": 0.7},
        "Kp 1.0": {"gain": 1.0},
        "schedule 0.4→1.0 (0.1 mm)": {"gain_schedule": {"near": 0.4, "far": 1.0, "width": 0.1}},
    }
    for name, control in variants.items():
        runs = cycles(storage, count, seed, {"control": {**control, **STOP}}, "async")
        summary(name, runs, 0.01)


def records_of(storage: Path, count: int, seed: int, overrides: dict, mode) -> list[dict]:
    """``cycles`` with each cycle's stored run record (``record``: its timeline and steps)."""
    controls = storage / "controls"
    shutil.rmtree(controls, ignore_errors=True)
    runs = cycles(storage, count, seed, overrides, mode)
    records = [json.loads(p.read_text()) for p in sorted(controls.glob("*.json"))]
    if len(records) == len(runs):
        for cycle, record in zip(runs, records, strict=True):
            cycle["record"] = record.get("run", record)
    return runs


def approach(cycle: dict) -> dict[str, float]:
    """From an async cycle's run record: when the first step was sent, when the robot last
    moved (the hold's ``stood``), the steps, and the reversals of the commanded total (a
    DOF's change between decisions changing sign)."""
    record = cycle.get("record") or {}
    timeline = record.get("timeline", [])
    steps = [e["at"] for e in timeline if e["event"] == "step"]
    met = [e for e in timeline if e["event"] == "hold met"]
    totals = np.array([s["total"] for s in record.get("steps", [])], float)
    changes = np.diff(totals, axis=0) if len(totals) > 1 else np.zeros((0, 1))
    changes = np.where(np.abs(changes) > 1e-6, np.sign(changes), 0.0)
    reversals = 0
    for column in changes.T:
        moving = column[column != 0]
        reversals += int(np.sum(moving[1:] != moving[:-1]))
    return {
        "first step": steps[0] if steps else np.nan,
        "stood": met[-1]["stood"] if met else np.nan,
        "steps": float(len(steps)),
        "reversals": float(reversals),
    }


def compare_variants(
    storage: Path, count: int, seed: int, variants: dict[str, dict], dump: Path | None = None
) -> None:
    """Control settings against each other in async, the thesis' stop criterion, the
    variants taking turns run by run on the same parts (as ``compare_modes``)."""
    by_name: dict[str, list[dict]] = {name: [] for name in variants}
    loads = [os.getloadavg()[0]]
    for k, start in enumerate(range(0, count, CHUNK)):
        for name, control in variants.items():
            n = min(CHUNK, count - start)
            overrides = {"control": {**STOP, **control}}
            by_name[name] += records_of(storage, n, seed + k, overrides, "async")
            loads.append(os.getloadavg()[0])
    print(f"\nload average (1 min) after each run: {min(loads):.1f} … {max(loads):.1f}")
    if dump is not None:  # every cycle with its run record, for a closer look
        dump.write_text(json.dumps(by_name))
    for name, runs in by_name.items():
        print()
        summary(name, runs, GOAL)
        print_limit_ratio(runs)
        phases = [approach(c) for c in runs if c["converged"]]
        if phases:
            figures = "  ".join(
                f"{key} {np.nanmedian([p[key] for p in phases]):.3g}" for key in phases[0]
            )
            print(f"{'':<22} medians (converged): {figures}")


def train(storage: Path, trained: Path | None, seed: int) -> None:
    """A trained cell in ``storage``: a copy of ``trained``'s, or trained once here."""
    from simulators.simulated_cell import Simulation, run

    if trained:
        shutil.copytree(trained, storage, dirs_exist_ok=True)
    else:
        print("training the simulated cell once …", flush=True)
        asyncio.run(run(Simulation(cycles=0, seed=seed, storage=storage), _quiet))


def main() -> None:
    from vsd.logs import configure as configure_logs

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=200)
    parser.add_argument("--sweep", type=int, default=0, metavar="ROUNDS")
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--mode", choices=("sync", "async", "both"))
    parser.add_argument(
        "--trained",
        type=Path,
        help="a trained cell's storage to start from (its model and training trace)",
    )
    parser.add_argument(
        "--stop",
        choices=("shipped", "thesis"),
        default="shipped",
        help="--mode's stop criterion: the cell's, or 0.01 mm held 0.12 s",
    )
    parser.add_argument(
        "--methods", action="store_true", help="the identification method × mode table (thesis 8.3)"
    )
    parser.add_argument(
        "--schedule", action="store_true", help="the adaptive gain against fixed ones (async)"
    )
    parser.add_argument(
        "--variants",
        type=json.loads,
        metavar="JSON",
        help='async control settings against each other, e.g. \'{"Kp 0.7": {"gain": 0.7}}\'',
    )
    parser.add_argument("--dump", type=Path, help="--variants: every cycle and record as JSON")
    parser.add_argument(
        "--camera-rate",
        type=float,
        metavar="HZ",
        help="production cycles with the camera at this frame rate (the built-in cell's: 10)",
    )
    parser.add_argument(
        "--keep", type=Path, help="copy the trained cell's storage here (for --trained)"
    )
    args = parser.parse_args()
    if args.camera_rate is not None and not 0 < args.camera_rate <= 100:
        parser.error(f"--camera-rate {args.camera_rate:g}: a frame rate in (0, 100] Hz")
    global CAMERA_RATE
    CAMERA_RATE = args.camera_rate
    configure_logs("warning")
    storage = Path(tempfile.mkdtemp(prefix="vsd-bench-cell-"))
    try:
        train(storage, args.trained, args.seed)
        modes = ["sync", "async"] if args.mode in (None, "both") else [args.mode]
        if args.keep:
            shutil.copytree(storage, args.keep, dirs_exist_ok=True)
        if args.variants:
            compare_variants(storage, args.cycles, args.seed, args.variants, args.dump)
        elif args.methods:
            methods_table(storage, args.seed, args.cycles, modes)
        elif args.schedule:
            schedule_compare(storage, args.cycles, args.seed)
        elif args.mode and not args.sweep:
            stop = {"control": dict(STOP)} if args.stop == "thesis" else {}
            compare_modes(storage, args.cycles, args.seed, modes, stop)
        elif args.cycles and not args.sweep:
            ours = cycles(storage, args.cycles, args.seed, {})
            # the baseline on the same parts: the same seed places them, the same count
            baseline = cycles(storage, args.cycles, args.seed, {"control": {"gain": 0.2}})
            print()
            t_ours = summary("shipped (Kp 0.7)", ours, GOAL)
            t_base = summary("baseline (Kp 0.2)", baseline, GOAL)
            print(
                f"\ncontrol time, median: {t_ours / t_base:.2f}× the Kp 0.2 baseline's on the "
                f"same parts, {t_ours / THESIS_TIME:.2f}× the thesis' {THESIS_TIME} s (Kp 0.2, "
                "KR C2 at a 12 ms RSI cycle; ours 4 ms)"
            )
        if args.sweep:
            sweep(storage, args.sweep, args.seed, modes if args.mode else (None,))
        for failure in failures:
            print(f"run lost: {failure}")
    finally:
        shutil.rmtree(storage, ignore_errors=True)


if __name__ == "__main__":
    main()
