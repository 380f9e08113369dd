"""The simulated robot: a Cartesian pose that follows commanded corrections with limited
speed and acceleration, once per interpolation cycle, with joint play, repeatability noise
and an optional saw-tooth disturbance between the commanded and the true pose.

The reported pose is the commanded one (motor-side encoders); sensors see the true one.
Positions are X Y Z A B C: mm and degrees, absolute in the robot's base frame. A history of
both poses lets a sensor with a sample delay look at the past.

The axis positions (RSI's AIPos, degrees) are motor-side too, and linear near the working
point: nominal angles plus ``AXIS_SCALE`` times the joint map applied to the commanded
deviation from home — the same joint map the play acts in, so the play a joint shows is the
play of that joint's axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from simulators.physics.motion import Trapezoid
from simulators.physics.play import JointPlay, typical_joint_map
from simulators.physics.pose import Pose

INTERPOLATION_CYCLES = (0.004, 0.012)  # KUKA RSI: IPO_FAST and IPO
# the axis angles (A1…A6, degrees) at the working point: a KR reaching forward over a table
NOMINAL_AXES = (0.0, -90.0, 90.0, 0.0, 90.0, 0.0)
# degrees of axis per joint-like unit: the arm rows of the joint map (base, shoulder,
# elbow) are mm at a lever of about 1 m (180/(π·1000) °/mm); the wrist rows are degrees
AXIS_SCALE = (180.0 / (math.pi * 1000.0),) * 3 + (1.0,) * 3


@dataclass(frozen=True)
class SawTooth:
    """A saw-like disturbance of an outstretched arm (thesis Fig. 4.2 e): while joint-like
    axis ``joint`` travels, the true pose is pushed along ``direction`` by a saw tooth of
    ``amplitude`` repeating every ``pitch`` of that axis' travel."""

    joint: int = 0
    pitch: float = 0.5
    amplitude: float = 0.02
    direction: tuple = (0.0, 1.0, 0.0, 0.0, 0.0, 0.0)

    def offset(self, joint_position: float) -> np.ndarray:
        phase = joint_position / self.pitch - np.floor(joint_position / self.pitch)
        return self.amplitude * (phase - 0.5) * np.asarray(self.direction, float)


@dataclass
class RobotConfig:
    home: tuple = (1200.0, -350.0, 900.0, 0.0, 0.0, 0.0)  # the working point
    cycle: float = 0.012
    max_speed: tuple = (250.0, 250.0, 250.0, 30.0, 30.0, 30.0)  # mm/s, deg/s
    max_acceleration: tuple = (1000.0, 1000.0, 1000.0, 100.0, 100.0, 100.0)
    play: JointPlay | None = None
    # the joint map (6×6: joint-like axes per X Y Z A B C) of a robot without play (None:
    # ``typical_joint_map``); a robot with play has the play's, and this must agree with it
    joint_map: tuple | None = None
    repeatability: tuple = (0.0, 0.0)  # σ of the true pose: mm, degrees
    # Repeatability (σ above) is the spread of the pose a robot reaches when it comes back
    # from far away: ``reposition`` draws a new error (a new part's approach). Over short
    # moves a robot is as exact as its play allows, so by default the error stays; a finite
    # length (mm or ° of travel) renews it gradually along the way instead.
    repeatability_length: float = math.inf
    saw_tooth: SawTooth | None = None
    history: float = 10.0  # s of poses kept for delayed sensor samples
    seed: int | None = None

    def __post_init__(self):
        if self.cycle <= 0:
            raise ValueError("the interpolation cycle must be > 0")
        for name in ("home", "max_speed", "max_acceleration"):
            if len(getattr(self, name)) != 6:
                raise ValueError(f"{name} needs six values (X Y Z A B C)")
        if min(self.max_speed) <= 0 or min(self.max_acceleration) <= 0:
            raise ValueError("speed and acceleration limits must be > 0")
        if self.joint_map is not None:
            given = np.asarray(self.joint_map, float)
            if given.shape != (6, 6) or not np.all(np.isfinite(given)):
                raise ValueError("the joint map needs 6×6 finite values")
            if self.play is not None and not np.array_equal(given, self.play.joint_map):
                raise ValueError("the joint map differs from the play's (one robot, one map)")

    def kinematics(self) -> np.ndarray:
        """The joint map the axes move by: the play's, else the configured or typical one."""
        if self.play is not None:
            return self.play.joint_map
        if self.joint_map is not None:
            return np.asarray(self.joint_map, float)
        return typical_joint_map()


class SimulatedRobot:
    def __init__(self, config: RobotConfig | None = None, start_time: float = 0.0):
        self.config = config = config or RobotConfig()
        self.home = np.asarray(config.home, float)
        self._rng = np.random.default_rng(config.seed)
        self.time = start_time
        self.commanded = self.home.copy()
        self.velocity = np.zeros(6)
        self.target = self.home.copy()
        self.speed_limit = np.asarray(config.max_speed, float)
        self._accel = np.asarray(config.max_acceleration, float)
        self._repeat = np.zeros(6)
        self._last_commanded = self.home.copy()
        self._joint_map = config.kinematics()
        if config.play is not None:
            config.play.reset(np.zeros(6))
        self.true = self._true_pose()
        size = int(np.ceil(config.history / config.cycle)) + 2
        self._times = np.full(size, -np.inf)
        self._commanded_hist = np.zeros((size, 6))
        self._true_hist = np.zeros((size, 6))
        self._count = 0
        self._remember()

    # commands ---------------------------------------------------------------------------
    def move_to(self, pose, speed=None) -> None:
        """Head for an absolute pose (6 values) at up to ``speed`` per axis (default: the
        configured maximum; a scalar applies to every axis, capped by the maximum)."""
        self.target = self._checked(pose)
        limit = np.asarray(self.config.max_speed, float)
        self.speed_limit = (
            limit
            if speed is None
            else np.minimum(limit, np.broadcast_to(np.asarray(speed, float), (6,)))
        )
        self._accel = np.asarray(self.config.max_acceleration, float)

    def ptp_to(self, pose) -> None:
        """Head for an absolute pose as a PTP motion does: the slowest axis runs its own
        trapezoid and every other axis the same profile scaled to its distance, so that all
        start and arrive together and each joint moves one way (the joint map is linear).
        From a standstill; the next ``move_to`` restores the axes' own limits."""
        target = self._checked(pose)
        distance = np.abs(target - self.commanded)
        limit = np.asarray(self.config.max_speed, float)
        accel = np.asarray(self.config.max_acceleration, float)
        self.target = target
        moves = zip(distance, limit, accel, strict=True)
        lead = int(np.argmax([Trapezoid(d, v, a).duration for d, v, a in moves]))
        if distance[lead] == 0:
            self.speed_limit, self._accel = limit, accel
            return
        share = distance / distance[lead]
        # never past an axis' own limits (mixed units); an axis that does not move keeps them
        self.speed_limit = np.where(share > 0, np.minimum(limit, limit[lead] * share), limit)
        self._accel = np.where(share > 0, np.minimum(accel, accel[lead] * share), accel)

    def correct(self, increment) -> None:
        """Add a relative correction to the target (RSI relative mode)."""
        self.target = self.target + self._checked(increment)

    def stop(self) -> None:
        """Brake to a standstill where the ramps allow."""
        braking = self.velocity * np.abs(self.velocity) / (2 * self._accel)
        self.target = self.commanded + braking

    @staticmethod
    def _checked(values) -> np.ndarray:
        out = np.asarray(values, float)
        if out.shape != (6,) or not np.all(np.isfinite(out)):
            raise ValueError(f"a pose needs six finite values, got {values!r}")
        return out

    # time -------------------------------------------------------------------------------
    def advance_to(self, t: float) -> None:
        """Run interpolation cycles until the next one would be later than ``t``."""
        while self.time + self.config.cycle <= t + 1e-12:
            self.step()

    def step(self) -> None:
        """One interpolation cycle: per axis, accelerate towards the target, never faster
        than the speed limit and never so fast that the ramp down would overshoot."""
        dt = self.config.cycle
        error = self.target - self.commanded
        # the fastest speed from which braking by accel·dt per cycle stops within |error|:
        # n cycles of braking cover accel·dt²·n(n+1)/2
        braking_steps = (np.sqrt(1 + 8 * np.abs(error) / (self._accel * dt * dt)) - 1) / 2
        stopping_speed = braking_steps * self._accel * dt
        wanted = np.sign(error) * np.minimum(self.speed_limit, stopping_speed)
        speed = self.velocity + np.clip(wanted - self.velocity, -self._accel * dt, self._accel * dt)
        move = speed * dt
        # arrive when this cycle reaches the target at a speed the ramp can take to zero
        arrive = (np.abs(move) >= np.abs(error)) & (np.abs(speed) <= 2 * self._accel * dt)
        move = np.where(arrive, error, move)
        self.velocity = np.where(arrive, 0.0, speed)
        self._last_commanded = self.commanded
        self.commanded = self.commanded + move
        self.time += dt
        self.true = self._true_pose()
        self._remember()

    def _true_pose(self) -> np.ndarray:
        cfg = self.config
        deviation = self.commanded - self.home
        true = deviation if cfg.play is None else cfg.play.follow(deviation)
        if cfg.saw_tooth is not None:
            joint = (cfg.play.joint_map if cfg.play else np.eye(6))[cfg.saw_tooth.joint]
            true = true + cfg.saw_tooth.offset(float(joint @ deviation))
        sigma_mm, sigma_deg = cfg.repeatability
        if sigma_mm or sigma_deg:
            # an Ornstein–Uhlenbeck process over the way travelled (not over time): the
            # configured σ, renewed over repeatability_length of travel
            travelled = float(np.abs(self.commanded - self._last_commanded).max())
            if travelled and math.isfinite(cfg.repeatability_length):
                keep = np.exp(-travelled / cfg.repeatability_length)
                self._repeat = keep * self._repeat + np.sqrt(1 - keep * keep) * self._sigma() * (
                    self._rng.standard_normal(6)
                )
            true = true + self._repeat
        return self.home + true

    def _sigma(self) -> np.ndarray:
        sigma_mm, sigma_deg = self.config.repeatability
        return np.array([sigma_mm] * 3 + [sigma_deg] * 3)

    def reposition(self) -> None:
        """The robot has been elsewhere and came back (a new part's approach): a fresh
        repeatability error of the full σ."""
        self._repeat = self._sigma() * self._rng.standard_normal(6)
        self.true = self._true_pose()
        self._true_hist[(self._count - 1) % len(self._times)] = self.true  # from now on

    def _remember(self) -> None:
        i = self._count % len(self._times)
        self._times[i] = self.time
        self._commanded_hist[i] = self.commanded
        self._true_hist[i] = self.true
        self._count += 1

    # state ------------------------------------------------------------------------------
    @property
    def at_rest(self) -> bool:
        return bool(np.all(self.velocity == 0) and np.all(self.commanded == self.target))

    def reported_pose(self) -> np.ndarray:
        """What the controller reports: the commanded (motor-side) pose."""
        return self.commanded.copy()

    def axis_positions(self) -> np.ndarray:
        """What the controller reports as AIPos: the motor-side axis angles (degrees)."""
        return self.axes_at(self.commanded)

    def axes_at(self, pose) -> np.ndarray:
        """The motor-side axis angles (degrees) at a commanded pose (X Y Z A B C)."""
        deviation = self._checked(pose) - self.home
        return np.asarray(NOMINAL_AXES) + np.asarray(AXIS_SCALE) * (self._joint_map @ deviation)

    def true_poses_at(self, times) -> np.ndarray:
        """True poses (k×6) at past moments, interpolated between cycles. Moments before the
        kept history are an error: a sensor delay longer than the history is misconfigured."""
        return self._history_at(self._true_hist, times)

    def _history_at(self, values: np.ndarray, times) -> np.ndarray:
        times = np.atleast_1d(np.asarray(times, float))
        order = np.argsort(self._times)
        kept_t, kept_v = self._times[order], values[order]
        valid = np.isfinite(kept_t)
        kept_t, kept_v = kept_t[valid], kept_v[valid]
        if times.size and times.min() < kept_t[0] - 1e-9:
            raise ValueError(
                f"pose at t={times.min():.4f} s is older than the robot history "
                f"(from {kept_t[0]:.4f} s)"
            )
        return np.stack([np.interp(times, kept_t, kept_v[:, i]) for i in range(6)], axis=1)

    def true_tool_poses_at(self, times) -> Pose:
        return Pose.from_xyzabc_rows(self.true_poses_at(times))
