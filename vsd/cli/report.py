"""``vsd report TRACE.csv [--model MODEL] [--control RUN]… [--out DIR] [--format html|png|pdf]``."""

from __future__ import annotations

import sys
from pathlib import Path

REPORT_EXTRA = "matplotlib is not installed: install the report extra, pip install 'vsd[report]'"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "report",
        help="pictures and diagnostics of a trace (and a model)",
        description="A report of a training trace: its irregularities in words, the nominal "
        "statistics, each DOF step, the identification, residuals and hysteresis, and "
        "recorded control runs. Needs matplotlib (pip install 'vsd[report]').",
    )
    p.add_argument("trace", type=Path, help="trace CSV (docs/trace-csv.md)")
    p.add_argument(
        "--model",
        type=Path,
        help="show this stored model's J instead of identifying the trace "
        "(models/model-NNNNNN.json in the daemon's storage directory)",
    )
    p.add_argument(
        "--out", type=Path, default=Path("report"), help="output folder (default report/)"
    )
    p.add_argument(
        "--format",
        choices=("html", "png", "pdf"),
        default="html",
        help="html: one self-contained file with the images inside (default); png: one "
        "image per figure and a report.html that shows them; pdf: one file with a title "
        "page, the same text and tables as the HTML, and the figures",
    )
    p.add_argument(
        "--control",
        type=Path,
        action="append",
        default=[],
        help="a recorded correction job (controls/control-*.json in the storage directory); "
        "repeatable",
    )
    p.add_argument(
        "--cell",
        metavar="CELL.yaml",
        help="without --model: identify the trace as the daemon of this cell does (its "
        "identification settings and attempts, as vsd identify --cell)",
    )
    p.set_defaults(run=run_report)


def stage_printer(prog: str):
    """A line per stage on a terminal (stderr), nothing when stderr is not one."""
    if not sys.stderr.isatty():
        return lambda _text: None
    return lambda text: print(f"{prog}: {text} …", file=sys.stderr, flush=True)


def matplotlib_missing() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return True
    return False


def run_report(args) -> int:
    if matplotlib_missing():
        print(f"vsd report: {REPORT_EXTRA}", file=sys.stderr)
        return 1
    from vsd.report.build import build, write
    from vsd.report.inputs import ReportInputError
    from vsd.trace_csv import read_trace

    if args.out.exists() and not args.out.is_dir():
        print(f"vsd report: error: --out {args.out} is a file, not a folder", file=sys.stderr)
        return 1
    settings = None
    if args.cell:
        from vsd.cli import load_cell

        config = load_cell(args.cell, "vsd report")
        if config is None:
            return 1
        settings = config.identification
    progress = stage_printer("vsd report")
    progress(f"reading {args.trace}")
    trace = read_trace(args.trace)
    args.out.mkdir(parents=True, exist_ok=True)  # a folder that cannot be made: say so now
    try:
        report = build(trace, args.trace.name, args.model, args.control, progress, settings)
    except ReportInputError as exc:
        print(f"vsd report: error: {exc}", file=sys.stderr)
        return 1
    for path in write(report, args.out, args.format, progress):
        print(path)
    return 0
