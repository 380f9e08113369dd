"""What ``vsd simulate --json`` says about the controller a run used (``"control"``)."""

from __future__ import annotations

from vsd.config import CellConfig, control_mode
from vsd.control.law import ControllerSettings


def control_summary(config: CellConfig) -> dict:
    """Mode, gain, tolerance and hold (the stop criterion), the rate limit per second and
    the controlled DOFs (the order of each cycle's ``offset``). Over 3964R the config's
    rate (per RSI cycle) does not apply: ``rate_per_s`` is empty."""
    c = config.control
    dofs = list(config.dofs.controlled)
    settings = ControllerSettings(gain=c.gain, tolerance=dict(c.tolerance), hold=c.hold)
    rsi = config.robot.rsi if config.robot.link == "rsi" else None
    rates = dict(zip(("X", "Y", "Z", "A", "B", "C"), c.limits("rate"), strict=True))
    return {
        "mode": control_mode(config),
        "gain": c.gain,
        "tolerance": {d: settings.tolerance_of(d) for d in dofs},
        "hold": c.hold,
        "rate_per_s": {d: rates[d] / rsi.cycle for d in dofs} if rsi is not None else {},
        "dofs": dofs,
    }
