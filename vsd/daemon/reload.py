"""What a reload of the cell file changes, decided before anything is touched: a section
that needs a restart refuses it; changed sensors or signals get new drivers (a new signal
hub when more than the delays changed); a changed robot link is restarted; a change of
what the model's J relates (signals, control signals, DOFs) ends the use of the model."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import structlog

from vsd.config import CellConfig
from vsd.daemon.links import RobotLink, link_class
from vsd.daemon.modelling import model_misfit

log = structlog.get_logger("vsd")
FIXED = ("storage", "metrics", "operator")  # the daemon's places: a restart takes them


@dataclass(frozen=True)
class ReloadPlan:
    refused: str  # why the new configuration cannot be taken in place ("": it can)
    signals: bool  # the signals changed beyond their delays: a new hub
    sensors: bool  # new sensor drivers (also for new signals: they feed the new hub)
    link: bool  # the robot link is closed and the new one started
    model: bool  # the model's J relates other signals or DOFs: it cannot be used


def plan(old: CellConfig, new: CellConfig, running: type[RobotLink]) -> ReloadPlan:
    """``running``: the class of the link that runs now."""
    changed = [k for k in FIXED if getattr(new, k) != getattr(old, k)]
    refused = f"{', '.join(changed)} changed; restart the service for that" if changed else ""
    signals = without_delays(new) != without_delays(old)
    relates = (new.control_signals, new.dofs) != (old.control_signals, old.dofs)
    return ReloadPlan(
        refused=refused,
        signals=signals,
        sensors=signals or new.sensors != old.sensors,
        link=link_class(new.robot.link).settings(new) != running.settings(old),
        model=signals or relates,
    )


def refit(runner: Any, config: CellConfig, changed: ReloadPlan) -> str:
    """After a reload: "applied", or what the new configuration means for the model in
    use (``runner``: the cell's JobRunner)."""
    model = runner.model
    misfit = model_misfit(model, config) if model else None
    if not misfit:
        return "applied"
    log.warning("the model in use does not fit the new configuration", why=misfit)
    if changed.model:  # moving with it would be wrong: the cell asks for a training
        runner.model = None
        runner.model_problem = f"model version {model.version} not used: {misfit}"
        runner.states.handle("model_dropped", f"reload: {misfit}")
        return f"applied; the model is not used ({misfit}): train the cell"
    # its J still holds (same signals, C, DOFs), but it is not what a restart uses
    return f"applied; the model in use no longer fits ({misfit}): train the cell"


def delays(config: CellConfig) -> dict[str, float]:
    return {name: s.delay for name, s in config.signals.items()}


def without_delays(config: CellConfig) -> dict[str, Any]:
    return {n: s.model_copy(update={"delay": 0.0}) for n, s in config.signals.items()}
