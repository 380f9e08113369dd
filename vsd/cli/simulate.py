"""``vsd simulate``: the built-in simulated cell (see simulators.simulated_cell)."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
from pathlib import Path

import numpy as np

from vsd.cli.signals import (
    EXIT_SIGINT,
    EXIT_SIGTERM,
    run_cancelled_by_signal,
    run_until_stopped,
    say_stopped,
)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="run the built-in simulated cell",
        description="Train, identify and run production cycles on the "
        "built-in simulated cell (robot over RSI UDP).",
    )
    p.add_argument(
        "--cycles",
        type=int,
        default=3,
        help="production cycles after the training: the part is moved by up to ±1 mm and "
        "the daemon corrects it (default 3; 0: train only)",
    )
    p.add_argument(
        "--link",
        choices=("rsi", "rsi-tcp", "3964r"),
        default="rsi",
        help="robot link: RSI over UDP (KR C4, default), RSI over TCP (KR C2), or 3964R over a pty",
    )
    p.add_argument(
        "--control-mode",
        choices=("sync", "async"),
        help="measure with the robot standing (sync) or while it moves (async, RSI only); "
        "default the cell's control.mode (when it has none: async over RSI, sync over "
        "3964R, see docs/control.md)",
    )
    p.add_argument(
        "--log-level",
        choices=("debug", "info", "warning"),
        default="warning",
        help="the daemon's structured log on stderr (default warning)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the simulated cell's randomness (part offsets, sensor noise, the robot's "
        "repeatability): the same seed gives the same run (default 0)",
    )
    p.add_argument(
        "--storage",
        type=Path,
        default=Path("vsd-simulated"),
        help="folder for cell.yaml, robot-files/, traces/, models/ and controls/ "
        "(default vsd-simulated/ in the current directory)",
    )
    p.add_argument(
        "--scenario",
        choices=("default", "six-dof", "positions", "sensor-swap", "new-sensor"),
        default="default",
        help="default: X, Y, Z trained and controlled (cell-simulated.yaml); six-dof: X, Y, Z, A, "
        "B, C, parts also turned by up to ±0.3° (cell-simulated-six-dof.yaml); positions: a "
        "part with two correction points, each trained and corrected in every cycle "
        "(cell-simulated-positions.yaml); sensor-swap: "
        "two cycles, then dz1 is replaced (0.3 mm off), a nominal re-teach, then the cycles; "
        "new-sensor: after training dz1 reports its changes 20 %% larger, the cycles run with "
        "identification.learn on, a fresh training at the end is the reference (docs/learning.md)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument(
        "--hardware-only",
        action="store_true",
        help="only the simulated hardware, as a bench for vsd link-test, sensor-test and run "
        "(writes STORAGE/cell.yaml; the robot program restarts whenever it ends; Ctrl-C ends)",
    )
    p.add_argument(
        "--rsi-port", type=int, help="with --hardware-only: the RSI port (default the cell's 49152)"
    )
    p.set_defaults(run=run_simulate)


def run_hardware_only(args, simulation) -> int:
    from simulators.hardware_bench import serve_hardware

    def serve(stop: asyncio.Event):
        return serve_hardware(simulation, stop, lambda t: print(t, flush=True), args.rsi_port)

    signum, _ = run_until_stopped(serve)
    if signum is not None:
        say_stopped("vsd simulate", signum)
    return EXIT_SIGINT if signum == signal.SIGINT else 0


def _busy_note() -> str:
    """A busy machine is the usual reason a simulated training is refused: say how busy."""
    load = os.getloadavg()[0]
    cores = os.cpu_count() or 1
    if load <= cores:
        return ""
    return f" (the machine is busy: load average {load:.1f} on {cores} cores)"


def run_simulate(args) -> int:
    from simulators.cell_hardware import HardwareError
    from simulators.simulated_cell import SCENARIOS, Simulation, SimulationError
    from simulators.simulated_cell import run as run_simulation
    from vsd.cli.analysis import UsageError
    from vsd.logs import configure as configure_logs

    if args.cycles < 0:
        raise UsageError("--cycles must be >= 0")
    quiet = args.json

    def say(text: str) -> None:
        if not quiet:
            print(text, flush=True)

    if args.rsi_port is not None:  # checked before anything starts or prints
        if not args.hardware_only:
            raise UsageError("--rsi-port goes with --hardware-only")
        if not 1 <= args.rsi_port <= 65535:
            raise UsageError(f"--rsi-port {args.rsi_port} is not a port (1-65535)")
    configure_logs(args.log_level)
    link = {
        "rsi": "RSI UDP (4 ms)",
        "rsi-tcp": "RSI TCP (4 ms)",
        "3964r": "3964R (pty, stop and go)",
    }[args.link]
    say(
        f"vsd simulate — the built-in cell: KUKA over {link}, five optoNCDT lasers, a "
        "Gocator, a GigE camera; joint play 0.05 mm, repeatability 0.15 mm"
    )
    link = "rsi-udp" if args.link == "rsi" else args.link
    if args.control_mode == "async" and link == "3964r":
        raise UsageError("--control-mode async needs RSI: 3964R is stop and go (sync)")
    simulation = Simulation(
        cycles=args.cycles,
        seed=args.seed,
        link=link,
        storage=args.storage,
        control_mode=args.control_mode,
        config=SCENARIOS[args.scenario],
        scenario=args.scenario,
    )
    if args.hardware_only:
        return run_hardware_only(args, simulation)
    try:
        if args.scenario == "new-sensor":
            from simulators.new_sensor import print_summary, run_new_sensor

            signum, summary = run_cancelled_by_signal(run_new_sensor(simulation, say))
            if signum is None:
                return print_summary(summary, args.json)
        else:
            signum, summary = run_cancelled_by_signal(run_simulation(simulation, say))
    except (SimulationError, HardwareError) as exc:
        print(f"vsd simulate: failed: {exc}{_busy_note()}", file=sys.stderr)
        return 1
    if signum is not None:
        say_stopped("vsd simulate", signum)
        return EXIT_SIGINT if signum == signal.SIGINT else EXIT_SIGTERM
    if args.json:
        print(json.dumps(summary))
        return 0
    ident = summary["identification"]
    print(
        f"training: {summary['training']['samples']} samples in "
        f"{summary['training']['duration_s']:.1f} s (trace and model under {args.storage})"
    )
    print(
        f"identification: {ident['method']}, COD {np.round(ident['cod'], 4).tolist()}, "
        f"κ {ident['condition']:.3g}"
    )
    if "swap" in summary:
        swap = summary["swap"]
        print(
            f"sensor swap after cycle {swap['cycles_before']}: {swap['sensor']} replaced; "
            f"re-teach (model version {swap['version']}) re-taught {', '.join(swap['retaught'])}"
        )
    print(f"trainings {summary['trainings']}, nominal re-teaches {summary['reteaches']}")
    for k, c in enumerate(summary["cycles"], 1):
        worst = max(abs(e) for e in c["final_error"])
        at = f" at {c['position']}" if len(summary["positions"]) > 1 else ""
        print(
            f"cycle {k}{at}: part offset {np.round(c['offset'], 3).tolist()} mm, {c['reason']} "
            f"in {c['control_time_s']:.2f} s ({c['steps']} steps), worst true error "
            f"{worst:.4f} mm"
        )
    link = summary["link"]
    p99 = link["reply_latency_p99_s"]
    latency = f", reply p99 {p99 * 1e3:.3f} ms" if p99 is not None else ""
    print(
        f"link {link['kind']}: {link['telegrams']} telegrams, {link['late']} late{latency}; "
        f"the simulated controller missed {link.get('robot_missed_cycles', 0)} cycles itself"
    )
    ok = all(c["converged"] for c in summary["cycles"])
    print("all cycles converged" if ok else "some cycles did not converge", file=sys.stdout)
    return 0 if ok else 1
