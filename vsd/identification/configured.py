"""Identification as a cell's ``identification`` settings ask for it: the one procedure
the daemon, ``vsd identify --cell``, ``vsd compare --cell`` and ``vsd report --cell``
share, so that one trace and one cell give one answer everywhere.

Tried in this order, the first that passes the quality thresholds is taken (else the best,
for the refusal's report): the hysteresis-compensated trace (6.3.2) with the automatic
linear range (4.2); the trace as recorded with the automatic linear range; the trace as
recorded over the whole trained range. Compensation keeps only constant-speed samples, and
the linear range can mistake a play's kink (the arm standing while the motor takes up the
play after a reversal) for the end of the linear range: an engineer would try the same, in
this order. Stop-and-go traces (3964R) have no timing hysteresis and too few samples per
DOF for the automatic range: only the last applies.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from vsd.identification.methods import identify
from vsd.identification.problem import Deactivation, IdentificationError, IdentificationProblem
from vsd.identification.result import IdentificationResult
from vsd.trace import Trace

COMPENSATED = "hysteresis compensated"
LINEAR = "as recorded, linear range"
WHOLE = "as recorded, the whole trained range"
ATTEMPTS = (COMPENSATED, LINEAR, WHOLE)


@dataclass(frozen=True)
class Configured:
    """The configured identification of one trace."""

    result: IdentificationResult  # its ``identified`` names the attempt
    problem: IdentificationProblem  # what it was solved on (for the range tables)
    notes: list[str]  # why each attempt before it was not taken
    passed: bool  # it meets min_cod and max_condition

    @property
    def attempt(self) -> str:
        return self.result.identified


def attempts(settings: Any, stop_and_go: bool = False) -> list[str]:
    """The attempts the settings allow, in the order they are tried."""
    if stop_and_go:
        return [WHOLE]
    return ([COMPENSATED] if settings.compensate_hysteresis else []) + [LINEAR, WHOLE]


def problem_of(trace: Trace, attempt: str) -> IdentificationProblem:
    """The identification problem of one attempt."""
    if attempt == COMPENSATED:
        from vsd.hysteresis import compensate  # scipy: imported when asked for

        return IdentificationProblem.from_trace(compensate(trace)[0], range_check=True)
    return IdentificationProblem.from_trace(trace, range_check=attempt == LINEAR)


def quality_problems(result: IdentificationResult, settings: Any) -> list[str]:
    """What keeps a result below the settings' thresholds (empty: none)."""
    problems = []
    for dof, cod in zip(result.dofs, result.cod, strict=True):
        if not cod >= settings.min_cod:
            problems.append(f"COD of {dof} is {cod:.4f} < {settings.min_cod}")
    if not result.condition <= settings.max_condition:
        problems.append(f"condition κ = {result.condition:.3g} > {settings.max_condition:g}")
    return problems


def identify_configured(trace: Trace, settings: Any, *, stop_and_go: bool = False) -> Configured:
    """The first attempt that passes, else the best one (``passed`` False). Raises
    IdentificationError when no attempt gives a result at all."""
    deactivation = Deactivation.of(
        signals=settings.disable_signals, pairs=settings.pairs(), dofs=settings.disable_dofs
    )
    kwargs: dict[str, float] = (
        {"cod_drop": settings.cod_drop} if settings.method in ("lasso", "ridge") else {}
    )
    notes: list[str] = []
    best: Configured | None = None
    for name in attempts(settings, stop_and_go):
        try:
            problem = problem_of(trace, name)
            result = identify(problem, settings.method, deactivation=deactivation, **kwargs)
        except (IdentificationError, ValueError, np.linalg.LinAlgError) as exc:
            notes.append(f"{name}: {exc}")
            continue
        result = dataclasses.replace(result, identified=name)
        problems = quality_problems(result, settings)
        if not problems:
            return Configured(result, problem, notes, True)
        if best is None or result.cod_total > best.result.cod_total:
            best = Configured(result, problem, [], False)
        notes.append(f"{name}: {'; '.join(problems)}")
    if best is None:
        raise IdentificationError("; ".join(notes))
    return dataclasses.replace(
        best, notes=[n for n in notes if not n.startswith(f"{best.attempt}:")]
    )
