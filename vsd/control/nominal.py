"""The nominal re-teach after a sensor swap (thesis 3.2, 8.3), pure numerics.

A replaced or re-adjusted sensor of an *absolute measuring* signal sees the master part at
the nominal pose with another value than at the training: its s0 must be measured again,
while J (what a pose change does to the signals) still holds. Two things can spoil a plain
"take s0 as measured":

- the robot does not stand exactly where it stood at the training (its repeatability when
  it comes back to the working point): every signal then shows Δs = Fᵀ Δr. The signals
  that did not change tell Δr (they are a correction's measurement), so each new s0 is the
  measured value minus Fᵀ Δr — the view of the nominal pose itself, not of where the robot
  happens to be. Which signals changed is found robustly: the signal group (one sensor's
  signals) with the largest residual that Δr cannot explain is left out of the reference,
  and Δr is estimated again, while every DOF stays observable.
- a sensor of another type, or one turned on its mount, also changes its sensitivity:
  F no longer holds for it and no s0 fixes that. A probe of ± a small step in each DOF
  measures the sensitivity (ΔS / Δr) and names the signals whose sensitivity differs from
  F: those need a new training.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vsd.control.observability import rederive

SHIFT_SIGMAS = 6.0  # a residual beyond this many σ of the signal is a changed nominal
SENSITIVITY_SIGMAS = 6.0  # … and a sensitivity difference beyond this many σ of its estimate


@dataclass(frozen=True)
class NewNominal:
    s0: np.ndarray  # the new nominal values (the re-taught signals'; the others as before)
    shift: np.ndarray  # new − old s0 (zero for the signals that agree with the pose)
    retaught: list[str]  # signals whose s0 changed (beyond the tolerance) or were named
    pose_deviation: np.ndarray  # the robot's estimated deviation from the trained nominal
    reference: list[str]  # signals that gave the pose deviation (empty: none could)
    note: str  # how the pose deviation was found, for the log
    missing: list[str]  # signals without values: not re-taught, their s0 kept


def new_nominal(
    F: np.ndarray,
    dofs: Sequence[str],
    signals: Sequence[str],
    s0: np.ndarray,
    noise: np.ndarray,
    measured: np.ndarray,
    *,
    named: Sequence[str] | None = None,
    groups: Sequence[Sequence[str]] = (),
    tolerance: float = 0.01,
    max_condition: float = 1e3,
) -> NewNominal:
    """The new s0 from control signals ``measured`` at the nominal pose.

    ``named``: re-teach only these (the others are the reference and keep their s0); None:
    every signal, the changed ones found as the module says. ``groups``: signals that change
    together (one sensor's); a signal in none is a group of its own. ``tolerance``: the
    smallest shift (signal units) that counts as a changed nominal (also at least
    ``SHIFT_SIGMAS`` of the signal's noise σ). A signal without a value (NaN) keeps its s0
    and serves as no reference; a named one without a value is refused (ValueError)."""
    F, s0, measured = (np.asarray(x, float) for x in (F, s0, measured))
    noise = np.asarray(noise, float)
    signals = list(signals)
    missing = [n for n, v in zip(signals, measured, strict=True) if not np.isfinite(v)]
    unknown = sorted(set(named or ()) - set(signals))
    if unknown:
        raise ValueError(f"unknown signals {', '.join(unknown)}; known: {', '.join(signals)}")
    blind = sorted(set(named or ()) & set(missing))
    if blind:
        raise ValueError(f"no values from {', '.join(blind)}: their nominal cannot be measured")
    ds = np.where(np.isfinite(measured), measured - s0, 0.0)
    threshold = np.maximum(tolerance, SHIFT_SIGMAS * noise)
    group_of = _groups(signals, groups)
    if named is not None:
        excluded = set(named) | set(missing)
        found = rederive(F, list(dofs), signals, excluded, max_condition, weights=noise)
        if found.observable:
            pose, note = found.J.T @ ds, "the other signals give the robot's pose deviation"
        else:
            pose = np.zeros(len(dofs))
            note = f"without the named signals {found.reason}: their s0 is taken as measured"
    else:
        excluded, pose, note = _robust_pose(
            F, list(dofs), signals, ds, noise, threshold, group_of, max_condition, set(missing)
        )
    new = np.where(np.isfinite(measured), measured - F.T @ pose, s0)
    seen_shift = new - s0
    retaught = [
        n
        for n, d, t in zip(signals, seen_shift, threshold, strict=True)
        if (named is not None and n in named) or (named is None and abs(d) > t)
    ]
    # a signal that agrees with the pose keeps its trained s0 (the training's mean of many
    # samples is better than one re-measurement minus an estimated pose)
    new = np.where([n in retaught for n in signals], new, s0)
    shift = new - s0
    reference = [n for n in signals if n not in excluded] if np.any(pose != 0) else []
    return NewNominal(new, shift, retaught, pose, reference, note, missing)


def _groups(signals: list[str], groups: Sequence[Sequence[str]]) -> dict[str, frozenset]:
    out = {name: frozenset([name]) for name in signals}
    for group in groups:
        members = frozenset(g for g in group if g in out)
        for name in members:
            out[name] = out[name] | members
    return out


def _robust_pose(F, dofs, signals, ds, noise, threshold, group_of, max_condition, missing):
    """(the signals left out, the pose deviation, a note): Δr from the signals whose
    residual it explains, the worst group left out one at a time while observable."""
    excluded: set[str] = set(missing)
    best = None
    while True:
        found = rederive(F, dofs, signals, excluded, max_condition, weights=noise)
        if not found.observable:
            break
        pose = found.J.T @ ds
        residual = np.abs(ds - F.T @ pose) / threshold
        residual[[n in excluded for n in signals]] = 0.0
        best = (set(excluded), pose)
        worst = int(np.argmax(residual))
        if residual[worst] <= 1.0:
            left = (
                f" (without {', '.join(sorted(excluded - missing))})" if excluded - missing else ""
            )
            return excluded, pose, f"the pose deviation from the signals that agree{left}"
        excluded |= group_of[signals[worst]]
    if best is None:
        return set(missing), np.zeros(len(dofs)), "the signals cannot see every DOF: s0 as measured"
    excluded, pose = best
    return (
        excluded,
        pose,
        "the signals disagree beyond what can be left out while every DOF stays seen: "
        "the pose deviation from the rest may be off",
    )


@dataclass(frozen=True)
class SensitivityCheck:
    observed: np.ndarray  # ΔS/Δr per probed DOF (rows) and signal (columns)
    expected: np.ndarray  # the model's F rows of those DOFs
    relative: np.ndarray  # per signal: the largest difference over its largest |F|
    changed: list[str]  # signals that need a new training
    unprobed: list[str]  # signals without values at a probe point: not judged

    def describe(self, signals: Sequence[str]) -> list[str]:
        return [
            f"{n}: sensitivity differs by {self.relative[list(signals).index(n)]:.0%} from the "
            "training"
            for n in self.changed
        ]


def check_sensitivity(
    F: np.ndarray | Sequence[np.ndarray],
    signals: Sequence[str],
    noise: np.ndarray,
    rows: Sequence[int],
    steps: Sequence[float],
    plus: np.ndarray,
    minus: np.ndarray,
    *,
    tolerance: float = 0.15,
    samples: np.ndarray | None = None,
) -> SensitivityCheck:
    """Compare the sensitivity seen by the probe with F. For each probed DOF (``rows`` of F,
    ``steps`` its half step) ``plus``/``minus`` are the control signals at +step and −step.
    A signal has changed when, for some DOF, |observed − F| exceeds ``tolerance`` times the
    signal's largest |F| and also ``SENSITIVITY_SIGMAS`` of the estimate's own noise (σ of
    the mean of ``samples`` values per point, one value when not given). ``F`` may be
    several estimates of the trained sensitivity (the model's, the trace's slopes as
    recorded): a signal has changed only when it differs from every one of them."""
    references = [np.asarray(F, float)] if np.ndim(F) == 2 else [np.asarray(f, float) for f in F]
    plus, minus = np.atleast_2d(plus).astype(float), np.atleast_2d(minus).astype(float)
    h = np.asarray(steps, float)[:, None]
    observed = (plus - minus) / (2 * h)
    count = np.ones_like(observed) if samples is None else np.maximum(np.asarray(samples), 1)
    sigma = np.asarray(noise, float)[None, :] * np.sqrt(2.0 / count) / (2 * h)
    seen = np.all(np.isfinite(observed), axis=0)
    bad_everywhere = np.ones(observed.shape[1], bool)
    relative = np.full(observed.shape[1], np.inf)
    for reference in references:
        scale = np.max(np.abs(reference), axis=0)
        difference = np.abs(observed - reference[list(rows)])
        with np.errstate(invalid="ignore"):
            bad = (difference > tolerance * scale) & (difference > SENSITIVITY_SIGMAS * sigma)
        bad_everywhere &= bad.any(axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            worst = np.max(np.where(np.isfinite(difference), difference, 0.0), axis=0)
            relative = np.minimum(relative, np.where(scale > 0, worst / scale, np.inf))
    expected = references[0][list(rows)]
    relative = np.where(seen, relative, np.nan)
    changed = [n for n, b, ok in zip(signals, bad_everywhere, seen, strict=True) if b and ok]
    unprobed = [n for n, ok in zip(signals, seen, strict=True) if not ok]
    return SensitivityCheck(observed, expected, relative, changed, unprobed)
