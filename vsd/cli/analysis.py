"""``vsd identify`` and ``vsd compare`` (docs/cli-json.md)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

from vsd.cli.tables import fmt, table
from vsd.example_cell import bundled_example_path
from vsd.identification import Deactivation, IdentificationProblem, identify
from vsd.identification.configured import COMPENSATED, Configured, identify_configured
from vsd.identification.methods import DEFAULT_COD_DROP, METHODS
from vsd.identification.problem import IdentificationError
from vsd.identification.result import json_number, json_vector
from vsd.trace import Trace
from vsd.trace_csv import read_trace


class UsageError(ValueError):
    """The command line asks for something inconsistent."""


def add_trace_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("trace", nargs="?", help="trace CSV file (docs/trace-csv.md)")
    parser.add_argument(
        "--example", action="store_true", help="use the bundled example trace instead of a file"
    )
    parser.add_argument(
        "--disable-signal",
        action="append",
        default=[],
        metavar="S",
        help="deactivate signal S for all DOFs (repeatable)",
    )
    parser.add_argument(
        "--no-range-check",
        action="store_true",
        help="use every sample, not only those inside the linear range",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--cell",
        metavar="CELL.yaml",
        help="identify as the daemon of this cell does: its identification settings "
        "(method, λ choice, deactivations, hysteresis compensation, min_cod, max_condition) "
        "and the same attempts in the same order (docs/cli-json.md); no other method option",
    )


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "identify",
        help="identify the Jacobian from a trace",
        description="Identify J (Δr = Jᵀ Δs) from a trace CSV.",
    )
    add_trace_arguments(p)
    p.add_argument(
        "--method",
        choices=list(METHODS),
        help="solution method (default: lasso): feature J = F⁺ (4.3.2), weighted "
        "J = W (F W)⁺ (4.3.3), direct least squares (4.3.1), ridge (4.6.2.3), lasso (4.6.2.4)",
    )
    p.add_argument(
        "--lambda",
        dest="lam",
        metavar="L",
        help="λ for ridge/lasso: one value, or one per DOF separated by commas",
    )
    p.add_argument(
        "--cod-drop",
        type=float,
        metavar="P",
        help=f"ridge/lasso: λᵢ where CODᵢ = (1 − P)·CODᵢ(0) "
        f"(default {DEFAULT_COD_DROP} without --lambda)",
    )
    p.add_argument(
        "--weights",
        metavar="W",
        help="weighted: σ-like weights, 'w1,w2,…' or 'signal=w,…' (default: noise σ)",
    )
    p.add_argument(
        "--disable",
        action="append",
        default=[],
        metavar="S:DOF",
        help="deactivate signal S for one DOF (direct, ridge, lasso; repeatable)",
    )
    p.add_argument(
        "--disable-dof",
        action="append",
        default=[],
        metavar="DOF",
        help="zero DOF's column of J after identification (repeatable)",
    )
    p.add_argument(
        "--exclude-dof",
        action="append",
        default=[],
        metavar="DOF",
        help="re-identify without DOF's training data (thesis 4.61; repeatable)",
    )
    p.add_argument(
        "--compensate-hysteresis",
        action="store_true",
        help="subtract each direction's hysteresis from the trace before solving (6.3.2)",
    )
    p.set_defaults(run=run_identify)

    c = subparsers.add_parser(
        "compare",
        help="all methods side by side on one trace",
        description="Compare every solution method on one trace.",
    )
    add_trace_arguments(c)
    c.add_argument(
        "--cod-drop",
        type=float,
        default=DEFAULT_COD_DROP,
        metavar="P",
        help=f"COD drop share for ridge and lasso (default {DEFAULT_COD_DROP})",
    )
    c.set_defaults(run=run_compare)


# -- shared -------------------------------------------------------------------------------


def load(args) -> tuple[Trace, str]:
    """The trace to identify from; one without a nominal step is refused: its working
    point (s0, r0) and noise are unknown, and every figure would be a guess."""
    if args.example == bool(args.trace):
        raise UsageError("give a trace file or --example (one of them)")
    cod_drop = getattr(args, "cod_drop", None)
    if cod_drop is not None and not (math.isfinite(cod_drop) and 0.0 <= cod_drop < 1.0):
        raise UsageError(f"--cod-drop must be in [0, 1), got {cod_drop:g}")
    path = bundled_example_path() if args.example else args.trace
    trace = read_trace(path)
    if not trace.has_nominal:
        raise IdentificationError(
            f"{path}: the trace has no nominal step (standstill at the working point): "
            "s0, r0 and the noise are unknown; record one (rows with step 'nominal')"
        )
    return trace, str(path)


def parse_lambda(text: str | None, dofs: list[str]):
    if text is None:
        return None
    values = [_float(v, "--lambda") for v in text.split(",")]
    if len(values) not in (1, len(dofs)):
        raise UsageError(
            f"--lambda takes one value or {len(dofs)} (one per DOF), got {len(values)}"
        )
    if any(not math.isfinite(v) or v < 0 for v in values):
        raise UsageError("--lambda values must be finite and ≥ 0")
    return values[0] if len(values) == 1 else np.array(values)


def parse_weights(text: str | None, problem: IdentificationProblem):
    if text is None:
        return None
    items = [item.strip() for item in text.split(",")]
    if all("=" in item for item in items):
        weights = problem.noise.copy()
        for item in items:
            name, _, value = item.partition("=")
            weights[problem.signal_index(name.strip())] = _float(value, "--weights")
        return weights
    if any("=" in item for item in items):
        raise UsageError("--weights: either all 'signal=w' or a plain list, not mixed")
    values = [_float(v, "--weights") for v in items]
    if len(values) != problem.n:
        raise UsageError(
            f"--weights: {len(values)} values for {problem.n} signals "
            f"({', '.join(problem.signals)}), or give 'signal=w,…'"
        )
    return np.array(values)


def _float(text: str, option: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"{option}: {text!r} is not a number") from None
    if not math.isfinite(value) and option != "--weights":  # inf weight: signal suppressed
        raise UsageError(f"{option}: {text!r} is not a finite number")
    if math.isnan(value):
        raise UsageError(f"{option}: {text!r} is not a number")
    return value


def parse_pairs(items: list[str]) -> list[tuple[str, str]]:
    pairs = []
    for item in items:
        signal, sep, dof = item.rpartition(":")
        if not sep or not signal or not dof:
            raise UsageError(f"--disable {item!r}: expected SIGNAL:DOF")
        pairs.append((signal, dof))
    return pairs


def nominal_json(trace: Trace) -> list[dict]:
    return [
        {
            "signal": st.name,
            "count": st.count,
            "missing": st.missing,
            "mean": json_number(st.mean),
            "sigma": json_number(st.sigma),
            "min": json_number(st.minimum),
            "max": json_number(st.maximum),
        }
        for st in (trace.nominal_statistics() if trace.has_nominal else [])
    ]


def nominal_section(trace: Trace) -> str:
    if not trace.has_nominal:
        return (
            "Nominal statistics: the trace has no nominal step; values are taken as "
            "deviations (s0 = 0) and no noise σ is known."
        )
    stats = trace.nominal_statistics()
    sigmas = np.array([s.sigma for s in stats if math.isfinite(s.sigma)])
    typical = float(np.median(sigmas)) if len(sigmas) else math.nan
    rows = []
    for st in stats:
        notes = []
        if st.missing:
            notes.append(f"{st.missing} missing")
        if st.count < 2:
            notes.append("no σ")
        elif math.isfinite(typical) and typical > 0 and st.sigma > 5 * typical:
            notes.append(f"noisy ({st.sigma / typical:.0f}× the median σ)")
        rows.append(
            [st.name, st.count, st.mean, st.sigma, st.peak_to_peak, ", ".join(notes) or "ok"]
        )
    return "Nominal statistics (working point and sensor quality)\n" + table(
        ["signal", "samples", "mean s0", "σ", "peak-peak", "note"], rows
    )


def range_section(problem: IdentificationProblem, result) -> str:
    rows = []
    for dof in problem.dofs:
        lo_t, hi_t = problem.trained_range(dof)
        lo, hi = result.linear_range[dof]
        limits = []
        for rng in problem.signal_ranges[dof] if problem.range_check else []:
            if rng.signal in result.disabled_signals or not rng.carries:
                continue
            if rng.low_reason != "end of trace" and rng.low >= lo:
                limits.append(f"{rng.signal} ({rng.low_reason} below {rng.low:.3f})")
            if rng.high_reason != "end of trace" and rng.high <= hi:
                limits.append(f"{rng.signal} ({rng.high_reason} above {rng.high:.3f})")
        rows.append(
            [dof, f"{lo_t:.3f} … {hi_t:.3f}", f"{lo:.3f} … {hi:.3f}", "; ".join(limits) or "—"]
        )
    note = "" if problem.range_check else "\n(--no-range-check: every sample is used)"
    return (
        "Linear range per DOF (4.2)\n"
        + table(["DOF", "trained", "linear", "limited by"], rows)
        + note
    )


# -- identify -----------------------------------------------------------------------------


# the options --cell takes from the cell file, with their "not given" values
_CELL_OPTIONS = {
    "method": None,
    "lam": None,
    "cod_drop": None,
    "weights": None,
    "disable": [],
    "disable_dof": [],
    "disable_signal": [],
    "exclude_dof": [],
    "compensate_hysteresis": False,
    "no_range_check": False,
}


def configured(args) -> tuple[Trace, str, Configured, Any]:
    """``--cell``: the trace identified as that cell's daemon does, and its settings."""
    given = [
        "--" + k.replace("_", "-").replace("lam", "lambda")
        for k, v in _CELL_OPTIONS.items()
        if getattr(args, k, v) != v
    ]
    if given:
        raise UsageError(f"--cell takes the settings from the cell file: drop {', '.join(given)}")
    from vsd.config import ConfigError, load_config

    try:
        config = load_config(args.cell)
    except ConfigError as exc:
        raise IdentificationError("; ".join(exc.problems)) from None
    trace, source = load(args)
    stop_and_go = config.robot.link == "3964r"  # as the 3964R training identifies
    return (
        trace,
        source,
        identify_configured(trace, config.identification, stop_and_go=stop_and_go),
        config.identification,
    )


def run_identify(args) -> int:
    if args.cell:
        return _identify_as_configured(args)
    args.method = args.method or "lasso"
    regularised = args.method in ("ridge", "lasso")
    if not regularised and (args.lam is not None or args.cod_drop is not None):
        raise UsageError("--lambda and --cod-drop go with --method ridge or lasso")
    if args.lam is not None and args.cod_drop is not None:
        raise UsageError("give --lambda or --cod-drop, not both")
    if args.weights is not None and args.method != "weighted":
        raise UsageError("--weights goes with --method weighted")
    trace, source = load(args)
    notes = []
    if args.compensate_hysteresis:
        from vsd.hysteresis import compensate  # scipy: imported when asked for

        trace, hysteresis = compensate(trace)
        notes = hysteresis.notes
        for note in notes:
            print(f"vsd identify: hysteresis: {note}", file=sys.stderr)
    problem = IdentificationProblem.from_trace(
        trace, range_check=not args.no_range_check, exclude_dofs=args.exclude_dof
    )
    # what the output needs of the trace itself; the samples are the problem's now, and a
    # big trace's memory goes back before the numerics start
    nominal = nominal_json(trace) if args.json else nominal_section(trace)
    del trace
    deactivation = Deactivation.of(
        signals=args.disable_signal, pairs=parse_pairs(args.disable), dofs=args.disable_dof
    )
    result = identify(
        problem,
        args.method,
        lam=parse_lambda(args.lam, problem.dofs),
        cod_drop=args.cod_drop,
        weights=parse_weights(args.weights, problem),
        deactivation=deactivation,
    )
    if args.json:
        out = result.to_json()
        out["trace"] = source
        out["cod_drop"] = (
            args.cod_drop
            if args.cod_drop is not None
            else (
                DEFAULT_COD_DROP if args.method in ("ridge", "lasso") and args.lam is None else None
            )
        )
        out["nominal"] = nominal
        out["hysteresis_compensated"] = bool(args.compensate_hysteresis)
        print(json.dumps(out))
        return 0
    print(_identify_text(nominal, source, problem, result, args))
    return 0


def _identify_as_configured(args) -> int:
    trace, source, found, settings = configured(args)
    args.method = settings.method
    args.cod_drop = settings.cod_drop if settings.method in ("ridge", "lasso") else None
    args.compensate_hysteresis = found.attempt == COMPENSATED
    result = found.result
    if args.json:
        out = result.to_json()
        out.update(
            trace=source,
            cod_drop=args.cod_drop,
            nominal=nominal_json(trace),
            hysteresis_compensated=args.compensate_hysteresis,
            cell=str(args.cell),
            identified=found.attempt,
            passed=found.passed,
            notes=found.notes,
        )
        print(json.dumps(out))
        return 0
    text = _identify_text(nominal_section(trace), source, found.problem, result, args)
    verdict = "passes" if found.passed else "is refused (below min_cod or above max_condition)"
    lines = [f"cell {args.cell}: identified {found.attempt}; the model {verdict}"]
    lines += [f"  not taken: {note}" for note in found.notes]
    print(text + "\n\n" + "\n".join(lines))
    return 0


def _identify_text(nominal: str, source, problem, result, args) -> str:
    if args.method in ("ridge", "lasso"):
        how = (
            f"λ = {args.lam}"
            if args.lam is not None
            else f"COD drop p = {args.cod_drop if args.cod_drop is not None else DEFAULT_COD_DROP}"
        )
        title = f"method {args.method} ({how})"
    else:
        title = f"method {args.method}"
    if args.compensate_hysteresis:
        title += ", hysteresis compensated (6.3.2)"
    training = len(problem.dR)
    lines = [
        f"vsd identify — {source}",
        f"{title}; {result.samples} of {training} training samples used "
        f"({len(problem.dofs)} DOFs × {len(problem.signals)} signals)",
        "",
        nominal,
        "",
        range_section(problem, result),
        "",
        "Jacobian J (Δr = Jᵀ Δs): how much each signal contributes to each DOF",
        table(["signal", *result.dofs], [[s, *result.J[j]] for j, s in enumerate(result.signals)]),
        "",
        "Quality per DOF (4.4)",
    ]
    noise = result.reconstruction_noise()
    rows = []
    for i, dof in enumerate(result.dofs):
        rows.append(
            [
                dof,
                result.samples_per_dof[i],
                result.rss[i],
                result.cod[i],
                None if result.lambdas is None else result.lambdas[i],
                int(result.nonzero[i]),
                noise[i],
            ]
        )
    lines.append(table(["DOF", "samples", "RSS", "COD", "λ", "non-zero", "σ reconstr."], rows))
    lines.append("")
    lines.append(f"COD total {fmt(result.cod_total)}   κ(J) {fmt(result.condition, 3)}")
    disabled = result.disabled_signals + [f"{s}:{d}" for s, d in result.disabled_pairs]
    if disabled or result.disabled_dofs:
        lines.append(
            "deactivated: " + ", ".join(disabled + [f"DOF {d}" for d in result.disabled_dofs])
        )
    return "\n".join(lines)


# -- compare ------------------------------------------------------------------------------


def run_compare(args) -> int:
    identified = None
    if args.cell:
        # every method on the problem the cell's daemon solved: the same range, the same
        # deactivation; its own method's column is the daemon's answer
        cod_drop, args.cod_drop = args.cod_drop, None  # compare's default is no choice
        trace, source, found, settings = configured(args)
        args.cod_drop = settings.cod_drop if cod_drop == DEFAULT_COD_DROP else cod_drop
        problem, identified = found.problem, found.attempt
        deactivation = Deactivation.of(
            signals=settings.disable_signals, pairs=settings.pairs(), dofs=settings.disable_dofs
        )
    else:
        trace, source = load(args)
        problem = IdentificationProblem.from_trace(trace, range_check=not args.no_range_check)
        deactivation = Deactivation.of(signals=args.disable_signal)
    p = args.cod_drop
    entries = []
    for method in METHODS:
        try:
            result = identify(
                problem,
                method,
                cod_drop=p if method in ("ridge", "lasso") else None,
                deactivation=deactivation,
            )
        except IdentificationError as exc:
            entries.append({"method": method, "error": str(exc)})
            continue
        entries.append(
            {
                "method": method,
                "cod": json_vector(result.cod),
                "cod_total": json_number(result.cod_total),
                "condition": None if math.isinf(result.condition) else result.condition,
                "nonzero": [int(v) for v in result.nonzero],
                "reconstruction_noise": json_vector(result.reconstruction_noise()),
                "form_sensitivity": json_vector(result.form_sensitivity()),
                "lambda": None if result.lambdas is None else [float(v) for v in result.lambdas],
                "jacobian": result.to_json()["jacobian"],
            }
        )
    if args.json:
        print(
            json.dumps(
                {
                    "trace": source,
                    "dofs": problem.dofs,
                    "signals": problem.signals,
                    "cod_drop": p,
                    "methods": entries,
                    **({"cell": str(args.cell), "identified": identified} if args.cell else {}),
                }
            )
        )
        return 0
    text = _compare_text(source, problem, entries, p)
    print(text + (f"\n\ncell {args.cell}: identified {identified}" if args.cell else ""))
    return 0


def _compare_text(source, problem, entries, p) -> str:
    dofs = problem.dofs
    ok = [e for e in entries if "error" not in e]
    lines = [f"vsd compare — {source}", f"ridge and lasso at COD drop p = {p}", ""]

    def block(title, key):
        rows = [[e["method"], *e[key]] for e in ok]
        return title + "\n" + table(["method", *dofs], rows)

    lines.append(block("COD per DOF", "cod"))
    lines.append("")
    lines.append(
        "Overall\n"
        + table(
            ["method", "COD total", "κ(J)", "non-zero weights"],
            [[e["method"], e["cod_total"], e["condition"], sum(e["nonzero"])] for e in ok],
        )
    )
    lines.append("")
    lines.append(
        block(
            "Estimated reconstruction noise σ per DOF (5.42, from the nominal σ)",
            "reconstruction_noise",
        )
    )
    lines.append("")
    lines.append(
        block(
            "Form-deviation sensitivity Σ|J| per DOF (largest correction per unit "
            "deviation of every signal)",
            "form_sensitivity",
        )
    )
    for e in entries:
        if "error" in e:
            lines.append(f"\n{e['method']}: not available — {e['error']}")
    return "\n".join(lines)
