"""The RSI training's joint play model (docs/control.md, "The joint play model"): the joint
map fitted from the training's poses and axes, then — once the trace is identified, so
that the sensors show where the arm is — the play determination, a short phase in which
the robot approaches the working point along each joint's own direction from both sides,
then goes on by the band it read (the sensors' gain over that travel, at that place), and
the sensors measure the arm standing at each (numerics: ``vsd.control.joint_fit``).

Neither step fails a training: a robot without axes (3964R, RSI without AIPos), a map that
is not square or not linear, or a determination whose result does not check leave the
model without a joint model, said in one line ("joint play not modelled: …"); a failed
sensor, too (the robot walks back to the working point, the identified model is kept). A
lost link or a timeout during the determination fails the job as it would in the training.
No move leaves the trained range (and so the envelope the link enforces): a plan that would
has its travel cut until its farthest goal fits.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import structlog

from vsd.config import DOFS, CellConfig
from vsd.control.joint_fit import (
    BAND_TRAVEL,
    JointFit,
    PlayPlan,
    arm_position,
    fit_joint_map,
)
from vsd.control.joint_play import JointPlayError
from vsd.daemon.control import STILL  # the robot stands as for the controller's measurement
from vsd.daemon.jobs import (
    POLL,
    FreshWait,
    JobFailedError,
    Watch,
    control_signals,
    fresh_values,
    settle,
)
from vsd.daemon.triggers import with_frames

log = structlog.get_logger("vsd")

# the walk's target advances at most this many polls' worth of its speed per look: a look
# that comes late does not turn into a jump (the link's per-DOF limits would bend it)
MAX_ADVANCE_POLLS = 2.0
# the events that fail the training during the determination, as in its legs; any other
# (a failed sensor) leaves the model without a joint model
FAILING = ("link_lost", "timeout")


def not_modelled(say: Callable[..., None], why: str) -> None:
    """The one line a training says when it has no joint model."""
    why = why.removeprefix("joint play: ")
    say(f"  joint play not modelled: {why}")
    log.info("joint play not modelled", why=why)


def fitted_joint_map(
    poses: np.ndarray, axes: np.ndarray, config: CellConfig, say: Callable[..., None]
) -> JointFit | None:
    """The joint map of the controlled DOFs from the training's rows, or None (said)."""
    trained = list(config.dofs.train)
    controlled = list(config.dofs.control or trained)
    try:
        fit = fit_joint_map(poses, axes, trained, controlled)
    except JointPlayError as exc:
        not_modelled(say, str(exc))
        return None
    say(f"  {fit.line()}")
    return fit


async def determine_play(
    robot: Any,
    hub: Any,
    config: CellConfig,
    fit: JointFit,
    model: tuple[list[str], np.ndarray, np.ndarray],
    say: Callable[..., None],
) -> dict[str, Any]:
    """The play per joint, determined with the identified model (``model``: its DOFs, J,
    s0); the JointPlayModel's record, or {} (said why). The robot ends at the working
    point (the robot's target when it starts)."""
    home = np.asarray(robot.target, float).copy()
    try:
        plan = PlayPlan.of(fit, config.training.play_travel, trained_reach(config, fit.dofs, home))
    except JointPlayError as exc:
        not_modelled(say, str(exc))
        return {}
    dofs, J, s0 = model
    if not set(fit.dofs) <= set(dofs):
        not_modelled(say, f"the identified model has no {', '.join(set(fit.dofs) - set(dofs))}")
        return {}
    if plan.scale < 1:
        say(
            f"  joint play travel cut to {plan.scale:.0%} of training.play_travel: its moves "
            "would leave the trained range"
        )
    columns = [dofs.index(d) for d in fit.dofs]
    started = time.monotonic()
    try:
        positions = await _measured_positions(
            robot, hub, config, plan, lambda s: arm_position(J, s0, s)[columns]
        )
        found, gains = plan.result(positions), plan.gains(positions)
    except JointPlayError as exc:
        await _back_home(robot, config, home)  # a check failed on the way: off P
        not_modelled(say, str(exc))
        return {}
    except JobFailedError as exc:
        if exc.event in FAILING:
            raise  # the training fails as it would in its legs
        await _back_home(robot, config, home)  # a failed sensor: the link still moves
        not_modelled(say, exc.reason)
        return {}
    except Exception as exc:  # a determination offered on the side never fails the training
        log.exception("the joint play determination failed")
        await _back_home(robot, config, home)
        not_modelled(say, f"internal error {type(exc).__name__}: {exc}")
        return {}
    seconds = time.monotonic() - started
    for line in plan.lines(found, gains):
        say(f"  {line}")
    say(f"  joint play determined in {seconds:.1f} s")
    log.info(
        "joint play determined",
        joints=list(found.joints),
        half_width=found.half_width.tolist(),
        sensor_gain=gains.round(3).tolist(),
        seconds=round(seconds, 2),
    )
    return found.record()


async def _measured_positions(
    robot: Any,
    hub: Any,
    config: CellConfig,
    plan: PlayPlan,
    arm: Callable[[np.ndarray], np.ndarray],
) -> list[np.ndarray]:
    """Go through the plan's moves from the robot's target (the working point P), each
    decided by what was measured before; at each measured standstill the arm's position
    (controlled DOFs) the sensors show. The robot ends at P."""
    home = np.asarray(robot.target, float).copy()
    axes = [DOFS.index(d) for d in plan.fit.dofs]
    speed = _fastest(config)
    watch = Watch(robot, _duration(plan, speed), "joint play", config.control.link_timeout)
    wait = _short_wait(FreshWait.of(config, list(getattr(hub, "names", []))))
    positions: list[np.ndarray] = []
    while moves := plan.next_moves(positions):
        for deviation, measure in moves:
            goal = home.copy()
            goal[axes] += deviation
            await walk(robot, watch, goal, speed)
            await settle(robot, watch, STILL)
            if measure:
                sensor, _ = await with_frames(hub, fresh_values(hub, watch.tick, wait))
                positions.append(arm(control_signals(sensor, config.C)))
    await walk(robot, watch, home, speed)  # the last calibration stands off P
    await settle(robot, watch, STILL)
    return positions


def trained_reach(config: CellConfig, dofs: tuple[str, ...], home: np.ndarray) -> np.ndarray:
    """How far the determination may go from ``home`` per DOF: the training's half range,
    and no farther than the envelope the link enforces around the correction's zero."""
    envelope = np.asarray(config.control.limits("envelope"), float)
    axes = [DOFS.index(d) for d in dofs]
    half = np.array([config.training.half_range(d) for d in dofs])
    return np.asarray(np.minimum(half, envelope[axes] - np.abs(home[axes])), float)


async def _back_home(robot: Any, config: CellConfig, home: np.ndarray) -> None:
    """Back to the working point after a determination broke off, at the training speed,
    given the time the distance needs."""
    speed = _fastest(config)
    distance = float(np.abs(home - np.asarray(robot.target, float)).max())
    watch = Watch(
        robot, 5.0 + _walk_seconds(distance, speed), "joint play", config.control.link_timeout
    )
    await walk(robot, watch, home, speed)
    await settle(robot, watch, STILL)


def _short_wait(wait: FreshWait) -> FreshWait:
    """The controller's standing measurement with one fresh value per signal: a 10 Hz
    camera's second frame would double the phase's time; the fast sensors bring dozens."""
    return FreshWait(np.minimum(wait.needed, 1), wait.seconds)


async def walk(robot: Any, watch: Watch, goal: np.ndarray, speed: float) -> None:
    """To ``goal`` on a straight line, no DOF faster than ``speed``: the target advances a
    little each look. A ramp of the link limits each DOF on its own — a diagonal move
    would bend, and a bend moves the joints that should stand still through their play."""
    start = np.asarray(robot.target, float).copy()
    span = np.asarray(goal, float) - start
    longest = float(np.abs(span).max())
    done, last = 0.0 if longest > 0 else 1.0, time.monotonic()
    while done < 1.0:
        now = time.monotonic()
        advance = min(speed * (now - last), speed * MAX_ADVANCE_POLLS * POLL)
        done, last = min(1.0, done + advance / longest), now
        robot.move_to(start + done * span)
        await watch.tick()


def _fastest(config: CellConfig) -> float:
    t = config.training
    return float(max([*t.speeds, *(t.dual_speed or ())]))


def _duration(plan: PlayPlan, speed: float) -> float:
    """A generous bound on the determination: every leg out and back, every calibration
    (at most ``BAND_TRAVEL`` of its joint's travel) and the walk home from the last."""
    u = plan.directions
    legs = [np.abs(u @ plan.travel).max()] + [
        np.abs(u[:, j] * b).max() for j, b in enumerate(plan.travel)
    ]
    calibrations = [BAND_TRAVEL * np.abs(u[:, j] * b).max() for j, b in enumerate(plan.travel)]
    home = np.abs(u @ (BAND_TRAVEL * plan.travel)).max()
    seconds = sum(2 * _walk_seconds(leg, speed) for leg in legs)
    seconds += sum(_walk_seconds(leg, speed) for leg in calibrations)
    return 5.0 + seconds + _walk_seconds(home, speed)


def _walk_seconds(distance: float, speed: float) -> float:
    """A generous bound on one walk and its standstill: at a third of its speed, and a
    second to settle."""
    return 3 * distance / speed + 1.0
