"""The cell as operators see it: a frozen snapshot the daemon publishes after every change
(a transition, a job's end, a reload, a model taken) and a few times a second for the
counters. Metrics, the operator socket and ``vsd ctl status`` read this, never the
daemon's attributes."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from vsd.daemon.links.base import LinkStatus

SENSOR_COUNTERS = ("samples", "missing", "framing_errors", "reconnects", "lost")


def _frozen(mapping: Mapping[Any, Any]) -> Mapping[Any, Any]:
    return MappingProxyType(dict(mapping))


@dataclass(frozen=True)
class SensorStatus:
    name: str
    health: str
    rate: float
    last_error: str
    counters: Mapping[str, int]  # SENSOR_COUNTERS
    stream: Mapping[str, int]  # a camera's stream accounting (empty for others)

    @classmethod
    def of(cls, driver: Any) -> SensorStatus:
        counters = driver.counters
        stream: dict[str, int] = getattr(driver, "stream_counts", dict)()
        return cls(
            name=driver.name,
            health=str(driver.health),
            rate=float(driver.rate),
            last_error=str(counters.last_error or ""),
            counters=_frozen({k: getattr(counters, k) for k in SENSOR_COUNTERS}),
            stream=_frozen(stream),
        )


@dataclass(frozen=True)
class SignalStatus:
    name: str
    values: int
    missing: int
    delay: float


@dataclass(frozen=True)
class ModelStatus:
    version: int
    dofs: tuple[str, ...]
    quality: Mapping[str, Any]


@dataclass(frozen=True)
class PositionStatus:
    """One position (correction point, part variant): its model and its jobs."""

    name: str
    number: int
    model: ModelStatus | None
    model_problem: str | None
    jobs: Mapping[tuple[str, str], int]  # (job, "ok" | "failed") → count

    def as_json(self) -> dict[str, Any]:
        model = self.model
        return {
            "number": self.number,
            "model": {"version": model.version, "quality": dict(model.quality)} if model else None,
            "model_problem": self.model_problem,
            "jobs": {f"{job} {result}": n for (job, result), n in sorted(self.jobs.items())},
        }


@dataclass(frozen=True)
class CellStatus:
    cell: str
    state: str
    link: LinkStatus
    model: ModelStatus | None
    model_problem: str | None  # why a stored model is not used
    sensors: tuple[SensorStatus, ...]
    signals: tuple[SignalStatus, ...]
    transitions: Mapping[tuple[str, str, str], int]  # (source, trigger, target) → count
    jobs: Mapping[tuple[str, str], int]  # (job, "ok" | "failed") → count
    reloads: Mapping[str, int]  # "applied" | "refused" → count
    last_job: Mapping[str, Any] | None  # the last finished job's JobResult
    needs_training: tuple[str, ...] = ()  # signals a nominal re-teach found changed
    positions: tuple[PositionStatus, ...] = ()  # every position (one without positions:)
    position: str = ""  # the selected one: the running or last job's
    unknown_positions: int = 0  # jobs refused: the robot named no configured position

    def as_json(self) -> dict[str, Any]:
        """The operator socket's ``status`` answer."""
        model = self.model
        link = self.link
        return {
            "cell": self.cell,
            "state": self.state,
            "link": link.kind,
            "link_up": link.up,
            "link_resting": link.resting,
            "link_restarts": link.restarts,
            "link_down_reason": link.down_reason,
            "link_foreign": link.foreign,
            "link_session_moves": link.session_moves,
            "model": {"version": model.version, "quality": dict(model.quality)} if model else None,
            "model_problem": self.model_problem,
            "sensors": {s.name: s.health for s in self.sensors},
            "last_job": dict(self.last_job) if self.last_job is not None else None,
            "needs_training": list(self.needs_training),
            "position": self.position,
            "positions": {p.name: p.as_json() for p in self.positions},
            "unknown_positions": self.unknown_positions,
        }


def snapshot(daemon_parts: Any) -> CellStatus:
    """Build a ``CellStatus`` from the daemon's parts (only the daemon calls this)."""
    d = daemon_parts
    runner, hub, model = d.runner, d.hub, d.runner.model
    return CellStatus(
        cell=d.config.cell.name,
        state=runner.states.state,
        link=d.link.status(),
        model=_model(model),
        model_problem=runner.model_problem,
        sensors=tuple(SensorStatus.of(driver) for driver in d.drivers),
        signals=tuple(
            SignalStatus(
                name,
                hub.rings[name].counters.values,
                hub.rings[name].counters.missing,
                float(hub.delays[name]),
            )
            for name in hub.names
        ),
        transitions=_frozen(runner.transitions),
        jobs=_frozen(runner.job_counts),
        reloads=_frozen(d.reloads),
        last_job=runner.results[-1] if runner.results else None,
        needs_training=tuple(runner.retrain),
        positions=tuple(
            PositionStatus(
                p.name,
                p.number,
                _model(p.model),
                p.model_problem,
                _frozen({k[1:]: n for k, n in runner.position_jobs.items() if k[0] == p.name}),
            )
            for p in runner.positions.values()
        ),
        position=runner.position.name,
        unknown_positions=runner.unknown_positions,
    )


def _model(model: Any) -> ModelStatus | None:
    if model is None:
        return None
    return ModelStatus(model.version, tuple(model.dofs), _frozen(model.quality))
