"""The nominal job: the re-teach after a sensor swap (thesis 3.2, 8.3).

With the master part at the nominal pose, s0 of every control signal (or of the named ones)
is measured again, J and F are kept, and the model is stored as a new version whose
provenance says why and what changed (``vsd.control.nominal`` has the numerics: the robot's
own deviation from the trained nominal pose, told by the signals that did not change, is
taken out of the new s0). With ``reteach.probe`` the job then moves ± a small step in each
trained DOF — inside the envelope, at the probe speed, each point approached from the same
side so that the gear play stays put — and compares the sensitivity it sees with F: a
signal whose sensitivity changed (a sensor of another type, a turned mount) is not fixed
by s0, so the job fails naming it, keeps the model as it was, and the cell refuses
correction jobs until it is trained again (or an operator accepts a model).

The job takes a position (None: the cell's only one) at every interface, over RSI, 3964R
and the operator socket; without configured positions only None is accepted.

Over RSI the daemon drives the probe itself (``run_rsi``); over 3964R the robot program asks
``NOMINAL <pose>`` until DONE and moves on each MOVE (``SerialReteach``).
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import structlog

from vsd.config import DOFS, CellConfig
from vsd.control.nominal import check_sensitivity, new_nominal
from vsd.daemon.control import RATE_SLACK
from vsd.daemon.jobs import JobFailedError, Watch, control_signals, sample_rate, settle
from vsd.daemon.states import TransitionRefusedError
from vsd.identification.methods import identify
from vsd.identification.problem import IdentificationProblem
from vsd.model_store import ModelStore, StoredModel
from vsd.trace_csv import atomic_write_text, read_trace

log = structlog.get_logger("vsd")
STANDSTILL = 0.5  # s of values per measurement (the camera's 10 Hz gives five)
MIN_VALUES = 3  # values per signal a measurement needs, else the signal has failed
PATIENCE = 4  # a measurement waits up to this many times its time for a stalled signal
DWELL = 0.3  # s the robot stands before a probe measurement
NOMINAL_DWELL = 1.0  # s before the nominal one: the robot just came back (late frames)
APPROACH = 1.5  # the probe's approach point, in half steps below the DOF's nominal
POSE_TOLERANCE = 1e-3  # mm, degrees: the robot stands at the nominal pose
MARK = "needs-training.json"  # in the storage directory: a restart must not forget it


class RetrainNeededError(JobFailedError):
    """The re-teach found signals that s0 cannot fix: they need a new training."""


@dataclass(frozen=True)
class NominalRequest:
    """What a nominal job was asked for: the position (None: the cell's only one) and the
    control signals to re-teach (None: every one)."""

    position: str | None = None
    signals: tuple[str, ...] | None = None

    @classmethod
    def checked(
        cls,
        config: CellConfig,
        position: str | None = None,
        signals: Sequence[str] | None = None,
    ) -> NominalRequest:
        """Refused (TransitionRefusedError) with the reason when it cannot be done."""
        names = list(config.control_signal_names)
        positions = list(config.position_names)
        if position is not None and position not in positions:
            raise TransitionRefusedError(
                f"nominal: position {position!r} is unknown; positions: {', '.join(positions)}",
            )
        if signals is not None:
            signals = tuple(str(s) for s in signals)
            unknown = [s for s in signals if s not in names]
            if unknown or not signals:
                raise TransitionRefusedError(
                    f"nominal: unknown signals {', '.join(unknown) or '(none named)'}; "
                    f"the control signals are {', '.join(names)}",
                )
        return cls(position, signals)


def blocked_correction(jobs: Any) -> str | None:
    """Why a correction job must not start after a re-teach found changed sensitivities."""
    retrain = getattr(jobs, "retrain", ())
    if retrain:
        return (
            f"the last nominal re-teach found that {', '.join(retrain)} changed sensitivity: "
            "train the cell (or accept a model) before correcting"
        )
    return None


def set_retrain(jobs: Any, signals: Sequence[str]) -> None:
    """The signals that need a new training (none: the mark goes), kept on disk too."""
    jobs.retrain = tuple(signals)
    path = Path(jobs.storage.directory) / MARK
    if jobs.retrain:
        atomic_write_text(path, json.dumps(list(jobs.retrain)) + "\n")
    else:
        path.unlink(missing_ok=True)


def stored_retrain(storage: Any) -> tuple[str, ...]:
    """What a re-teach before the last start found needing a training (fail closed: an
    unreadable mark blocks corrections too)."""
    path = Path(storage.directory) / MARK
    try:
        names = json.loads(path.read_text())
    except FileNotFoundError:
        return ()
    except (OSError, ValueError) as exc:
        log.warning("unreadable needs-training mark", path=str(path), error=str(exc))
        return ("(an unreadable mark)",)
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        return ("(an unreadable mark)",)
    return tuple(names)


def sensor_groups(config: CellConfig) -> list[list[str]]:
    """Control signals that one sensor feeds (they change together when it is swapped)."""
    C = np.asarray(config.C)
    names = list(config.control_signal_names)
    by_sensor: dict[str, set[str]] = {}
    for i, spec in enumerate(config.signals.values()):
        for j in np.flatnonzero(C[i]):
            by_sensor.setdefault(spec.sensor, set()).add(names[j])
    return [sorted(group) for group in by_sensor.values()]


Stop = tuple[str | None, np.ndarray, str | None]  # (DOF, target, "minus" | "plus" | None)


def probe_plan(config: CellConfig, dofs: Sequence[str], home: np.ndarray) -> list[Stop]:
    """(DOF, target, "minus" | "plus" | None) of each stop: per DOF an approach point below,
    then −step and +step (both approached from below), and the nominal again at the end.
    Every target lies inside the envelope, or the job is refused before anything moves."""
    envelope = np.asarray(config.control.limits("envelope"), float)
    plan: list[Stop] = []
    for dof in dofs:
        h = config.reteach.step_of(dof)
        column = DOFS.index(dof)
        for x, label in ((-APPROACH * h, None), (-h, "minus"), (h, "plus")):
            target = np.array(home, float)
            target[column] += x
            if not abs(target[column]) <= envelope[column]:
                raise JobFailedError(
                    "refused",
                    f"nominal: the probe of {dof} ({target[column]:+g}) would leave the "
                    f"envelope ±{envelope[column]:g}; make reteach.step smaller",
                )
            plan.append((dof, target, label))
    plan.append((None, np.array(home, float), None))
    return plan


async def standstill(
    hub: Any,
    C: np.ndarray,
    tick: Callable[[], Awaitable[None]],
    rates: np.ndarray | None = None,
    seconds: float = STANDSTILL,
) -> tuple[np.ndarray, np.ndarray]:
    """(control signals, values per control signal): the mean of each signal's values over
    ``seconds`` of a standing robot, longer (up to ``PATIENCE`` times) while a signal has
    fewer than ``MIN_VALUES`` (a sensor that stalled a moment); NaN for one that still has.
    A signal that brought more values than its rate (``rates``, Hz per hub signal) allows
    delivered a backlog — values from before, stamped as new — and the measurement starts
    over (as the controller's)."""
    begun = start = time.monotonic()
    while True:
        await tick()
        now = time.monotonic()
        if now - start < seconds:
            continue
        counts = hub.since(start)
        if rates is not None and now - begun <= PATIENCE * seconds:
            allowed = RATE_SLACK[0] * np.asarray(rates) * (now - start) + RATE_SLACK[1]
            if np.any(np.isfinite(allowed) & (counts > allowed)):
                start = now  # a backlog: measure again from here
                continue
        if counts.min() >= MIN_VALUES or now - begun > PATIENCE * seconds:
            break
    counts = hub.since(start)
    mean = hub.mean_since(start)
    mean[counts < MIN_VALUES] = np.nan
    used = np.asarray(C) != 0
    per_control = np.array(
        [counts[used[:, j]].min() if used[:, j].any() else 0 for j in range(used.shape[1])]
    )
    return control_signals(mean, C), per_control


def _rates(config: CellConfig, hub: Any) -> np.ndarray:
    return np.array([sample_rate(config, name) for name in hub.names])


@dataclass
class Measurements:
    """What the job measured: the nominal, and the probe's points per DOF."""

    nominal: np.ndarray | None = None
    plus: dict[str, np.ndarray] = field(default_factory=dict)  # DOF → signals at +step
    minus: dict[str, np.ndarray] = field(default_factory=dict)
    samples: dict[str, np.ndarray] = field(default_factory=dict)  # DOF → fewest values

    def add(self, dof: str, label: str, values: tuple[np.ndarray, np.ndarray]) -> None:
        s, counts = values
        (self.plus if label == "plus" else self.minus)[dof] = s
        old = self.samples.get(dof)
        self.samples[dof] = counts if old is None else np.minimum(old, counts)


def trace_sensitivity(model: StoredModel) -> np.ndarray | None:
    """The slopes of the model's training trace as recorded, over the whole trained range,
    per DOF and signal (None when the trace cannot be read or solved). The model's own F
    is one estimate of the trained sensitivity, these slopes another: the identification's
    choices (a hysteresis compensation that kept few constant-speed samples) can tilt one
    of them, and that must not pass for a swapped sensor."""
    try:
        trace = read_trace(model.trace)
        result = identify(IdentificationProblem.from_trace(trace, range_check=False), "feature")
        rows = [list(result.dofs).index(d) for d in model.dofs]
        columns = [list(result.signals).index(n) for n in model.signals]
        F = np.asarray(result.F, float)[np.ix_(rows, columns)]
        if np.all(np.isfinite(F)):
            return F
    except Exception as exc:  # a trace gone, damaged or not solvable: the model's F alone
        log.info("nominal: the training trace's sensitivity is not available", error=str(exc))
    return None


def conclude(
    config: CellConfig, model: StoredModel, request: NominalRequest, seen: Measurements
) -> tuple[np.ndarray, dict[str, Any]]:
    """(the new s0, the job's figures); RetrainNeededError when the probe found signals
    whose sensitivity changed (the figures then go with the error). Runs in an executor
    (it reads the training trace)."""
    signals, dofs = list(model.signals), list(model.dofs)
    assert seen.nominal is not None  # measured first, always
    wanted = request.signals if request.signals is not None else signals
    missing = [
        n for n, v in zip(signals, seen.nominal, strict=True) if n in wanted and not np.isfinite(v)
    ]
    if missing:  # an incomplete re-teach must not pass for one
        raise JobFailedError(
            "sensor_failed",
            f"nominal: no values from {', '.join(missing)} at the nominal pose; check the "
            "sensors and re-teach again (the model stays as it was)",
            job="nominal",
        )
    traced = trace_sensitivity(model)
    F = np.asarray(model.F, float).copy()  # the sensitivity the new s0 is computed with
    figures: dict[str, Any] = {"retrain": []}
    check = None
    if seen.plus:
        probed = [d for d in dofs if d in seen.plus]
        check = check_sensitivity(
            [model.F] if traced is None else [model.F, traced],
            signals,
            model.noise,
            [dofs.index(d) for d in probed],
            [config.reteach.step_of(d) for d in probed],
            np.array([seen.plus[d] for d in probed]),
            np.array([seen.minus[d] for d in probed]),
            tolerance=config.reteach.sensitivity_tolerance,
            samples=np.array([seen.samples[d] for d in probed]),
        )
        # what the probe saw is the sensitivity at the nominal pose, as the robot stands
        rows = [dofs.index(d) for d in probed]
        F[rows] = np.where(np.isfinite(check.observed), check.observed, F[rows])
        figures["sensitivity_change"] = {
            n: round(float(r), 4) if np.isfinite(r) else None
            for n, r in zip(signals, check.relative, strict=True)
        }
        figures["not_probed"] = check.unprobed
        figures["sensitivity"] = {  # per probed DOF and signal: (seen, trained)
            d: {
                n: [_rounded(o), _rounded(e)]
                for n, o, e in zip(signals, check.observed[k], check.expected[k], strict=True)
            }
            for k, d in enumerate(probed)
        }
    try:
        found = new_nominal(
            F,
            dofs,
            signals,
            model.s0,
            model.noise,
            seen.nominal,
            named=request.signals,
            groups=sensor_groups(config),
            tolerance=config.reteach.shift_tolerance,
            max_condition=config.identification.max_condition,
        )
    except ValueError as exc:
        raise JobFailedError("sensor_failed", f"nominal: {exc}", job="nominal") from None
    figures = {
        "position": request.position,
        "from_version": model.version,
        "signals": signals,
        "shift": [round(float(v), 6) for v in found.shift],
        "retaught": found.retaught,
        "pose_deviation": {
            d: round(float(v), 6) for d, v in zip(dofs, found.pose_deviation, strict=True)
        },
        "reference": found.reference,
        "note": found.note,
        "not_measured": found.missing,
        "probed": bool(seen.plus),
        "sensitivity_from": "the model and its trace" if traced is not None else "the model",
        **figures,
    }
    if check is not None and check.changed:
        figures["retrain"] = check.changed
        raise RetrainNeededError(
            "retrain",
            f"nominal: {'; '.join(check.describe(signals))}: s0 cannot fix that, train "
            "the cell (the model stays as it was)",
            job="nominal",
            figures=figures,
        )
    return found.s0, figures


def _rounded(value: float) -> float | None:
    return round(float(value), 4) if np.isfinite(value) else None


def store_retaught(
    store: ModelStore, model: StoredModel, s0: np.ndarray, figures: dict[str, Any]
) -> StoredModel:
    """The model with its new s0 as a new version; J, F, the quality and the trace kept."""
    changed = [
        f"{n} {d:+.4f}"
        for n, d in zip(figures["signals"], figures["shift"], strict=True)
        if n in figures["retaught"]
    ]
    reason = "nominal re-teach" + (f": s0 of {', '.join(changed)}" if changed else ": no change")
    version = store.save(
        dofs=model.dofs,
        signals=model.signals,
        J=model.J,
        F=model.F,
        s0=s0,
        r0=model.r0,
        noise=model.noise,
        quality=model.quality,
        trace=model.trace,
        config_hash=model.config_hash,
        joint_play=model.joint_play,  # a sensor was swapped, not the robot's gears
        provenance={
            "job": "nominal",
            "reason": reason,
            "from_version": model.version,
            "position": figures["position"],
            "shift": dict(zip(figures["signals"], figures["shift"], strict=True)),
            "pose_deviation": figures["pose_deviation"],
        },
    )
    return store.load(version)


def finish(jobs: Any, s0: np.ndarray, figures: dict[str, Any]) -> dict[str, Any]:
    """Store the new version, use it, leave the nominal state; the job's figures."""
    model = store_retaught(jobs.storage.models, jobs.model, s0, figures)
    jobs.model = model
    set_retrain(jobs, ())
    figures = {**figures, "version": model.version, "reason": model.provenance["reason"]}
    jobs.states.handle("retaught", f"model version {model.version}: {model.provenance['reason']}")
    log.info("nominal re-taught", version=model.version, retaught=figures["retaught"])
    return figures


def failed(jobs: Any, exc: JobFailedError) -> None:
    """A re-teach that found changed sensitivities: corrections wait for a training."""
    if isinstance(exc, RetrainNeededError):
        set_retrain(jobs, exc.figures.get("retrain", ()))
        log.warning("nominal re-teach: signals need a new training", signals=list(jobs.retrain))


# over RSI: the daemon drives -------------------------------------------------------------
def _duration(config: CellConfig, dofs: Sequence[str]) -> float:
    travel = sum(6 * config.reteach.step_of(d) / config.reteach.speed for d in dofs)
    probe = travel * 1.5 + len(dofs) * 3 * (DWELL + STANDSTILL + 1.0)
    return 15.0 + STANDSTILL + (probe if config.reteach.probe else 0.0)


async def run_rsi(jobs: Any, request: NominalRequest) -> dict[str, Any]:
    """The nominal job over RSI for a ``JobRunner`` (``jobs``); its figures."""
    robot, config, model = jobs.link.motion, jobs.config, jobs.model
    dofs = list(model.dofs)
    columns = [DOFS.index(d) for d in dofs]
    watch = Watch(robot, _duration(config, dofs), "nominal", config.control.link_timeout)
    _, pose, _ = robot.pose()
    home = robot.target.copy()
    back = np.asarray(model.r0, float) - np.asarray(pose, float)[columns]
    if np.any(np.abs(back) > POSE_TOLERANCE):  # a correction still holds the robot elsewhere
        home[columns] += back
        envelope = np.asarray(config.control.limits("envelope"))
        if np.any(np.abs(home) > envelope + 1e-9):
            raise JobFailedError(
                "refused", "nominal: the trained nominal pose lies outside the envelope"
            )
        jobs.say(f"nominal: back to the trained nominal pose ({np.round(back, 4).tolist()})")
    robot.move_to(home, config.reteach.speed)
    await settle(robot, watch, NOMINAL_DWELL)
    seen = Measurements()
    seen.nominal, _ = await standstill(jobs.hub, config.C, watch.tick, _rates(config, jobs.hub))
    jobs.say("nominal: s0 measured at the nominal pose", 0.2)
    if config.reteach.probe:
        plan = probe_plan(config, dofs, home)
        for k, (dof, target, label) in enumerate(plan):
            robot.move_to(target, config.reteach.speed)
            await settle(robot, watch, DWELL)
            if dof is not None and label is not None:
                seen.add(
                    dof,
                    label,
                    await standstill(jobs.hub, config.C, watch.tick, _rates(config, jobs.hub)),
                )
                jobs.say(f"nominal: probed {dof} {label}", 0.2 + 0.7 * (k + 1) / len(plan))
    loop = asyncio.get_running_loop()
    s0, figures = await loop.run_in_executor(None, conclude, config, model, request, seen)
    return finish(jobs, s0, figures)


# over 3964R: the robot program drives ------------------------------------------------------
async def _pause() -> None:
    await asyncio.sleep(0.004)


class SerialReteach:
    """One nominal job over 3964R: ``step(pose)`` answers each ``NOMINAL <pose>``."""

    def __init__(self, jobs: Any, request: NominalRequest):
        self.jobs, self.request = jobs, request
        config = jobs.config
        self.plan = (
            probe_plan(config, list(jobs.model.dofs), np.zeros(6)) if config.reteach.probe else []
        )
        self.seen = Measurements()
        self.next = 0

    async def step(self, pose: Any) -> tuple[str, np.ndarray]:
        """("MOVE", offset from the nominal pose) or ("DONE", zeros) with the job done."""
        jobs, config = self.jobs, self.jobs.config
        if self.seen.nominal is None:
            if np.any(np.abs(np.asarray(pose, float)) > POSE_TOLERANCE):
                raise JobFailedError(
                    "refused",
                    f"nominal: the robot stands at {np.round(pose, 4).tolist()}, not at the "
                    "nominal pose (start the program there)",
                )
            await asyncio.sleep(NOMINAL_DWELL)
            self.seen.nominal, _ = await standstill(
                jobs.hub, config.C, _pause, _rates(config, jobs.hub)
            )
            jobs.say("nominal: s0 measured at the nominal pose", 0.2)
        else:
            dof, _, label = self.plan[self.next - 1]
            if label is not None:
                await asyncio.sleep(DWELL)
                self.seen.add(
                    str(dof),
                    label,
                    await standstill(jobs.hub, config.C, _pause, _rates(config, jobs.hub)),
                )
        if self.next < len(self.plan):
            target = self.plan[self.next][1]
            self.next += 1
            return "MOVE", target
        loop = asyncio.get_running_loop()
        s0, figures = await loop.run_in_executor(
            None, conclude, config, jobs.model, self.request, self.seen
        )
        jobs.record("nominal", True, finish(jobs, s0, figures))
        return "DONE", np.zeros(6)
