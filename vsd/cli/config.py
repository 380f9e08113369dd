"""``vsd check-config FILE``: validate a cell configuration and say what it describes;
``vsd config-schema``: the JSON Schema of a cell file (for an editor)."""

from __future__ import annotations

import json

from vsd.config import ConfigError, json_schema, load_config


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "check-config",
        help="validate a cell configuration (YAML)",
        description="Load and validate a cell configuration completely.",
    )
    p.add_argument("file", help="cell configuration (YAML)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run_check)
    s = subparsers.add_parser(
        "config-schema",
        help="print the JSON Schema of a cell configuration",
        description="Print the JSON Schema of a cell file (shipped as etc/cell.schema.json); "
        "an editor with a YAML language server checks and completes a cell file with it.",
    )
    s.set_defaults(run=run_schema)


def schema_text() -> str:
    return json.dumps(json_schema(), indent=2, ensure_ascii=False) + "\n"


def run_schema(args) -> int:
    print(schema_text(), end="")
    return 0


def run_check(args) -> int:
    try:
        config = load_config(args.file)
    except ConfigError as exc:
        if args.json:
            print(json.dumps({"file": args.file, "valid": False, "problems": exc.problems}))
        elif len(exc.problems) == 1:  # the problem names the file itself: one line
            print(exc.problems[0])
        else:
            print(f"{args.file}: {len(exc.problems)} problem(s)")
            for problem in exc.problems:
                print(f"  {problem}")
        return 1
    summary = {
        "file": args.file,
        "valid": True,
        "cell": config.cell.name,
        "link": config.robot.link,
        "sensors": {n: s.kind for n, s in config.sensors.items()},
        "signals": list(config.signals),
        "control_signals": list(config.control_signal_names),
        "train": list(config.dofs.train),
        "control": list(config.dofs.controlled),
        "warnings": list(config.warnings),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"{args.file}: valid — cell {summary['cell']}, link {config.robot.link}, "
            f"{len(summary['sensors'])} sensors, {len(summary['signals'])} signals, "
            f"{len(summary['control_signals'])} control signals, "
            f"training {' '.join(summary['train'])}, control {' '.join(summary['control'])}"
        )
        for warning in config.warnings:
            print(f"  warning: {warning}")
    return 0
