"""The ``vsd`` subcommands, one module each."""

from __future__ import annotations

import argparse
import sys

TYPE_CHECKING = False  # typing's own, without importing typing (5 ms of every vsd command)
if TYPE_CHECKING:  # vsd.config brings pydantic: imported when a command loads a cell
    from vsd.config import CellConfig


def load_cell(path: str, prog: str) -> CellConfig | None:
    """The validated cell configuration, or None after printing every problem to stderr
    (the caller exits 1)."""
    from vsd.config import ConfigError, load_config

    try:
        return load_config(path)
    except ConfigError as exc:
        if len(exc.problems) == 1:  # one problem, one line (it names file and place)
            print(f"{prog}: {exc.problems[0]}", file=sys.stderr)
            return None
        print(f"{prog}: {path}: {len(exc.problems)} problem(s)", file=sys.stderr)
        for problem in exc.problems:
            print(f"  {problem}", file=sys.stderr)
        return None


def seconds_between(low: float, high: float):
    """An argparse type: a duration in seconds within [low, high]."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{value:g} s is outside {low:g} … {high:g} s")
        return value

    return parse
