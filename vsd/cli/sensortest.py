"""``vsd sensor-test CELL.yaml [SENSOR] [--duration S] [--save-frames DIR] [--json]``."""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path

from vsd.cli import load_cell, seconds_between


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sensor-test",
        help="stream the sensors, show their values and evaluations, check them",
        description=(
            "Stream each sensor of a cell (or only SENSOR) with the daemon's drivers and "
            "evaluations, show rate, values and errors live, and check them against the "
            "configuration: the rate, device errors, evaluations that succeed and each "
            "signal's expect: [low, high]. Exit 0: as configured; 1: problems (printed)."
        ),
    )
    p.add_argument("config", help="cell configuration (YAML)")
    p.add_argument("sensor", nargs="?", help="test only this sensor")
    p.add_argument(
        "--duration", type=seconds_between(0.5, 3600), default=10.0, help="seconds (default 10)"
    )
    p.add_argument(
        "--save-frames", metavar="DIR", help="save each camera's newest frame as DIR/SENSOR.png"
    )
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(run=run_sensor_test_command)


def run_sensor_test_command(args) -> int:
    from vsd.commissioning.sensor_test import run_sensor_test

    config = load_cell(args.config, "vsd sensor-test")
    if config is None:
        return 1
    if args.sensor is not None and args.sensor not in config.sensors:
        known = ", ".join(config.sensors) or "none"
        print(f"vsd sensor-test: no sensor {args.sensor!r} (configured: {known})", file=sys.stderr)
        return 2

    def show(line: str) -> None:
        if not args.json:
            print(line, flush=True)

    frames = Path(args.save_frames) if args.save_frames else None
    tested = [args.sensor] if args.sensor else list(config.sensors)
    if frames is not None and not any(config.sensors[n].kind == "gige" for n in tested):
        print(
            f"vsd sensor-test: --save-frames: no camera (kind gige) among {', '.join(tested)}: "
            "no frames will be saved",
            file=sys.stderr,
        )
    result = asyncio.run(run_sensor_test(config, args.sensor, args.duration, show, frames))
    if args.json:
        print(json.dumps(result))
    else:
        print(result["summary"])
        for problem in result["problems"]:
            print(f"  {problem}")
        for warning in result["warnings"]:
            print(f"  warning: {warning}")
        for path in result["frames"]:
            print(f"  saved {path}")
    return 0 if result["ready"] else 1
