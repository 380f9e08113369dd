"""A production cycle's control job (thesis 7.2) and what it watches.

Each step: wait until the robot stands still at its target, take fresh control signals
(the mean of each signal's values after the robot stopped), Δs = s − s0, Δr = Jᵀ Δs, move
by Kp·Δr (the controller). Done when every |Δrᵢ| has stayed inside its tolerance for the
hold time. Meanwhile:
- a signal without fresh values is failed: J is re-derived without it, and the job goes
  on only if every controlled DOF is still observable (else it fails safely);
- the form deviation (4.7) — what of Δs the pose cannot explain, Δs − Fᵀ Δr — ends the
  job past its limit: the part is not the trained part, moving would not fix it;
- the link and the job's time are checked between all waits.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from vsd.config import CellConfig
from vsd.control.law import ControllerSettings, ProportionalController, Step
from vsd.control.observability import rederive
from vsd.daemon.jobs import JobFailedError, Watch, fresh_control_signals, settle

DOFS = ("X", "Y", "Z", "A", "B", "C")
STILL = 0.02  # s without pose change: the robot stands


@dataclass
class ControlModel:
    """The model restricted to what this job controls."""

    dofs: list  # trained DOFs (the model's)
    controlled: list  # DOFs moved (a subset)
    signals: list  # control signals
    F: np.ndarray
    J: np.ndarray
    s0: np.ndarray
    noise: np.ndarray

    @classmethod
    def of(cls, model, controlled: list) -> ControlModel:
        return cls(
            list(model.dofs),
            list(controlled),
            list(model.signals),
            model.F,
            model.J,
            model.s0,
            model.noise,
        )


class Controller:
    def __init__(self, robot, hub, model: ControlModel, config: CellConfig, say):
        self.robot, self.hub, self.model, self.say = robot, hub, model, say
        self.C = config.C
        c = config.control
        self.max_condition = config.identification.max_condition
        self.form_limit = c.form_deviation_limit
        self.timeout = c.timeout
        self.link_timeout = c.link_timeout
        self.columns = [model.dofs.index(d) for d in model.controlled]
        self.axes = [DOFS.index(d) for d in model.controlled]
        settings = ControllerSettings(
            gain=c.gain, tolerance=dict(c.tolerance), hold=c.hold, envelope=dict(c.envelope)
        )
        self.law = ProportionalController(model.J[:, self.columns], model.controlled, settings)
        self.J_all = model.J
        self.failed: set[str] = set()
        self.started = time.monotonic()
        self.run_record: list[dict] = []  # each step, for the report's control-run figure

    # one decision, whatever the link -------------------------------------------------------
    def decide(self, s: np.ndarray) -> Step:
        """The next step from fresh control signals (NaN: failed): re-derive J when the
        failed set changed, check the form deviation, then the control law."""
        failed = {name for name, v in zip(self.model.signals, s, strict=True) if not np.isfinite(v)}
        if failed != self.failed:
            self._rederive(failed)
        ds = s - self.model.s0
        self._check_form(ds)
        step = self.law.step(ds, time.monotonic())
        self.run_record.append(
            {
                "t": time.monotonic() - self.started,
                "ds": [None if not np.isfinite(v) else float(v) for v in ds],
                "error": step.error.tolist(),
                "correction": step.correction.tolist(),
                "total": step.total.tolist(),
            }
        )
        return step

    def result(self, step: Step, steps: int, started: float) -> dict:
        return {
            "converged": bool(step.converged),
            "reason": "converged" if step.converged else "not converged",
            "steps": steps,
            "control_time_s": time.monotonic() - started,
            "estimated_error": step.error.tolist(),
            "total": step.total.tolist(),
            "failed_signals": sorted(self.failed),
            "run": {
                "dofs": list(self.model.controlled),
                "signals": list(self.model.signals),
                "steps": self.run_record,
            },
        }

    # over RSI: asynchronous, the robot moves while we wait -----------------------------------
    async def run(self) -> dict:
        started = time.monotonic()
        watch = Watch(self.robot, self.timeout, "control", self.link_timeout)
        self.law.total = self.robot.target[self.axes].copy()
        steps = 0
        while True:
            await settle(self.robot, watch, STILL)
            s = await fresh_control_signals(self.hub, self.C, watch.tick)
            step = self.decide(s)
            if step.converged:
                return self.result(step, steps, started)
            target = self.robot.target.copy()
            target[self.axes] = step.total
            self.robot.move_to(target)
            steps += 1

    def _rederive(self, failed: set[str]) -> None:
        m = self.model
        if not failed:  # every signal is back: the identified J again
            self.say(f"control: {', '.join(sorted(self.failed))} back; the identified J again")
            self.failed, self.J_all = set(), m.J
            self.law.J = m.J[:, self.columns]
            return
        found = rederive(m.F, m.dofs, m.signals, failed, self.max_condition, weights=m.noise)
        lost = sorted(failed - self.failed)
        if not found.observable:
            raise JobFailedError(
                "sensor_failed",
                f"control: signal(s) {', '.join(sorted(failed))} failed and {found.reason}; "
                "the robot holds still",
            )
        self.failed = failed
        self.J_all = found.J
        self.law.J = found.J[:, self.columns]
        if lost:
            self.say(
                f"control: {', '.join(lost)} failed; J re-derived from the other signals "
                f"(κ {found.condition:.3g}), control goes on"
            )

    def _check_form(self, ds: np.ndarray) -> None:
        working = np.isfinite(ds)
        d = np.where(working, ds, 0.0)
        explained = self.model.F.T @ (self.J_all.T @ d)
        residual = np.where(working, d - explained, 0.0)
        worst = int(np.argmax(np.abs(residual)))
        if abs(residual[worst]) > self.form_limit:
            raise JobFailedError(
                "control_failed",
                f"form deviation: {self.model.signals[worst]} is {residual[worst]:+.3f} off what "
                f"the pose explains (limit {self.form_limit:g}); the part differs from the "
                "trained one",
            )
