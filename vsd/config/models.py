"""The cell configuration as frozen, typed pydantic models: strict types (YAML 1.1 reads
``no`` as false and ``1.5`` as a number, so nothing is coerced), unknown keys refused,
NaN and infinity refused, limits on every number. The checks across sections (a signal's
sensor exists, the control signals' combinations, the training inside the envelope …)
are ``CellConfig.problems()``; ``load_config`` runs both and names file and line.
"""

from __future__ import annotations

import ipaddress
import re
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PrivateAttr,
    field_validator,
    model_validator,
)

from vsd.config.combination import parse_combination

DOFS = ("X", "Y", "Z", "A", "B", "C")
ROTATIONS = ("A", "B", "C")
Dof = Literal["X", "Y", "Z", "A", "B", "C"]
# the link's limits when the YAML gives none (mm and degrees; per cycle for the rate)
DEFAULT_ENVELOPE = (5.0,) * 3 + (0.5,) * 3
DEFAULT_RATE = (0.02,) * 3 + (0.002,) * 3
JOB_INPUT = re.compile(r"Tech\.C([1-6])(10|[1-9])")
# the methods that can leave a signal out for one DOF only (thesis 4.5.2)
PAIR_METHODS = ("direct", "ridge", "lasso")
Positive = Annotated[float, Field(gt=0)]
Port = Annotated[int, Field(ge=1, le=65535)]


def _as_tuple(value: Any) -> Any:
    """YAML lists become tuples (frozen); anything else is left for the type to refuse."""
    return tuple(value) if isinstance(value, list) else value


_FROZEN = BeforeValidator(_as_tuple)
Names = Annotated[tuple[str, ...], _FROZEN]
Dofs = Annotated[tuple[Dof, ...], _FROZEN]
Numbers = Annotated[tuple[float, ...], _FROZEN]
Positives = Annotated[tuple[Positive, ...], _FROZEN]
CYCLES = (0.004, 0.012)  # s: IPO_FAST, IPO (floats cannot be a Literal)


def _ipv4(value: str | None) -> str | None:
    if value is not None:
        try:
            ipaddress.IPv4Address(value)
        except ValueError:
            raise ValueError(f"{value!r} is not an IPv4 address") from None
    return value


def _one_host(value: str | None) -> str | None:
    """An address of one machine: 0.0.0.0 (any) and 255.255.255.255 (everyone) are not."""
    if value is not None and value in ("0.0.0.0", "255.255.255.255"):
        raise ValueError(f"{value} is not one host's address: give the machine's own address")
    return value


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class CellSection(Section):
    name: str = Field(description="the cell's name (logs, traces, the robot program's name)")


class RsiLinkConfig(Section):
    """KUKA RSI (Ethernet): the robot sends a telegram every cycle, we answer each."""

    transport: Literal["udp", "tcp"] = "udp"
    host: str = Field(
        "0.0.0.0",
        description="the address the link binds to when there is no pc_address; "
        "not given: the address this PC reaches robot_address from",
    )
    port: Port = 49152
    robot_address: str = Field(description="only this address is answered")
    cycle: float = Field(
        0.012, description="s: IPO_FAST 0.004, IPO 0.012", json_schema_extra={"enum": list(CYCLES)}
    )
    sentype: str = Field("ImFree", description="SENTYPE of the robot's RSI configuration")
    mode: Literal["relative", "absolute"] = "relative"
    element: Literal["RKorr", "AK", "AKorr"] = "RKorr"
    realtime_priority: Annotated[int, Field(ge=1, le=99)] | None = Field(
        50, description="SCHED_FIFO priority of the link process (null: none)"
    )
    cpu: Annotated[int, Field(ge=0)] | None = Field(None, description="the CPU to pin it to")
    job_input: str = Field("Tech.C11", description="the robot's job request, Tech.C<1-6><1-10>")
    position_input: str = Field(
        "Tech.C12", description="the position the job is for (cells with positions), Tech.C…"
    )
    pc_address: str | None = Field(
        None, description="the PC's address the robot sends to (its IP_NUMBER); the link binds it"
    )
    timeout_cycles: Annotated[int, Field(ge=1, le=10000)] = Field(
        100, description="late telegrams the robot tolerates: after that a new RSI session"
    )
    exit_movecorr: bool = Field(True, description="send <Stop>1</Stop> once a job ends")

    _addresses = field_validator("host", "robot_address", "pc_address")(_ipv4)
    _hosts = field_validator("robot_address", "pc_address")(_one_host)

    @field_validator("cycle")
    @classmethod
    def _cycle(cls, value: float) -> float:
        if value not in CYCLES:
            raise ValueError(f"{value!r} is not one of 0.004, 0.012 (IPO_FAST, IPO)")
        return value

    @field_validator("job_input", "position_input")
    @classmethod
    def _job_input(cls, value: str) -> str:
        if not JOB_INPUT.fullmatch(value):
            raise ValueError(
                f"{value!r} is not a technology parameter Tech.C<generator 1-6>"
                "<parameter 1-10> (e.g. Tech.C11, which the robot writes as $TECHPAR_C[1,1])"
            )
        return value


class SerialLinkConfig(Section):
    """3964R over a serial line: the robot program asks, we answer (stop and go)."""

    port: str = Field(description="serial port or pyserial URL")
    baudrate: Annotated[int, Field(ge=300, le=1_000_000)] = 9600
    parity: Literal["N", "E", "O"] = "E"
    stopbits: Literal[1, 2] = 1
    priority: Literal["low", "high"] = "low"
    zvz: Annotated[float, Field(ge=0.001)] = Field(0.22, description="s: character delay time")
    qvz: Annotated[float, Field(ge=0.001)] = Field(2.0, description="s: acknowledgement delay")
    block_wait: Annotated[float, Field(ge=0.001)] = Field(4.0, description="s: reply block wait")


class RobotConfig(Section):
    link: Literal["rsi", "3964r"]
    rsi: RsiLinkConfig | None = Field(None, description="with link: rsi")
    serial: SerialLinkConfig | None = Field(None, description="with link: 3964r")

    @model_validator(mode="before")
    @classmethod
    def _section_of_the_link(cls, data: Any) -> Any:
        # the chosen link's section is validated even when it is missing (its required keys)
        if isinstance(data, dict):
            link = data.get("link")
            key = {"rsi": "rsi", "3964r": "serial"}.get(link) if isinstance(link, str) else None
            if key is not None and data.get(key) is None:
                data = {**data, key: {}}
        return data

    @property
    def settings(self) -> RsiLinkConfig | SerialLinkConfig:
        """The chosen link's own section."""
        chosen = self.rsi if self.link == "rsi" else self.serial
        assert chosen is not None  # the validator above fills it in
        return chosen

    @property
    def streams_targets(self) -> bool:
        """The robot moves while the daemon measures: RSI takes a target every cycle; over
        3964R the robot program stops for each step (stop and go)."""
        return self.link == "rsi"


class _Sensor(Section):
    def settings(self) -> dict[str, Any]:
        """The driver's keyword arguments (everything but the kind)."""
        return self.model_dump(exclude={"kind"})


class OptoNcdtConfig(_Sensor):
    kind: Literal["optoncdt"]
    url: str = Field(description="serial port or pyserial URL")
    model: Literal["ild1402", "ild1320"] = "ild1402"
    measuring_range: Annotated[float, Field(ge=0.1)] = 50.0
    start_of_range: Annotated[float, Field(ge=0.0)] = 0.0
    rate: Annotated[float, Field(ge=1.0)] = Field(1500.0, description="Hz")
    baudrate: Annotated[int, Field(ge=300, le=4_000_000)] = 115200


class GocatorConfig(_Sensor):
    kind: Literal["gocator"]
    host: str
    control_port: Port = 3190
    data_port: Port = 3196
    rate: Annotated[float, Field(ge=1.0)] = Field(500.0, description="Hz")


class GigeConfig(_Sensor):
    kind: Literal["gige"]
    host: str
    port: Port = 3956
    rate: Annotated[float, Field(ge=0.1)] = Field(25.0, description="Hz")
    packet_size: Annotated[int, Field(ge=576, le=9000)] = 1500
    width: Annotated[int, Field(ge=1)] | None = None
    height: Annotated[int, Field(ge=1)] | None = None
    pixel_format: Literal["Mono8", "Mono10", "Mono12", "Mono16", "Mono10p", "Mono12p"] | None = (
        Field(None, description="the camera's PixelFormat (null: as the camera is set)")
    )
    trigger: Literal["free", "software"] = Field(
        "free", description="free: run at the camera's rate; software: a frame when asked"
    )


SensorConfig = Annotated[OptoNcdtConfig | GocatorConfig | GigeConfig, Field(discriminator="kind")]
SENSOR_KINDS = {"optoncdt": OptoNcdtConfig, "gocator": GocatorConfig, "gige": GigeConfig}


class SignalConfig(Section):
    """A signal: an evaluation of one sensor's data; its other keys are the evaluation's
    parameters (``window: 5``), checked against the evaluation."""

    model_config = ConfigDict(extra="allow")
    sensor: str
    evaluation: str
    delay: Annotated[float, Field(ge=0.0, le=1.0)] = Field(
        0.0, description="s between the robot pose and this signal's data (vsd hysteresis)"
    )
    expect: Numbers | None = Field(
        None, description="[low, high]: the range expected at the nominal pose (sensor-test)"
    )

    @field_validator("expect")
    @classmethod
    def _low_high(cls, value: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if value is not None and not (len(value) == 2 and value[0] < value[1]):
            raise ValueError("must be [low, high] with low < high")
        return value

    @property
    def params(self) -> dict[str, Any]:
        """The evaluation's parameters."""
        return dict(self.model_extra or {})


class TrainingConfig(Section):
    range: dict[Dof, Positive] = Field(
        {}, description="half range per DOF (mm, degrees); default 2 mm, 1°"
    )
    speeds: Positives = Field((1.0,), min_length=1, description="one pass per speed")
    dual_speed: Positives | None = Field(
        None, description="[positive-half speed, negative-half speed] (thesis 6.3.3)"
    )
    cycles: Annotated[int, Field(ge=1)] = 1
    nominal_samples: Annotated[int, Field(ge=10)] = 200
    points: Annotated[int, Field(ge=3, le=101)] = Field(
        9, description="stop-and-go positions per DOF (3964R)"
    )
    play_travel: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        0.25,
        description="RSI: the joint play determination's travel past the working point, as a "
        "share of each joint's travel in the training (it must exceed the play's band)",
    )

    @field_validator("dual_speed")
    @classmethod
    def _two(cls, value: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if value is not None and len(value) != 2:
            raise ValueError("must be [positive-half speed, negative-half speed]")
        return value

    def half_range(self, dof: str) -> float:
        return float(self.range.get(dof, 1.0 if dof in ROTATIONS else 2.0))  # type: ignore[call-overload]


class LearnConfig(Section):
    """The Jacobian that learns from production (docs/learning.md): off by default."""

    enabled: bool = Field(False, description="refine J after every converged correction job")
    forgetting: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        0.9, description="weight of a job per later job (memory ~ 1/(1 − φ) jobs)"
    )
    prior_samples: Annotated[float, Field(gt=0.0)] = Field(
        200.0, description="training samples the trained model counts for"
    )
    min_jobs: Annotated[int, Field(ge=2)] = Field(
        3, description="jobs before a candidate (the newest is held out to judge it)"
    )
    trust: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        0.05, description="relative standard error of a changed signal's column to use it"
    )
    change: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        0.05, description="relative change of a signal's column that counts as changed"
    )
    worsening: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        0.25, description="form sensitivity allowed above the trained model's (share)"
    )
    cod_slack: Annotated[float, Field(gt=0.0, le=0.01)] = Field(
        1e-4, description="held-out COD below the current model's that still counts as good"
    )


class IdentificationConfig(Section):
    method: Literal["feature", "weighted", "direct", "ridge", "lasso"] = "lasso"
    cod_drop: Annotated[float, Field(ge=0.0, le=0.9)] = 0.05
    compensate_hysteresis: bool = True
    disable_signals: Names = Field((), description="control signals left out for all DOFs")
    disable: Names = Field(
        (), description="signal:DOF pairs left out (direct, ridge, lasso only), e.g. edge:Y"
    )
    disable_dofs: Dofs = Field((), description="trained DOFs whose column of J is zero")
    min_cod: Annotated[float, Field(ge=0.0, le=1.0)] = 0.95
    max_condition: Annotated[float, Field(ge=1.0)] = 100.0
    learn: LearnConfig = LearnConfig()

    def pairs(self) -> list[tuple[str, str]]:
        return [(p.rpartition(":")[0], p.rpartition(":")[2]) for p in self.disable]


class GainSchedule(Section):
    """An adaptive gain: Kp(x) = far + (near − far)·exp(−x / width), x the largest |Δr|."""

    near: Annotated[float, Field(ge=0.01, le=1.0)] = Field(description="Kp at the target")
    far: Annotated[float, Field(ge=0.01, le=1.0)] = Field(description="Kp far from it")
    width: Positive = Field(description="mm or degrees of error over which Kp goes from near")


class ControlConfig(Section):
    mode: Literal["sync", "async"] | None = Field(
        None,
        description="sync: measure with the robot standing; async: while it moves (RSI "
        "only); default async over RSI, sync over 3964R (stop and go)",
    )
    gain: Annotated[float, Field(ge=0.01, le=1.0)] = 0.5
    gain_schedule: GainSchedule | None = Field(
        None, description="adaptive gain instead of the fixed one: high far, low near"
    )
    tolerance: dict[Dof, Positive] = Field({}, description="per DOF, mm or degrees")
    hold: Annotated[float, Field(ge=0.0)] = Field(0.1, description="s inside the tolerance")
    envelope: dict[Dof, Positive] = Field(
        {}, description="the largest total correction per DOF; default 5 mm, 0.5°"
    )
    rate: dict[Dof, Positive] = Field(
        {}, description="the largest correction per RSI cycle; default 0.02 mm, 0.002°"
    )
    form_deviation_limit: Annotated[float, Field(ge=0.0)] = 0.5
    joint_play: Literal["auto", "off"] = Field(
        "auto",
        description="auto: steps land through the joint play when the model has one (async "
        "and sync; the arm tracked behind the motors); off: the plain step",
    )
    play_share: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        0.75,
        description="share of the determined joint play a step takes up: below 1, so that "
        "a determination that reads the play wide lands short of the target (one more step "
        "the same way) instead of past it (a reversal, and the next one past again)",
    )
    timeout: Annotated[float, Field(ge=0.1)] = Field(10.0, description="s for one control job")
    link_timeout: Annotated[float, Field(ge=0.02, le=5.0)] = Field(
        0.1, description="s: a robot link silent this long fails the job"
    )
    target_timeout: Annotated[float, Field(ge=0.02, le=1.0)] = Field(
        0.1, description="s: a target not refreshed this long is stale (the link holds)"
    )

    def limits(self, key: Literal["envelope", "rate"]) -> tuple[float, ...]:
        """The envelope or the rate for all six DOFs, defaults filled in."""
        given = self.envelope if key == "envelope" else self.rate
        default = DEFAULT_ENVELOPE if key == "envelope" else DEFAULT_RATE
        return tuple(float(given.get(d, f)) for d, f in zip(DOFS, default, strict=True))  # type: ignore[call-overload]


class ReteachConfig(Section):
    """The nominal re-teach after a sensor swap (``vsd ctl nominal``, the robot's nominal
    job): s0 measured again at the nominal pose, J kept."""

    probe: bool = Field(
        True,
        description="move ± step in each trained DOF (inside the envelope, at the rate limit) "
        "and compare the sensitivity with the training's",
    )
    step: Positive = Field(1.0, description="mm: the probe's half step of X, Y, Z")
    step_rotation: Positive = Field(0.2, description="degrees: … of A, B, C")
    speed: Positive = Field(2.0, description="mm/s or °/s of the probe's moves (RSI)")
    shift_tolerance: Positive = Field(
        0.01, description="the smallest change of a signal's s0 reported as changed"
    )
    sensitivity_tolerance: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        0.25, description="a sensitivity this much off the training's needs a new training"
    )

    def step_of(self, dof: str) -> float:
        return self.step_rotation if dof in ROTATIONS else self.step


class DofsConfig(Section):
    train: Dofs = Field(min_length=1, description="the DOFs trained")
    control: Dofs | None = Field(None, min_length=1, description="default: train")

    @property
    def controlled(self) -> tuple[str, ...]:
        return tuple(self.control or self.train)


class StorageConfig(Section):
    directory: str = "/var/lib/vsd"  # StateDirectory=vsd
    keep_traces: Annotated[int, Field(ge=1)] = Field(50, description="training traces kept")
    keep_days: Annotated[float, Field(ge=1.0)] = Field(365.0, description="… none older")


class MetricsConfig(Section):
    address: str = Field("127.0.0.1:9108", description="host:port of the Prometheus endpoint")

    @field_validator("address")
    @classmethod
    def _host_port(cls, value: str) -> str:
        host, _, port = value.rpartition(":")
        if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise ValueError(f"{value!r} is not host:port")
        return value


class OperatorConfig(Section):
    socket: str = "/run/vsd/vsd.sock"  # RuntimeDirectory=vsd
    group: str | None = Field("vsd", description="who may use the socket besides root")


SECTIONS = ("training", "identification", "control", "storage", "metrics", "operator", "reteach")
IMPLICIT_POSITION = "default"  # the one position of a cell without ``positions:``
POSITION_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,31}")
OVERRIDES = ("training", "identification", "control")  # a position's own settings


class PositionConfig(Section):
    """A correction point or part variant: the robot program names it by ``number`` with
    every job; it has its own nominal pose (taught on the robot), training, model and
    control runs. The sections given here replace those keys of the cell's sections."""

    number: Annotated[int, Field(ge=1, le=999)] = Field(
        description="what the robot program sends with each job for this position"
    )
    signals: Names | None = Field(
        None, min_length=1, description="the control signals used here (default: all)"
    )
    dofs: DofsConfig | None = Field(None, description="default: the cell's dofs")
    training: TrainingConfig | None = Field(None, description="keys over the cell's training")
    identification: IdentificationConfig | None = Field(
        None, description="keys over the cell's identification"
    )
    control: ControlConfig | None = Field(None, description="keys over the cell's control")


class CellConfig(Section):
    """One cell: what ``load_config`` returns. Code reads attributes, never string keys."""

    model_config = ConfigDict(title="vsd cell configuration")
    cell: CellSection
    robot: RobotConfig
    sensors: dict[str, SensorConfig]
    signals: dict[str, SignalConfig]
    control_signals: dict[str, str] | None = Field(
        None, description="the matrix C (thesis 3.3): name → combination, e.g. 0.5*a + 0.5*b"
    )
    dofs: DofsConfig
    training: TrainingConfig = TrainingConfig()
    identification: IdentificationConfig = IdentificationConfig()
    control: ControlConfig = ControlConfig()
    reteach: ReteachConfig = ReteachConfig()
    storage: StorageConfig = StorageConfig()
    metrics: MetricsConfig = MetricsConfig()
    operator: OperatorConfig = OperatorConfig()
    positions: dict[str, PositionConfig] | None = Field(
        None,
        min_length=1,
        description="correction points / part variants by name (none: one implicit position)",
    )
    _warnings: tuple[str, ...] = PrivateAttr(())

    @model_validator(mode="before")
    @classmethod
    def _empty_sections(cls, data: Any) -> Any:
        # ``training:`` with nothing under it means the defaults, as an omitted section
        if isinstance(data, dict):
            return {k: ({} if v is None and k in SECTIONS else v) for k, v in data.items()}
        return data

    @field_validator("positions")
    @classmethod
    def _position_names(
        cls, value: dict[str, PositionConfig] | None
    ) -> dict[str, PositionConfig] | None:
        for name in value or {}:
            if not POSITION_NAME.fullmatch(name):
                raise ValueError(
                    f"{name!r} is not a position name (a letter, then letters, digits, _ -)"
                )
        return value

    @property
    def position_names(self) -> tuple[str, ...]:
        """The positions in file order (one implicit one without ``positions:``)."""
        return tuple(self.positions) if self.positions else (IMPLICIT_POSITION,)

    def position_number(self, name: str) -> int:
        return self.positions[name].number if self.positions else 1

    def position_of(self, number: int | None) -> str | None:
        """The position the robot names by ``number`` (None or 0: the first); None when no
        position has that number."""
        if number is None or number == 0:
            return self.position_names[0]
        if not self.positions:
            return IMPLICIT_POSITION if number == 1 else None
        return next((n for n, p in self.positions.items() if p.number == number), None)

    def for_position(self, name: str) -> CellConfig:
        """The configuration one position's jobs run with: the cell's, with the position's
        sections over it and its control signals only (without ``positions:``: itself)."""
        if not self.positions:
            return self
        position = self.positions[name]
        update: dict[str, Any] = {"positions": None}
        for key in OVERRIDES:
            own = getattr(position, key)
            if own is not None:
                given = {k: getattr(own, k) for k in own.model_fields_set}
                update[key] = getattr(self, key).model_copy(update=given)
        if position.dofs is not None:
            update["dofs"] = position.dofs
        if position.signals is not None:
            combos = self.control_signals or {n: n for n in self.signals}
            update["control_signals"] = {n: combos.get(n, n) for n in position.signals}
        return self.model_copy(update=update)

    @property
    def warnings(self) -> tuple[str, ...]:
        """What is allowed but probably a mistake (file:line: key: text), from load_config."""
        return self._warnings

    @property
    def control_signal_names(self) -> tuple[str, ...]:
        return tuple(self.control_signals) if self.control_signals else tuple(self.signals)

    @property
    def C(self) -> np.ndarray:
        """The control-signal matrix (signals × control signals)."""
        names = list(self.signals)
        combos = self.control_signals or {name: name for name in names}
        matrix = np.zeros((len(names), len(combos)))
        for j, expression in enumerate(combos.values()):
            for signal, coefficient in parse_combination(expression, names).items():
                matrix[names.index(signal), j] = coefficient
        matrix.flags.writeable = False
        return matrix

    def with_rsi_port(self, port: int) -> CellConfig:
        """A copy with the RSI port the link bound (``vsd simulate`` binds any free one)."""
        rsi = self.robot.settings
        assert isinstance(rsi, RsiLinkConfig)
        robot = self.robot.model_copy(update={"rsi": rsi.model_copy(update={"port": port})})
        return self.model_copy(update={"robot": robot})

    def with_warnings(self, warnings: list[str]) -> CellConfig:
        self._warnings = tuple(warnings)
        return self


def control_mode(config: CellConfig) -> Literal["sync", "async"]:
    """The control mode a cell's jobs run in, for the config checks and the daemon alike:
    ``control.mode``; when none is given, async over a link that streams targets (RSI) and
    sync over stop and go (3964R: the config check refuses async there). Async is the
    default over RSI since it takes 0.57× sync's time on the same parts with the thesis'
    stop criterion (benchmarks.bench_cell --mode both --stop thesis: docs/control.md).
    Read by attribute, so that the controller's tests may hand it a plain namespace."""
    mode: Literal["sync", "async"] | None = getattr(config.control, "mode", None)
    if mode is not None:
        return mode
    robot = getattr(config, "robot", None)
    return "async" if robot is not None and robot.streams_targets else "sync"
