"""The ``vsd`` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import sys

from vsd import __version__
from vsd.cli import (
    analysis,
    config,
    ctl,
    export,
    hysteresis,
    linktest,
    plot,
    report,
    run,
    sensortest,
    simulate,
)
from vsd.identification.problem import IdentificationError
from vsd.trace_csv import TraceFormatError

EXIT_OK = 0
EXIT_BAD_INPUT = 1  # the input (file, data, option values) cannot be used
EXIT_USAGE = 2  # argparse's own code for a malformed command line


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vsd",
        description="vsd — visual-servoing daemon and its analysis tools. The method is the "
        "learning approach of Philipp Roebroek, Multi-Sensor Controlled Assembly and "
        'Application with Manipulators, doctoral thesis, Universitatea "Politehnica" din '
        "Timișoara, 2009; section and equation numbers in the help texts are the thesis'.",
        epilog="Documents: README.md, docs/cli-json.md (the --json output of every command), "
        "docs/trace-csv.md (the trace format), docs/architecture.md, docs/protocols/.",
    )
    parser.add_argument("--version", action="version", version=f"vsd {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    analysis.register(subparsers)
    hysteresis.register(subparsers)
    config.register(subparsers)
    simulate.register(subparsers)
    run.register(subparsers)
    ctl.register(subparsers)
    report.register(subparsers)
    plot.register(subparsers)
    export.register(subparsers)
    linktest.register(subparsers)
    sensortest.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    prog = f"vsd {args.command}"
    try:
        return args.run(args)
    except analysis.UsageError as exc:
        print(f"{prog}: usage error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (TraceFormatError, IdentificationError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"{prog}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:  # e.g. piped into head
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
