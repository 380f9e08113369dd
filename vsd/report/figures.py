"""The report's figures (matplotlib, headless). Each function returns a Figure; the
caller saves it. They follow the thesis' diagrams: signals against the robot position per
DOF step (Fig. 4.1/6.11), nominal statistics, the Jacobian as a heat map with the COD per
DOF, COD and sparsity against λ (Figs. 4.7–4.9), residuals with and without hysteresis
compensation (6.14–6.15), hysteresis against speed (6.4–6.5)."""

from __future__ import annotations

import numpy as np

# Figure objects, not pyplot: no display, no global registry of open figures (a report of
# many figures leaks nothing), nothing that needs a network
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator, ScalarFormatter

from vsd.trace import Trace

FORWARD, BACKWARD, RANGE = "#1f77b4", "#d62728", "#2ca02c"
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2")


def dof_unit(dof: str) -> str:
    """mm for the translations, degrees for the rotations (KUKA's names); '' otherwise."""
    return "mm" if dof in ("X", "Y", "Z") else "°" if dof in ("A", "B", "C") else ""


def signal_unit(trace: Trace, signal: str) -> str:
    """A signal's unit from the trace's metadata (``unit.<signal>=mm``), '' if not given."""
    return trace.metadata.get(f"unit.{signal}", "")


def labelled(text: str, unit: str) -> str:
    return f"{text} ({unit})" if unit else text


def _plain(ax, nbins: int = 5, integer_y: bool = False) -> None:
    """Tick labels as plain numbers (no "+6.5e1" offset), few enough not to overlap."""
    for axis in (ax.xaxis, ax.yaxis):
        formatter = ScalarFormatter(useOffset=False)
        formatter.set_scientific(False)
        axis.set_major_formatter(formatter)
    ax.xaxis.set_major_locator(MaxNLocator(nbins))
    ax.yaxis.set_major_locator(MaxNLocator(nbins, integer=integer_y))


def _grid(count: int, width: float = 3.2, height: float = 2.4):
    columns = min(4, max(1, count))
    rows = int(np.ceil(count / columns))
    fig = Figure(figsize=(width * columns, height * rows))
    axes = fig.subplots(rows, columns, squeeze=False)
    for ax in axes.flat[count:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:count])


def step_figure(trace: Trace, dof: str, linear_range=None, hysteresis=None):
    """Every signal against the position of one DOF step: forward and backward samples in
    their colours, the linear range shaded, the hysteresis lines where known."""
    column = trace.dofs.index(dof)
    rows = trace.rows_of_dof(dof)
    x = trace.r[rows, column] - trace.r0[column]
    t = trace.t[rows]
    v = np.gradient(x, t) if len(t) > 2 else np.zeros(len(x))
    fig, axes = _grid(len(trace.signals))
    for j, (ax, signal) in enumerate(zip(axes, trace.signals, strict=True)):
        y = trace.s[rows, j]
        ms = 1.5 if len(x) > 200 else 4  # stop-and-go traces have a few samples only
        ax.plot(x[v > 0], y[v > 0], ".", ms=ms, color=FORWARD, label="forward")
        ax.plot(x[v < 0], y[v < 0], ".", ms=ms, color=BACKWARD, label="backward")
        if linear_range is not None:
            ax.axvspan(*linear_range, color=RANGE, alpha=0.08, label="linear range")
        if hysteresis is not None and signal in hysteresis:
            slope, h_f, h_b = hysteresis[signal]
            line = np.linspace(x.min(), x.max(), 2)
            base = trace.s0[j]
            ax.plot(line, base + slope * line + h_f, "-", color=FORWARD, lw=0.8)
            ax.plot(line, base + slope * line + h_b, "-", color=BACKWARD, lw=0.8)
        ax.set_title(signal, fontsize=9)
        ax.set_xlabel(labelled(f"Δ{dof}", dof_unit(dof)), fontsize=8)
        ax.set_ylabel(labelled("value", signal_unit(trace, signal) or "signal units"), fontsize=8)
        ax.tick_params(labelsize=7)
        _plain(ax)
    axes[0].legend(fontsize=6, markerscale=4)
    fig.suptitle(f"DOF step {dof}: signals against the robot position", fontsize=10)
    fig.tight_layout()
    return fig


def nominal_figure(trace: Trace, flagged: set):
    """A histogram of each signal's standstill values; flagged sensors in red."""
    values = trace.s[trace.nominal_rows()]
    fig, axes = _grid(len(trace.signals), 2.8, 2.0)
    for j, (ax, signal) in enumerate(zip(axes, trace.signals, strict=True)):
        column = values[:, j][np.isfinite(values[:, j])]
        if len(column):
            ax.hist(
                column - np.mean(column), bins=30, color="#d62728" if signal in flagged else "#555"
            )
        ax.set_title(signal + (" (check)" if signal in flagged else ""), fontsize=9)
        unit = signal_unit(trace, signal) or "signal units"
        ax.set_xlabel(labelled("deviation", unit), fontsize=8)
        ax.set_ylabel("samples", fontsize=8)
        ax.tick_params(labelsize=7)
        _plain(ax, nbins=4, integer_y=True)
    fig.suptitle("Nominal samples: deviation from the mean", fontsize=10)
    fig.tight_layout()
    return fig


def jacobian_figure(result):
    """J as a heat map (signals × DOFs) beside the COD per DOF."""
    fig = Figure(figsize=(4 + 0.9 * len(result.dofs), 1.2 + 0.35 * len(result.signals)))
    left, right = fig.subplots(1, 2, gridspec_kw={"width_ratios": [3, 2]})
    J = result.J
    limit = float(np.max(np.abs(J))) or 1.0
    image = left.imshow(J, cmap="coolwarm", vmin=-limit, vmax=limit, aspect="auto")
    left.set_xticks(range(len(result.dofs)), result.dofs)
    left.set_yticks(range(len(result.signals)), result.signals, fontsize=7)
    for (i, k), value in np.ndenumerate(J):
        if value:
            left.text(k, i, f"{value:.2g}", ha="center", va="center", fontsize=6)
    bar = fig.colorbar(image, ax=left, shrink=0.8)
    bar.set_label("Jᵢⱼ (DOF unit per signal unit)", fontsize=7)
    left.set_xlabel("DOF", fontsize=8)
    left.set_title(f"J ({result.method}), κ = {result.condition:.3g}", fontsize=9)
    right.bar(result.dofs, result.cod, color="#1f77b4")
    right.set_ylim(min(0.9, float(np.nanmin(result.cod)) - 0.01), 1.0)
    right.set_ylabel("COD", fontsize=8)
    right.set_xlabel("DOF", fontsize=8)
    right.set_title("COD per DOF", fontsize=9)
    fig.tight_layout()
    return fig


def lambda_figure(curves: dict, chosen: dict):
    """Per DOF: COD and the number of non-zero weights against λ (log scale)."""
    fig, axes = _grid(len(curves), 3.4, 2.4)
    for ax, (dof, (lams, cods, nonzero)) in zip(axes, curves.items(), strict=True):
        ax.semilogx(lams, cods, "-", color="#1f77b4", label="COD")
        ax.set_ylabel("COD", fontsize=8, color="#1f77b4")
        ax.set_xlabel("λ", fontsize=8)
        twin = ax.twinx()
        twin.semilogx(lams, nonzero, "--", color="#ff7f0e")
        twin.set_ylabel("non-zero weights", fontsize=8, color="#ff7f0e")
        twin.yaxis.set_major_locator(MaxNLocator(integer=True))
        twin.set_ylim(-0.2, max(1, int(np.max(nonzero))) + 0.2)
        twin.tick_params(labelsize=7)
        if chosen.get(dof):
            ax.axvline(chosen[dof], color="k", lw=0.8, label="chosen λ")
        ax.set_title(f"{dof}: COD and sparsity against λ", fontsize=9)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    return fig


def residual_figure(dofs: list, raw: tuple, compensated: tuple | None):
    """ΔR − ΔS J per DOF against the trace's time, as recorded and with hysteresis
    compensated (which keeps only the constant-speed samples); each is (t, residuals)."""
    fig, axes = _grid(len(dofs), 3.4, 2.4)
    for i, (ax, dof) in enumerate(zip(axes, dofs, strict=True)):
        ax.plot(raw[0], raw[1][:, i], ".", ms=1, color="#999", label="as recorded")
        if compensated is not None:
            t, values = compensated
            ax.plot(t, values[:, i], ".", ms=1, color="#1f77b4", label="compensated")
        ax.set_title(f"residual of {dof}", fontsize=9)
        ax.set_xlabel("t (s)", fontsize=8)
        ax.set_ylabel(labelled(f"Δ{dof} − (ΔS J)", dof_unit(dof)), fontsize=8)
        ax.tick_params(labelsize=7)
        _plain(ax)
    axes[0].legend(fontsize=6, markerscale=6)
    fig.tight_layout()
    return fig


def hysteresis_figure(result, units: dict | None = None):
    """h against speed per DOF step, for the signals the step moves most, with the linear
    model H(v) = ΔT·v + H0 where there are several speeds."""
    dofs = [d for d in result.dofs if any(e.dof == d for e in result.entries)]
    fig, axes = _grid(max(1, len(dofs)), 3.4, 2.4)
    for ax, dof in zip(axes, dofs, strict=False):
        entries = [e for e in result.entries if e.dof == dof]
        speeds = np.array([e.speed for e in entries])
        h = np.array([e.h_s for e in entries])
        strongest = np.argsort(-np.abs(h).max(axis=0))[:3]
        for colour, j in zip(COLOURS, strongest, strict=False):
            ax.plot(speeds, h[:, j], "o", ms=3, color=colour, label=result.signals[j])
            model = result.signal_model
            if model is not None:
                i = result.dofs.index(dof)
                line = np.linspace(0, speeds.max() * 1.1, 2)
                ax.plot(line, model.dT[i, j] * line + model.H0[i, j], "-", lw=0.7, color=colour)
        ax.set_xlim(0, speeds.max() * 1.25)  # from standstill: one speed is not a range
        ax.axhline(0, color="k", lw=0.4)
        ax.set_title(f"{dof}: hysteresis against speed", fontsize=9)
        ax.set_xlabel(labelled("speed", f"{dof_unit(dof)}/s" if dof_unit(dof) else ""), fontsize=8)
        shown = {(units or {}).get(result.signals[j], "") for j in strongest}
        unit = shown.pop() if len(shown) == 1 else ""
        ax.set_ylabel(labelled("h", unit or "signal units"), fontsize=8)
        ax.legend(fontsize=6)
        ax.tick_params(labelsize=7)
        _plain(ax, nbins=4)
    fig.tight_layout()
    return fig


def count_axes(fig) -> int:
    return sum(1 for ax in fig.axes if ax.get_visible())


def control_figure(run: dict):
    """A correction job over time (Fig. 7.4): the estimated pose error and the correction
    applied so far per DOF, and every control signal's deviation from nominal."""
    steps = run["steps"]
    t = np.array([s["t"] for s in steps])
    error = np.array([s["error"] for s in steps])
    total = np.array([s["total"] for s in steps])
    ds = np.array([[np.nan if v is None else v for v in s["ds"]] for s in steps])
    fig = Figure(figsize=(8, 5))
    top, bottom = fig.subplots(2, 1, sharex=True)
    async_run = run.get("mode") == "async" and all("executed" in s for s in steps)
    for i, dof in enumerate(run["dofs"]):
        colour = COLOURS[i % len(COLOURS)]  # a DOF's error and correction in one colour
        top.plot(t, error[:, i], "o-", ms=3, color=colour, label=f"Δr {dof}")
        if async_run:  # Fig. 7.4: the actuation while the robot moves, the target it chases
            executed = np.array([s["executed"][i] for s in steps])
            top.plot(t, executed, "-", lw=1.2, color=colour, label=f"executed {dof}")
            top.step(
                t, total[:, i], "--", where="post", lw=0.8, color=colour, label=f"target {dof}"
            )
        else:
            top.plot(t, total[:, i], "--", lw=0.8, color=colour, label=f"correction {dof}")
    top.axhline(0, color="k", lw=0.5)
    units = sorted({dof_unit(d) for d in run["dofs"]} - {""})
    top.set_ylabel(" / ".join(units) or "DOF units")
    top.legend(fontsize=6, ncol=3)
    outcome = "converged" if run.get("converged") else run.get("reason", "")
    mode = f" ({run['mode']})" if run.get("mode") in ("sync", "async") else ""
    top.set_title(f"correction job{mode}: {len(steps)} steps, {outcome}", fontsize=9)
    for j, signal in enumerate(run["signals"]):
        bottom.plot(t, ds[:, j], ".-", ms=3, label=signal)
    bottom.axhline(0, color="k", lw=0.5)
    bottom.set_xlabel("t since the job began (s)")
    bottom.set_ylabel("Δs (signal units)")
    _plain(top)
    _plain(bottom)
    bottom.legend(fontsize=6, ncol=4)
    fig.tight_layout()
    return fig
