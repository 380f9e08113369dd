"""Training runs in the physics model, straight to a trace (no protocols, faster than real
time), with the ground truth beside it.

``python -m simulators.trace OUT.csv [options]`` writes the trace CSV and OUT.truth.json.
A training step of a DOF goes 0 → +amplitude → −amplitude → 0 (``cycles`` times) at one
trace speed; the dual-speed step (thesis 6.3.3) does the positive half at one speed and the
negative half at another. The recorder logs one row per interpolation cycle: the reported
(commanded) pose and each signal from its sensor's newest sample at that moment.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simulators.physics.cell import Cell
from simulators.physics.pose import DOF_NAMES, Pose
from simulators.signals import Signal, evaluate
from vsd.identification.result import json_number, json_vector
from vsd.trace import NOMINAL, Trace
from vsd.trace_csv import atomic_write_text, write_trace

CHUNK = 1.0  # s of rows evaluated at once; the robot history must cover it plus the delay


@dataclass
class SyntheticPlan:
    dofs: tuple = ("X", "Y", "Z")
    amplitude: dict = field(default_factory=dict)  # per DOF; default 2 mm / 0.5 deg
    speeds: tuple = (1.0,)  # one step per speed (mm/s, deg/s for rotations)
    dual_speed: tuple | None = None  # (positive half, negative half) instead of ``speeds``
    cycles: int = 1
    nominal_time: float = 1.0
    settle: float = 0.2  # s of standstill before each step, not recorded

    def __post_init__(self):
        unknown = set(self.dofs) - set(DOF_NAMES)
        if not self.dofs or unknown or len(set(self.dofs)) != len(self.dofs):
            raise ValueError(f"DOFs must be distinct names out of {DOF_NAMES}, got {self.dofs}")
        speeds = self.dual_speed if self.dual_speed is not None else self.speeds
        if not speeds or min(speeds) <= 0:
            raise ValueError("trace speeds must be > 0")
        if self.dual_speed is not None and len(self.dual_speed) != 2:
            raise ValueError("the dual-speed trace needs exactly two speeds")
        if self.cycles < 1 or self.nominal_time <= 0 or self.settle < 0:
            raise ValueError("cycles >= 1, nominal time > 0 and settle >= 0 are required")
        if any(a <= 0 for a in self.amplitude.values()):
            raise ValueError("amplitudes must be > 0")

    def amplitude_of(self, dof: str) -> float:
        return float(self.amplitude.get(dof, 2.0 if dof in "XYZ" else 0.5))

    def moves(self, dof: str) -> list[list[tuple[float, float]]]:
        """Per step, the (target deviation, speed) legs."""
        a = self.amplitude_of(dof)
        if self.dual_speed is not None:
            up, down = self.dual_speed
            return [[(a, up), (0.0, up), (-a, down), (0.0, down)] * self.cycles]
        return [[(a, v), (-a, v), (0.0, v)] * self.cycles for v in self.speeds]


@dataclass
class GroundTruth:
    """What the physics model knows and the trace should reveal."""

    dofs: list[str]
    signals: list[str]
    feature_jacobian: np.ndarray  # m×n at the working point (noise- and play-free)
    s0: np.ndarray
    r0: np.ndarray
    sample_delay: np.ndarray  # per signal, thesis sign: < 0 when the sensor lags the robot;
    # sensor delay plus half a sensor period (the recorder pairs the newest sample)
    H_r0: np.ndarray | None  # m×m mechanical hysteresis from the joint play, as H_s0 J
    H_s0: np.ndarray | None  # m×n
    speeds: list[float]
    play_half_width: np.ndarray | None = None  # per joint-like axis, mm
    joint_map: np.ndarray | None = None  # q = M·Δx

    def H_s(self, speed: float) -> np.ndarray:
        """Predicted hysteresis in signal space at a trace speed (6.7): ΔT_s v + H_s0."""
        dT_s = self.feature_jacobian * self.sample_delay[None, :]
        return dT_s * speed + (0.0 if self.H_s0 is None else self.H_s0)

    def to_json(self) -> dict:
        def matrix(a):
            return None if a is None else [json_vector(row) for row in a]

        return {
            "dofs": self.dofs,
            "signals": self.signals,
            "feature_jacobian": matrix(self.feature_jacobian),
            "s0": json_vector(self.s0),
            "r0": json_vector(self.r0),
            "sample_delay": json_vector(self.sample_delay),
            "H_r0": matrix(self.H_r0),
            "H_s0": matrix(self.H_s0),
            "H_s": {str(v): matrix(self.H_s(v)) for v in self.speeds},
            "speeds": [json_number(v) for v in self.speeds],
            "play": None
            if self.play_half_width is None
            else {
                "half_width": json_vector(self.play_half_width),
                "joint_map": matrix(self.joint_map),
            },
        }


def record_training(
    cell: Cell, signals: list[Signal], plan: SyntheticPlan, progress=None
) -> tuple[Trace, GroundTruth]:
    """Run the plan on the cell (its clock must be a manual one) and record the trace;
    ``progress(text)`` hears of each stage."""
    say = progress or (lambda _text: None)
    robot = cell.robot
    max_delay = max(cell.sensor(s.sensor).delay for s in signals)
    if max_delay + CHUNK + robot.config.cycle >= robot.config.history:
        raise ValueError(
            f"a sensor delay of {max_delay} s needs a robot history > {max_delay + CHUNK} s"
        )
    columns = [DOF_NAMES.index(d) for d in plan.dofs]
    home = robot.home.copy()
    recorder = _Recorder(cell, signals, columns)

    recorder.standstill(None, plan.settle + max_delay)  # until every sensor has sampled
    say("nominal standstill")
    recorder.standstill(NOMINAL, plan.nominal_time)
    for number, dof in enumerate(plan.dofs, 1):
        say(f"DOF {dof} ({number} of {len(plan.dofs)})")
        axis = DOF_NAMES.index(dof)
        for legs in plan.moves(dof):
            recorder.standstill(None, plan.settle)
            recorder.new_step()  # one step per speed, even when they follow each other
            for deviation, speed in legs:
                target = home.copy()
                target[axis] += deviation
                robot.move_to(target, speed)
                recorder.until_rest(dof)
    trace = Trace.from_blocks(
        list(plan.dofs),
        [s.name for s in signals],
        recorder.blocks,
        metadata={
            "cell": "simulated",
            "source": "simulators.trace",
            **{f"unit.{s.name}": _unit(s) for s in signals},
        },
    )
    say("ground truth")
    return trace, ground_truth(cell, signals, plan, trace)


def _unit(signal: Signal) -> str:
    """Camera positions are pixels unless scaled (mm per pixel); the rest are mm."""
    return "px" if signal.evaluation.startswith("hole_") and signal.scale == 1.0 else "mm"


class _Recorder:
    """Collects rows one interpolation cycle at a time and evaluates the sensors chunk-wise."""

    def __init__(self, cell: Cell, signals: list[Signal], columns: list[int]):
        self.cell, self.signals, self.columns = cell, signals, columns
        self.blocks: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = []
        self._continuing = False  # do the next rows extend the last block?

    def new_step(self) -> None:
        self._continuing = False

    def standstill(self, step: str | None, seconds: float) -> None:
        cycle = self.cell.robot.config.cycle
        rows = []
        for _ in range(round(seconds / cycle)):
            rows.append(self._cycle())
            if step is not None and len(rows) * cycle >= CHUNK:
                self._flush(step, rows)
                rows = []
        if step is not None:
            self._flush(step, rows)

    def until_rest(self, step: str) -> None:
        robot, rows = self.cell.robot, []
        while True:
            rows.append(self._cycle())
            if len(rows) * robot.config.cycle >= CHUNK:
                self._flush(step, rows)
                rows = []
            if robot.at_rest:
                break
        self._flush(step, rows)

    def _cycle(self) -> tuple[float, np.ndarray]:
        self.cell.run_for(self.cell.robot.config.cycle)
        robot = self.cell.robot
        return robot.time, robot.reported_pose()

    def _flush(self, step: str, rows) -> None:
        if not rows:
            return
        t = np.array([row[0] for row in rows])
        r = np.array([row[1][self.columns] for row in rows])
        s = np.full((len(t), len(self.signals)), np.nan)
        for sensor_name in dict.fromkeys(sig.sensor for sig in self.signals):
            sensor = self.cell.sensor(sensor_name)
            reading = [i for i, sig in enumerate(self.signals) if sig.sensor == sensor_name]
            ticks = sensor.latest_tick(t)
            usable = sensor.alive(ticks) & (sensor.physical_time(ticks) >= 0)
            unique, back = np.unique(ticks[usable], return_inverse=True)
            if not len(unique):
                continue
            values = evaluate(
                [self.signals[i] for i in reading],
                sensor.kind,
                self.cell.measure(sensor_name, unique),
            )
            for i in reading:
                s[np.flatnonzero(usable), i] = values[self.signals[i].name][back]
        if self._continuing and self.blocks[-1][0] == step:
            last = self.blocks.pop()
            t, r, s = (np.concatenate([a, b]) for a, b in zip(last[1:], (t, r, s), strict=True))
        self.blocks.append((step, t, r, s))
        self._continuing = True


def noise_free_signals(cell: Cell, signals: list[Signal], poses: np.ndarray) -> np.ndarray:
    """Signal values (k×n) with the tool exactly at the given poses (k×6): no noise, no play,
    no delay: the geometry alone."""
    tool = Pose.from_xyzabc_rows(poses)
    out = np.full((len(poses), len(signals)), np.nan)
    for sensor_name in dict.fromkeys(sig.sensor for sig in signals):
        sensor = cell.sensor(sensor_name)
        reading = [i for i, sig in enumerate(signals) if sig.sensor == sensor_name]
        with sensor.quiet():
            samples = sensor._measure(tool @ sensor.mount, cell.work_object)
        values = evaluate([signals[i] for i in reading], sensor.kind, samples)
        for i in reading:
            out[:, i] = values[signals[i].name]
    return out


def sensitivity(
    cell: Cell, signals: list[Signal], dofs, span: dict | float = 0.5, points: int = 21
) -> np.ndarray:
    """The Feature Jacobian of the geometry at the working point (m×n): per DOF, the slope of
    a line through the noise-free signals at ``points`` poses within ±span. A finite
    difference that also averages the quantisation of profile points; over the trained range
    it is the best linear model of the geometry, which is what training should find."""
    home = cell.robot.home
    rows = []
    for dof in dofs:
        h = span.get(dof, 0.5) if isinstance(span, dict) else span
        steps = np.linspace(-h, h, points)
        poses = np.tile(home, (points, 1))
        poses[:, DOF_NAMES.index(dof)] += steps
        values = noise_free_signals(cell, signals, poses)
        row = np.full(values.shape[1], np.nan)
        for j, column in enumerate(values.T):
            seen = np.isfinite(column)  # a signal may lose its feature at the range's end
            if seen.sum() >= 3:
                t = steps[seen] - steps[seen].mean()
                row[j] = t @ (column[seen] - column[seen].mean()) / (t @ t)
        rows.append(row)
    return np.array(rows)


def ground_truth(
    cell: Cell, signals: list[Signal], plan: SyntheticPlan, trace: Trace
) -> GroundTruth:
    F = sensitivity(cell, signals, plan.dofs, {d: plan.amplitude_of(d) for d in plan.dofs}, 41)
    # the recorder takes each sensor's newest sample: on average half a sensor period old
    delays = np.array(
        [-(cell.sensor(s.sensor).delay + 0.5 / cell.sensor(s.sensor).rate) for s in signals]
    )
    play = cell.robot.config.play
    H_r0 = H_s0 = None
    if play is not None:
        full = play.hysteresis()  # 6×6 robot space
        rows = [DOF_NAMES.index(d) for d in plan.dofs]
        F_all = sensitivity(cell, signals, DOF_NAMES)
        H_s0 = full[rows] @ np.nan_to_num(F_all)
        # what the signals can show of it: the play also moves untrained DOFs, and the
        # signals see those moves too (H_r0 = H_s0 J)
        H_r0 = H_s0 @ np.linalg.pinv(np.nan_to_num(F))
    speeds = list(plan.dual_speed if plan.dual_speed is not None else plan.speeds)
    home = cell.robot.home[[DOF_NAMES.index(d) for d in plan.dofs]]
    s0 = noise_free_signals(cell, signals, cell.robot.home[None, :])[0]
    return GroundTruth(
        list(plan.dofs),
        [s.name for s in signals],
        F,
        s0,
        home,
        delays,
        H_r0,
        H_s0,
        [float(v) for v in speeds],
        None if play is None else play.half_width,
        None if play is None else play.joint_map,
    )


# command line ---------------------------------------------------------------------------


def _stage_printer():
    """A line per stage on a terminal (stderr); nothing when stderr is not one."""
    if not sys.stderr.isatty():
        return None
    return lambda text: print(f"simulators.trace: {text} …", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    from simulators.physics.example import example_cell, example_signals
    from simulators.physics.play import JointPlay, typical_joint_map
    from simulators.physics.robot import RobotConfig, SawTooth

    parser = argparse.ArgumentParser(
        prog="python -m simulators.trace",
        description=(
            "Record a training of the built-in simulated cell into a trace CSV, with the ground "
            "truth as JSON beside it."
        ),
    )
    parser.add_argument("out", type=Path, help="trace CSV to write (and OUT.truth.json)")
    parser.add_argument("--dofs", default="X,Y,Z", help="DOFs to train, e.g. X,Y,Z,A")
    parser.add_argument("--amplitude", type=float, help="trace range ± (mm or deg)")
    parser.add_argument(
        "--speed",
        type=float,
        action="append",
        help="trace speed (repeatable: one step per speed), default 1",
    )
    parser.add_argument("--dual-speed", type=float, nargs=2, metavar=("POS", "NEG"))
    parser.add_argument("--cycles", type=int, default=1)
    parser.add_argument("--cycle-time", type=float, default=0.012, choices=(0.004, 0.012))
    parser.add_argument("--noise", type=float, default=1.0, help="scale of sensor noise")
    parser.add_argument("--delay", type=float, default=0.0, help="sensor sample delay, s")
    parser.add_argument("--play", type=float, default=0.0, help="joint play half width, mm")
    parser.add_argument("--repeatability", type=float, default=0.0, help="σ of the pose, mm")
    parser.add_argument("--saw-tooth", type=float, default=0.0, help="amplitude, mm")
    parser.add_argument(
        "--collision",
        type=float,
        metavar="MM",
        help="dz1 collides with the part closer than MM (e.g. 64.5)",
    )
    parser.add_argument(
        "--outliers",
        type=float,
        default=0.0,
        metavar="SHARE",
        help="share of distance samples that are reflections (±0.5 mm)",
    )
    parser.add_argument("--no-camera", action="store_true", help="leave the camera out")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        dofs = tuple(d.strip() for d in args.dofs.split(",") if d.strip())
        amplitude = {d: args.amplitude for d in dofs} if args.amplitude else {}
        plan = SyntheticPlan(
            dofs=dofs,
            amplitude=amplitude,
            speeds=tuple(args.speed or [1.0]),
            dual_speed=tuple(args.dual_speed) if args.dual_speed else None,
            cycles=args.cycles,
        )
        play = JointPlay([args.play] * 6, typical_joint_map()) if args.play else None
        robot = RobotConfig(
            cycle=args.cycle_time,
            play=play,
            seed=args.seed,
            repeatability=(args.repeatability, args.repeatability / 100),
            repeatability_length=20.0,  # a trace shows the error wandering as it moves
            saw_tooth=SawTooth(amplitude=args.saw_tooth) if args.saw_tooth else None,
        )
        cell = example_cell(
            robot=robot,
            seed=args.seed,
            delay=args.delay,
            noise=args.noise,
            camera=not args.no_camera,
        )
        if not 0 <= args.outliers <= 1:
            raise ValueError("--outliers is a share between 0 and 1")
        if args.collision is not None:
            cell.sensor("dz1").contact = args.collision
        for sensor in cell.sensors.values():
            if sensor.kind == "distance":
                sensor.outlier_rate = args.outliers
        signals = example_signals(not args.no_camera)
        trace, truth = record_training(cell, signals, plan, _stage_printer())
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_trace(trace, args.out)
    truth_path = args.out.with_suffix(".truth.json")
    atomic_write_text(truth_path, json.dumps(truth.to_json(), indent=1) + "\n")
    print(f"wrote {args.out} ({len(trace)} rows) and {truth_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
