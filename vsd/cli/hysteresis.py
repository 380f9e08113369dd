"""``vsd hysteresis`` (docs/cli-json.md): chapter 6 on one or more traces."""

from __future__ import annotations

import json

from vsd.cli.tables import fmt, table
from vsd.hysteresis import ROBUST_METHODS, HysteresisResult, determine
from vsd.hysteresis.segments import SETTLE
from vsd.identification.result import json_number, json_vector
from vsd.trace_csv import read_trace


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "hysteresis",
        help="determine the hysteresis in trace data (thesis chapter 6)",
        description="Hysteresis per DOF, signal and speed; with several speeds the speed model "
        "H(v) = ΔT·v + H0 and the sample delay.",
    )
    p.add_argument("traces", nargs="+", metavar="TRACE.csv", help="one or more trace CSV files")
    p.add_argument(
        "--robust",
        choices=ROBUST_METHODS,
        default="huber",
        help="line fits: huber (default), tukey (bisquare, from the Huber fit) or none",
    )
    p.add_argument(
        "--settle",
        type=float,
        default=SETTLE,
        metavar="S",
        help=f"seconds of constant speed a sample needs either side (default {SETTLE})",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run_hysteresis)


def run_hysteresis(args) -> int:
    from vsd.cli.analysis import UsageError

    if not args.settle >= 0:
        raise UsageError("--settle must be ≥ 0 seconds")
    traces = [read_trace(path) for path in args.traces]
    result = determine(traces, robust=args.robust, settle=args.settle)
    if args.json:
        out = result_json(result)
        out["traces"] = list(args.traces)
        out["robust"] = args.robust
        print(json.dumps(out))
    else:
        print(result_text(result, args))
    return 0


def _matrix(a) -> list | None:
    return None if a is None else [json_vector(row) for row in a]


def result_json(result: HysteresisResult) -> dict:
    signal, robot = result.signal_model, result.robot_model
    delays = result.signal_delay()
    return {
        "dofs": result.dofs,
        "signals": result.signals,
        "per_speed": [
            {
                "dof": e.dof,
                "speed": json_number(e.speed),
                "h_s": json_vector(e.h_s),
                "h_r": json_vector(e.h_s @ result.J),
                "samples": e.samples,
                "trace": e.trace,
            }
            for e in result.entries
        ],
        "H_s": _matrix(result.H_s),
        "H_r": _matrix(result.H_r),
        "feature_jacobian": _matrix(result.F),
        "dT_s": _matrix(signal and signal.dT),
        "H_s0": _matrix(signal and signal.H0),
        "dT_r": _matrix(robot and robot.dT),
        "H_r0": _matrix(robot and robot.H0),
        "dT_r_error": _matrix(robot and robot.dT_error),
        "H_r0_error": _matrix(robot and robot.H0_error),
        "sample_delay": json_number(result.sample_delay),
        "signal_delay": None if delays is None else _matrix(delays[0]),
        "signal_delay_reason": None if delays is None else delays[1],
        "notes": result.notes,
    }


def result_text(result: HysteresisResult, args) -> str:
    names = ", ".join(args.traces)
    lines = [f"vsd hysteresis — {names} (robust fit: {args.robust})", ""]
    lines.append("Hysteresis per DOF step and speed: h = (h_f − h_b)/2 in signal units (6.3.1)")
    lines.append(
        table(
            ["DOF", "speed", "samples", *result.signals],
            [[e.dof, e.speed, e.samples, *e.h_s] for e in result.entries],
        )
    )
    lines += ["", "H_r = H_s J (robot space, at each DOF's first speed)"]
    lines.append(
        table(["DOF", *result.dofs], [[d, *result.H_r[i]] for i, d in enumerate(result.dofs)])
    )
    robot = result.robot_model
    if robot is None:
        lines += [
            "",
            "Speed model: needs at least two speeds per DOF (several traces or the "
            "dual-speed trace).",
        ]
    else:
        lines += ["", "Speed model H_r(v) = ΔT_r·v + H_r0 (6.8)"]
        rows = []
        for i, dof in enumerate(result.dofs):
            rows.append([dof, robot.dT[i, i], robot.dT_error[i, i], *robot.H0[i]])
        lines.append(table(["DOF", "ΔT_r (s)", "± s", *[f"H_r0 {d}" for d in result.dofs]], rows))
        delay = result.sample_delay
        first = "robot position" if delay is not None and delay > 0 else "sensor data"
        lines += ["", f"sample delay Δt = {fmt(delay)} s ({first} sampled first, 6.2.1)"]
        per_signal, _ = result.signal_delay()
        lines += ["", "Signal delays ΔT_s / F (s; — where the sensitivity is too small)"]
        lines.append(
            table(
                ["DOF", *result.signals], [[d, *per_signal[i]] for i, d in enumerate(result.dofs)]
            )
        )
    if result.notes:
        lines += ["", "Notes:"] + [f"  {note}" for note in result.notes]
    return "\n".join(lines)
