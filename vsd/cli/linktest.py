"""``vsd link-test CELL.yaml [--duration S] [--json]``: prove the robot link on its own."""

from __future__ import annotations

import asyncio
import json
import sys

from vsd.cli import load_cell, seconds_between


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "link-test",
        help="run only the robot link, answering zero corrections, and judge it",
        description=(
            "Run only the robot link of a cell, answering every telegram with a zero "
            "correction (the robot never moves), show its figures live and end with a "
            "verdict. Exit 0: link ready; 1: not ready (the reasons are printed)."
        ),
    )
    p.add_argument("config", help="cell configuration (YAML)")
    p.add_argument(
        "--duration",
        type=seconds_between(0.5, 86_400),
        default=20.0,
        help="seconds to listen (default 20)",
    )
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(run=run_link_test)


def run_link_test(args) -> int:
    from drivers.kuka_rsi.process import LinkError
    from vsd.commissioning.link_test import figures_line, run_3964r, run_rsi

    config = load_cell(args.config, "vsd link-test")
    if config is None:
        return 1

    def show(line: str) -> None:
        if not args.json:
            print(line, flush=True)

    runner = run_rsi if config.robot.link == "rsi" else run_3964r
    if not args.json:
        print(f"link test of cell {config.cell.name}: zero corrections only", flush=True)
    try:
        result = asyncio.run(runner(config, args.duration, show))
    except LinkError as exc:
        hint = " (is the vsd service running? stop it first: systemctl stop vsd)"
        print(
            f"vsd link-test: the robot link cannot start: {exc}"
            + (hint if "in use" in str(exc) else ""),
            file=sys.stderr,
        )
        return 1
    except OSError as exc:  # a serial port that does not exist or is taken
        print(f"vsd link-test: cannot open the link: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result))
    else:
        if result.get("cycle_s") and result.get("cycle_jitter_p99_s") is not None:
            print(figures_line(result))
        print(result["summary"])
        for problem in result["problems"][1:]:
            print(f"  also: {problem}")
    return 0 if result["ready"] else 1
