"""``vsd plot TRACE.csv FIGURE [--dof D] [--out FILE]``: one figure of the report."""

from __future__ import annotations

import sys
from pathlib import Path

from vsd.cli.analysis import UsageError
from vsd.cli.report import REPORT_EXTRA, matplotlib_missing, stage_printer

FIGURES = ("step", "nominal", "jacobian", "residuals", "hysteresis")
SUFFIXES = (".png", ".pdf", ".svg")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "plot",
        help="one figure of a trace",
        description="One figure of `vsd report`. Needs matplotlib (pip install 'vsd[report]').",
    )
    p.add_argument("trace", type=Path, help="trace CSV (docs/trace-csv.md)")
    p.add_argument("figure", choices=FIGURES)
    p.add_argument("--dof", help="step: which DOF step (default the first)")
    p.add_argument("--out", type=Path, help="image file (.png, .pdf, .svg); default FIGURE.png")
    p.set_defaults(run=run_plot)


def run_plot(args) -> int:
    if args.out is not None and args.out.suffix.lower() not in SUFFIXES:
        raise UsageError(f"--out {args.out}: the file name ends in one of {', '.join(SUFFIXES)}")
    if matplotlib_missing():
        print(f"vsd plot: {REPORT_EXTRA}", file=sys.stderr)
        return 1
    from vsd.report.build import build
    from vsd.trace_csv import read_trace

    trace = read_trace(args.trace)
    if args.figure == "step":
        dof = args.dof or (trace.trained_dofs[0] if trace.trained_dofs else None)
        if dof not in trace.trained_dofs:
            raise UsageError(f"--dof must be one of {', '.join(trace.trained_dofs)}")
        wanted = f"step-{dof}"
    else:
        wanted = args.figure
    images = dict(build(trace, args.trace.name, progress=stage_printer("vsd plot")).images)
    if wanted not in images:
        raise UsageError(f"this trace has no {args.figure} figure (see vsd report)")
    out = args.out or Path(f"{wanted}.png")
    images[wanted].savefig(out, dpi=110)
    print(out)
    return 0
