"""The ``vsd`` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from vsd import __version__

# Each subcommand, the module that registers it and its line in ``vsd --help``. Only the
# module of the command that runs is imported: ``vsd --help`` must not wait for numpy,
# scipy or pydantic (tests/test_cli.py checks that these lines match the modules').
COMMANDS = {
    "identify": ("analysis", "identify the Jacobian from a trace"),
    "compare": ("analysis", "all methods side by side on one trace"),
    "hysteresis": ("hysteresis", "determine the hysteresis in trace data (thesis chapter 6)"),
    "check-config": ("config", "validate a cell configuration (YAML)"),
    "config-schema": ("config", "print the JSON Schema of a cell configuration"),
    "simulate": ("simulate", "run the built-in simulated cell"),
    "run": ("run", "run the cell daemon on a cell configuration"),
    "ctl": ("ctl", "talk to the running daemon"),
    "report": ("report", "pictures and diagnostics of a trace (and a model)"),
    "plot": ("plot", "one figure of a trace"),
    "export-robot-config": (
        "export",
        "write the robot controller's files for a cell (RSI config, context, KRL)",
    ),
    "link-test": ("linktest", "run only the robot link, answering zero corrections, and judge it"),
    "sensor-test": (
        "sensortest",
        "stream the sensors, show their values and evaluations, check them",
    ),
}

EXIT_OK = 0
EXIT_BAD_INPUT = 1  # the input (file, data, option values) cannot be used
EXIT_USAGE = 2  # argparse's own code for a malformed command line
EXIT_INTERRUPTED = 130  # 128 + SIGINT, the shells' convention


def terminal_columns() -> int:
    """The terminal's width as ``shutil.get_terminal_size`` tells it (``COLUMNS``, else the
    terminal on stdout, else 80), without importing shutil: argparse's own formatter does,
    and shutil brings bz2 and lzma, a tenth of ``vsd --help``'s time."""
    try:
        columns = int(os.environ["COLUMNS"])
    except (KeyError, ValueError):
        columns = 0
    if columns <= 0:
        try:
            columns = os.get_terminal_size(sys.__stdout__.fileno()).columns
        except (AttributeError, ValueError, OSError):
            columns = 0
    return columns or 80


class HelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, as wide as the terminal (argparse's own width less 2)."""

    def __init__(self, prog: str, indent_increment=2, max_help_position=24, width=None):
        width = terminal_columns() - 2 if width is None else width
        super().__init__(prog, indent_increment, max_help_position, width)


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a malformed command line is one line that says where the help is
    (the subcommands' parsers are of this class too), and help is formatted by
    ``HelpFormatter`` unless a parser asks for another."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: usage error: {message} (see {self.prog} --help)\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with ``command``, only that command's module is imported
    and the others are listed by name and help line (``""``: none is imported)."""
    parser = OneLineParser(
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
    wanted = COMMANDS[command][0] if command else None
    registered = set()
    for name, (module, help_line) in COMMANDS.items():
        if command is None or module == wanted:
            if module not in registered:
                importlib.import_module(f"vsd.cli.{module}").register(subparsers)
                registered.add(module)
        else:
            subparsers.add_parser(name, help=help_line, add_help=False)
    return parser


def _command_of(argv: list[str]) -> str:
    """The subcommand named on the command line ("" when there is none)."""
    for word in argv:
        if not word.startswith("-"):
            return word if word in COMMANDS else ""
    return ""


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_command_of(argv))
    args = parser.parse_args(argv)
    prog = f"vsd {args.command}"
    # imported here, not at the top: they bring numpy
    from vsd.cli.analysis import UsageError
    from vsd.identification.problem import IdentificationError
    from vsd.trace_csv import TraceFormatError

    try:
        code = args.run(args)
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return code
    except UsageError as exc:
        print(f"{prog}: usage error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (TraceFormatError, IdentificationError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:  # Ctrl-C in a command that does not handle it itself
        print(f"{prog}: stopped (Ctrl-C)", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. piped into head, which has read enough
        _silence_stdout()
        return EXIT_OK
    except (FileExistsError, NotADirectoryError) as exc:
        print(f"{prog}: error: {exc.filename}: is a file, a directory is needed", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"{prog}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that Python's final flush finds no broken pipe."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout is no file (captured in a test)
        pass


if __name__ == "__main__":
    sys.exit(main())
