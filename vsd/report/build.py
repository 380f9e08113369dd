"""``vsd report``: one trace (and optionally a stored model) as a self-contained HTML file
with embedded images, a folder of PNGs (with an HTML page that shows them), or a PDF; with
the diagnostics in words. HTML and PDF carry the same content (see vsd.report.document).

Without a model the trace is identified here (lasso, p = 0.05, as ``vsd identify``); with
one (a ``model-NNNNNN.json`` of the daemon's store) its J is shown and used.
"""

from __future__ import annotations

import base64
import html
import io
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vsd.hysteresis import determine
from vsd.hysteresis.determination import apply_compensation
from vsd.identification.configured import identify_configured
from vsd.identification.methods import identify
from vsd.identification.problem import IdentificationError, IdentificationProblem
from vsd.model_store import joint_play_of, recorded_ranges
from vsd.report import figures
from vsd.report.diagnostics import diagnose
from vsd.report.document import Item, Items, Report, Table, Text, block_html
from vsd.report.inputs import model_matches, read_control_run, read_model
from vsd.trace import Trace

FORMATS = ("html", "png", "pdf")
Progress = Callable[[str], None]


def _quiet(_text: str) -> None:
    pass


def build(
    trace: Trace,
    name: str,
    model_file: Path | None = None,
    controls: list | None = None,
    progress: Progress = _quiet,
    settings: Any = None,
) -> Report:
    """The report's content. Model and control files are read (and checked) first, so a
    bad one is refused before any work is done."""
    model = read_model(Path(model_file)) if model_file is not None else None
    runs = [(Path(path), read_control_run(Path(path))) for path in controls or []]
    report = Report(f"vsd report — {name}")
    report.facts = [
        ("trace", name),
        ("date", time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())),
        ("samples", f"{len(trace)} in {len(trace.steps)} steps; DOFs {', '.join(trace.dofs)}"),
        ("signals", ", ".join(trace.signals)),
        (
            "model",
            f"{model_file} (version {model.version}, {model.quality.get('method', '?')})"
            if model is not None
            else "none given: identified from the trace as the cell's daemon does"
            if settings is not None
            else "none given: identified from the trace (lasso, COD drop 5 %)",
        ),
    ]
    report.facts += [
        (key, value) for key, value in trace.metadata.items() if key in ("cell", "position")
    ]

    progress("diagnostics")
    report.add("Trace diagnostics", [_findings(diagnose(trace))])
    flagged, table = _nominal(trace)
    if trace.has_nominal:
        report.add(
            "Nominal samples", [table], [("nominal", figures.nominal_figure(trace, flagged))]
        )
    else:
        report.add("Nominal samples", [Text("No nominal step in this trace.")])

    progress("identification")
    result, problem, notes = _identification(trace, model, model_file, settings)
    progress("hysteresis")
    hysteresis = None
    try:
        hysteresis = determine([trace])
    except IdentificationError as exc:
        notes.append(f"no hysteresis analysis: {exc}")

    progress("figures of the DOF steps")
    for dof in trace.trained_dofs:
        lines = _hysteresis_lines(hysteresis, dof) if hysteresis else None
        span = _span(result, problem, dof)
        report.add(
            f"DOF step {dof}", [], [(f"step-{dof}", figures.step_figure(trace, dof, span, lines))]
        )
    if result is not None:
        blocks = [Text(_quality(result)), _jacobian_table(result), *(Text(n) for n in notes)]
        images = [("jacobian", figures.jacobian_figure(result))]
        if result.method == "lasso" and problem is not None:
            progress("COD and sparsity against λ")
            chosen = (
                dict(zip(result.dofs, result.lambdas, strict=True))
                if result.lambdas is not None
                else {}
            )
            images.append(("lambda", figures.lambda_figure(_lambda_curves(problem), chosen)))
        report.add("Identification", blocks, images)
        residuals = _residuals(trace, result, hysteresis)
        if residuals is not None:
            report.add(
                "Residuals",
                [
                    Text(
                        "ΔR − ΔS J per DOF over the trace, as recorded and with the hysteresis "
                        "compensated (only constant-speed samples are kept then)."
                    )
                ],
                [("residuals", figures.residual_figure(result.dofs, *residuals))],
            )
    else:
        report.add("Identification", [Text(n) for n in notes])
    if hysteresis is not None and hysteresis.entries:
        units = {s: figures.signal_unit(trace, s) for s in trace.signals}
        report.add(
            "Hysteresis",
            [Text(_delay_text(hysteresis)), _hysteresis_table(hysteresis)],
            [("hysteresis", figures.hysteresis_figure(hysteresis, units))],
        )
    for k, (path, run) in enumerate(runs, 1):
        outcome = "converged" if run.get("converged") else str(run.get("reason", "not converged"))
        at = f" at position {run['position']}" if isinstance(run.get("position"), str) else ""
        report.add(
            f"Control run {path.name}",
            [Text(f"{len(run['steps'])} steps{at}; {outcome}.")],
            [(f"control-{k}", figures.control_figure(run))],
        )
    return report


def _findings(findings) -> Text | Items:
    if not findings:
        return Text(
            "No irregularity found: no holes, steps, outliers, saturation, periodic "
            "disturbance or hysteresis beyond the noise."
        )
    return Items(
        f"{len(findings)} finding(s):",
        tuple(Item(f.kind, f"in {f.signal} (step {f.dof}): {f.text}.", f.advice) for f in findings),
    )


def _nominal(trace: Trace):
    if not trace.has_nominal:
        return set(), None
    stats = trace.nominal_statistics()
    sigmas = np.array([s.sigma for s in stats], float)
    typical = float(np.nanmedian(sigmas)) if np.any(np.isfinite(sigmas)) else np.nan
    flagged, rows = set(), []
    for s in stats:
        notes = []
        if s.missing > 0.05 * max(1, s.count + s.missing):
            notes.append(f"{s.missing} values missing")
        if np.isfinite(typical) and typical > 0 and s.sigma > 5 * typical:
            notes.append(f"σ {s.sigma / typical:.0f}× the others'")
        if notes:
            flagged.add(s.name)
        unit = figures.signal_unit(trace, s.name)
        rows.append(
            (s.name, unit or "—", str(s.count), f"{s.mean:.4f}", f"{s.sigma:.3g}", "; ".join(notes))
        )
    return flagged, Table(("signal", "unit", "samples", "mean", "σ", "check"), tuple(rows))


def _quality(result) -> str:
    cods = ", ".join(f"{d} {c:.4f}" for d, c in zip(result.dofs, result.cod, strict=True))
    return (
        f"{result.method}: COD {cods}; COD total {result.cod_total:.4f}; "
        f"κ(J) {result.condition:.3g}."
    )


def _jacobian_table(result) -> Table:
    rows = tuple(
        (signal, *(f"{v:.4g}" for v in result.J[j])) for j, signal in enumerate(result.signals)
    )
    return Table(("J", *result.dofs), rows)


def _span(result, problem, dof: str):
    """The range of a DOF the identification used: the stored model's (as recorded with
    it), else the problem's."""
    stored = getattr(result, "linear_range", None)
    if stored and dof in stored:
        return tuple(stored[dof])
    return problem.linear_ranges(np.ones(problem.n, bool)).get(dof) if problem else None


def _identification(trace: Trace, model, model_file, settings=None):
    """(result, problem, notes): the stored model's J when one is given and fits the
    trace's DOFs and signals, else the trace identified here: as a cell's daemon does
    when its ``settings`` are given (``vsd report --cell``), else with lasso."""
    try:
        if settings is not None and model is None:
            found = identify_configured(trace, settings)
            verdict = "passes" if found.passed else "is refused"
            notes = [f"identified {found.attempt} (as the cell's daemon does); it {verdict}"]
            notes += [f"not taken: {note}" for note in found.notes]
            return found.result, found.problem, notes
        problem = IdentificationProblem.from_trace(trace)
    except IdentificationError as exc:
        problem, notes = None, [f"cannot identify the trace: {exc}"]
    else:
        notes = []
    if model is not None:
        if model_matches(model, trace.dofs, trace.signals):
            method = model.quality.get("method", "?")
            how = model.quality.get("identified")
            notes.append(
                f"J of model version {model.version} ({method}"
                + (f", identified {how}" if how else "")
                + "); COD, κ and the linear ranges as stored with it"
            )
            notes.append(_joint_play_note(model))
            return _ModelView.of(model), problem, notes
        notes.append(
            f"the model {model_file} (DOFs {', '.join(model.dofs)}; signals "
            f"{', '.join(model.signals)}) does not fit this trace's DOFs and signals: the "
            "trace is identified anew"
        )
    if problem is None:
        return None, None, notes
    try:
        return identify(problem, "lasso"), problem, notes
    except IdentificationError as exc:
        return None, problem, [*notes, f"cannot identify the trace: {exc}"]


def _joint_play_note(model) -> str:
    """The play per joint the model's training determined (RSI), or why there is none."""
    play = joint_play_of(model)
    if play is None:
        why = getattr(model, "joint_play_problem", "")
        return "no joint play model" + (f" ({why})" if why else " (none determined)")
    joints = ", ".join(f"{j} ±{h:.2g}°" for j, h in zip(play.joints, play.half_width, strict=True))
    return f"joint play {joints} ({', '.join(play.dofs)})"


@dataclass(frozen=True)
class _ModelView:
    """A stored model in the place of an identification result: its J and the quality
    figures it was stored with."""

    method: str
    dofs: list
    signals: list
    J: np.ndarray
    cod: np.ndarray
    cod_total: float
    condition: float
    lambdas: None = None
    linear_range: dict | None = None  # per DOF, as stored (None: an older model)

    @classmethod
    def of(cls, model) -> _ModelView:
        q = model.quality
        cod = np.asarray(q.get("cod", [np.nan] * len(model.dofs)), float)
        return cls(
            f"model v{model.version}",
            list(model.dofs),
            list(model.signals),
            np.asarray(model.J, float),
            cod,
            float(q.get("cod_total", np.nan)),
            float(q.get("condition", np.nan)),
            linear_range=recorded_ranges(q, model.dofs) or None,
        )


def _lambda_curves(problem) -> dict:
    curves = {}
    base = identify(problem, "lasso")
    for i, dof in enumerate(problem.dofs):
        top = float(np.nanmax(base.lambdas)) if base.lambdas is not None else 1.0
        lams = np.logspace(np.log10(top * 1e-3 + 1e-12), np.log10(top * 30 + 1e-9), 12)
        cods, nonzero = [], []
        for lam in lams:
            r = identify(problem, "lasso", lam=lam)
            cods.append(float(r.cod[i]))
            nonzero.append(int(r.nonzero[i]))
        curves[dof] = (lams, np.array(cods), np.array(nonzero))
    return curves


def _residuals(trace: Trace, result, hysteresis):
    """(t, ΔR − ΔS J) per DOF, as recorded and after hysteresis compensation."""
    raw = _residual(trace, result)
    if raw is None:
        return None
    compensated = None
    if hysteresis is not None and hysteresis.entries:
        compensated = _residual(apply_compensation(trace, hysteresis), result)
    return raw, compensated


def _residual(trace: Trace, result):
    columns = [trace.dofs.index(d) for d in result.dofs]
    rows = trace.training_rows()
    dR, dS = trace.deviations(rows)
    signals = [trace.signals.index(s) for s in result.signals]
    ok = np.all(np.isfinite(dS[:, signals]), axis=1)
    if not ok.any():
        return None
    return trace.t[rows][ok], dR[ok][:, columns] - dS[ok][:, signals] @ result.J


def _hysteresis_lines(result, dof) -> dict | None:
    entries = [e for e in result.entries if e.dof == dof]
    if not entries:
        return None
    e = entries[0]
    return {s: (e.slope[j], e.h_f[j], e.h_b[j]) for j, s in enumerate(result.signals)}


def _delay_text(hysteresis) -> str:
    delay = hysteresis.sample_delay
    if delay is not None:
        return (
            f"Sample delay Δt = {delay * 1e3:.1f} ms (negative: the sensor data is older than "
            "the robot position)."
        )
    return (
        "One speed per DOF: the speed model (and the sample delay) needs a second speed or "
        "the dual-speed trace."
    )


def _hysteresis_table(hysteresis) -> Table:
    rows = []
    for e in hysteresis.entries:
        rows.append((e.dof, f"{e.speed:.3g}", *(f"{v:.3g}" for v in e.h_s)))
    return Table(("DOF", "speed", *hysteresis.signals), tuple(rows))


# -- writing --------------------------------------------------------------------------------


def write(report: Report, out: Path, fmt: str, progress: Progress = _quiet) -> list[Path]:
    """The report's files; each written whole (temp file, rename) with the umask's mode."""
    if fmt not in FORMATS:
        raise ValueError(f"format is one of {', '.join(FORMATS)}, not {fmt!r}")
    out.mkdir(parents=True, exist_ok=True)
    progress(f"writing {fmt}")
    if fmt == "png":
        paths = []
        for name, fig in report.images:
            path = out / f"{name}.png"
            _write(path, lambda handle, fig=fig: fig.savefig(handle, format="png", dpi=110))
            paths.append(path)
        text = out / "report.html"
        _write(text, lambda handle: handle.write(_html(report, inline=False).encode()))
        return [*paths, text]
    if fmt == "pdf":
        from vsd.report.pdf import write_pdf

        path = out / "report.pdf"
        _write(path, lambda handle: write_pdf(report, handle))
        return [path]
    path = out / "report.html"
    _write(path, lambda handle: handle.write(_html(report, inline=True).encode()))
    return [path]


def _write(path: Path, fill: Callable) -> None:
    """Write through ``fill(handle)`` into a temp file beside ``path``, then rename: a
    reader never sees half a file. The file gets the mode any new file would (0666 less
    the umask), not mkstemp's 0600: a report is for others to read."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as handle:
            fill(handle)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _png(fig) -> str:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    return base64.b64encode(buffer.getvalue()).decode()


def _html(report: Report, inline: bool) -> str:
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(report.title)}</title>",
        "<style>body{font-family:sans-serif;max-width:1200px;margin:auto}"
        "img{max-width:100%}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:2px 6px;font-size:90%}</style>",
        "</head><body>",
        f"<h1>{html.escape(report.title)}</h1>",
        "<table>"
        + "".join(
            f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in report.facts
        )
        + "</table>",
    ]
    for section in report.sections:
        parts.append(f"<h2>{html.escape(section.heading)}</h2>")
        parts.extend(block_html(block) for block in section.blocks)
        for name, fig in section.images:
            source = f"data:image/png;base64,{_png(fig)}" if inline else f"{name}.png"
            parts.append(f'<p><img alt="{html.escape(name)}" src="{source}"></p>')
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
