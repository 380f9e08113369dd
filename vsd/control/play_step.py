"""The arm behind the motors, and a step landed through the joint play (thesis 2.4, 6.4).

The reported pose is motor-side. Per joint (q = M·x: the joint map of a ``JointPlayModel``
applied to the pose of the controlled DOFs) the arm stays put while its motor moves inside
a band of ±h around it and is dragged along at the band's edge otherwise: a play operator,
arm = clip(arm, q − h, q + h). The operator is monotone in its state, so two arms that start
at the two ends of what is possible bound every arm in between along any motor path:
``ArmTracker`` keeps those bounds, fed the motor pose of every telegram.

A step the control law wants is a motion of the **arm**: from where it was when the
sample's data were taken, by δ. To bring joint j's arm to a*, its motor must end at a* + h
when the arm comes from below, at a* − h when it comes from above, and anywhere inside
[a* − h, a* + h] when the arm is there already. The link does not move in a straight line:
it ramps every DOF on its own at its rate limit (``drivers.kuka_rsi.safety``), so the DOFs
arrive one after another and a joint that mixes a short and a long DOF can move one way
and then the other. Between two arrivals the path is linear in every joint, so the
operator needs only those corners; which side each joint's arm comes from at the end
depends on the target, so ``step_through_play`` solves for it by a short fixed-point
iteration (and says when it did not find one: the caller then sends the plain step).

Pure numerics: no I/O, no clock; every input is checked finite.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from vsd.control.joint_play import JointPlayModel

# a share of a joint's band (2·h): an arm target this close to where the arm stands is
# "stay" (the motor ends anywhere inside the band around it, the arm does not move)
EQUAL_SHARE = 1e-4
EQUAL_FLOOR = 1e-12  # joint units: rounding, for a joint without play
# bounds narrower than this share of a joint's band: the arm's position is known
KNOWN_SHARE = 0.01
ROUNDS = 12  # fixed-point rounds for the motor target before giving up
HALVINGS = 30  # of the motor ends of joints whose side flips, between its two ends
NEWTON = 6  # Newton's steps after them
HISTORY = 4096  # telegrams of bounds kept (16 s at 4 ms): far more than a sample's age
# a pose this close to the ramp (in cycles of the rate limit) lies on it. Tight: the
# robot's own interpolation lags the link's ramp when the target changes, and filling in a
# ramp it did not follow put the bounds 4 µm off the arm (a quarter cycle; a simulated
# robot with the link's guard, every telegram seen) where a hundredth keeps them within 0.4
ON_RAMP = 0.01
# a joint left alone keeps at least this share of the step's progress in every DOF whose
# error stays outside the stand band: leaving it cannot stall the loop
KEPT = 0.5


def _finite(values: npt.ArrayLike, size: int, what: str) -> np.ndarray:
    out = np.asarray(values, dtype=float)
    if out.shape != (size,) or not np.all(np.isfinite(out)):
        raise ValueError(f"{what} needs {size} finite values, got {values!r}")
    return out


def equal_within(play: JointPlayModel) -> np.ndarray:
    """Per joint: how close an arm target may be to the arm to count as "no motion"."""
    return np.asarray(np.maximum(EQUAL_SHARE * 2 * play.half_width, EQUAL_FLOOR))


class ArmTracker:
    """Bounds [lo, hi] of each joint's arm position behind its motor, from the motor poses
    of the telegrams (``follow``). Unknown at the start and after ``reset``: the arm may be
    anywhere in its band. A short history answers where the arm was at a sample's instant."""

    def __init__(self, play: JointPlayModel, capacity: int = HISTORY):
        self.play = play
        self._map, self._to_pose = play.joint_map, play.to_pose
        self._half = play.half_width
        n = len(play.dofs)
        self._times = np.full(capacity, np.nan)
        self._motor = np.zeros((capacity, n))  # joint coordinates of the motors
        self._lo = np.zeros((capacity, n))
        self._hi = np.zeros((capacity, n))
        self._count = 0

    @property
    def size(self) -> int:
        return len(self.play.dofs)

    def reset(self) -> None:
        """Forget: the next motor pose starts from an arm anywhere in its band."""
        self._count = 0

    @property
    def started(self) -> bool:
        return self._count > 0

    def follow(
        self,
        t: float,
        x: npt.ArrayLike,
        toward: npt.ArrayLike | None = None,
        rate: npt.ArrayLike | None = None,
    ) -> None:
        """The motors stand at pose ``x`` (controlled DOFs) at ``t``; a telegram not newer
        than the last one is the same seen again. Non-finite input is refused. ``toward``
        and ``rate`` (per cycle): the target the link was ramping to, and its rate limit —
        when ``x`` lies on that ramp from the previous pose, the corners the motors turned
        at in between (telegrams the caller did not see) are followed too."""
        pose = _finite(x, self.size, "a motor pose")
        if not np.isfinite(t):
            raise ValueError(f"a motor pose needs a finite instant, got {t!r}")
        if self._count and t <= self._times[self._slot(self._count - 1)]:
            return
        moved = not self._count or np.any(self._map @ pose != self._motor[self._newest()])
        if moved and self._count and toward is not None and rate is not None:
            target = _finite(toward, self.size, "a target")
            between = _passed_corners(self.motor, pose, target, _rates(rate, self.size))
            t_last = float(self._times[self._slot(self._count - 1)])
            for share, corner in between:
                self._add(t_last + share * (t - t_last), corner)
        self._add(t, pose)

    def _add(self, t: float, pose: np.ndarray) -> None:
        q = self._map @ pose
        low, high = q - self._half, q + self._half
        if self._count:
            last = self._slot(self._count - 1)
            lo, hi = np.clip(self._lo[last], low, high), np.clip(self._hi[last], low, high)
        else:
            lo, hi = low, high
        slot = self._slot(self._count)
        self._times[slot], self._motor[slot], self._lo[slot], self._hi[slot] = t, q, lo, hi
        self._count += 1

    def _slot(self, k: int) -> int:
        return k % len(self._times)

    def _newest(self) -> int:
        if not self._count:
            raise ValueError("the arm tracker has not seen the motors yet")
        return self._slot(self._count - 1)

    @property
    def motor(self) -> np.ndarray:
        """The newest motor pose (controlled DOFs)."""
        return np.asarray(self._to_pose @ self._motor[self._newest()])

    @property
    def motor_joints(self) -> np.ndarray:
        return np.array(self._motor[self._newest()])

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) of every joint's arm now."""
        k = self._newest()
        return np.array(self._lo[k]), np.array(self._hi[k])

    @property
    def known_joints(self) -> np.ndarray:
        lo, hi = self.bounds
        return np.asarray(hi - lo <= KNOWN_SHARE * 2 * self._half)

    @property
    def known(self) -> bool:
        """Every joint's arm is known (its bounds within ``KNOWN_SHARE`` of its band)."""
        return bool(np.all(self.known_joints))

    def joints_now(self) -> np.ndarray:
        """The arm's joint positions now: the middle of the bounds."""
        lo, hi = self.bounds
        return np.asarray((lo + hi) / 2)

    def bounds_at(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(lo, hi) at instant ``t``: between two telegrams the motors moved in a straight
        line; after the newest the robot stood; None before what is kept."""
        if not self._count or not np.isfinite(t):
            return None
        n, cap = self._count, len(self._times)
        order = np.arange(max(0, n - cap), n) % cap
        times = self._times[order]
        if t < times[0]:
            return None
        k = int(np.searchsorted(times, t, side="right")) - 1
        before = order[k]
        if k == len(order) - 1 or times[k] == t:
            return np.array(self._lo[before]), np.array(self._hi[before])
        after = order[k + 1]
        f = (t - times[k]) / (times[k + 1] - times[k])
        q = self._motor[before] + f * (self._motor[after] - self._motor[before])
        low, high = q - self._half, q + self._half
        return np.clip(self._lo[before], low, high), np.clip(self._hi[before], low, high)

    def joints_at(self, t: float) -> np.ndarray | None:
        """The arm's joint positions at ``t`` (the middle of the bounds then)."""
        found = self.bounds_at(t)
        return None if found is None else (found[0] + found[1]) / 2

    def pose_at(self, t: float) -> np.ndarray | None:
        """The arm's pose (controlled DOFs, the motor poses' frame) at ``t``."""
        joints = self.joints_at(t)
        return None if joints is None else np.asarray(self._to_pose @ joints)


def ramp_corners(start: np.ndarray, target: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """The link's way from ``start`` to ``target`` (rows: poses): every DOF moves by its
    ``rate`` a cycle on its own and stops where it arrives. The way is linear between the
    cycles just before and after each arrival, so those cycles' poses (and the start and
    the end) are the only corners a play operator needs."""
    distance = target - start
    cycles = np.abs(distance) / rate
    corners = {0.0}
    for n in cycles[cycles > 0]:
        corners.update((float(np.floor(n)), float(np.ceil(n))))
    ks = np.array(sorted(corners))
    moved = np.clip(distance[None, :], -rate[None, :] * ks[:, None], rate[None, :] * ks[:, None])
    rows = np.asarray(start[None, :] + moved)
    rows[-1] = target  # exactly where it was sent
    return rows


def _passed_corners(
    start: np.ndarray, now: np.ndarray, target: np.ndarray, rate: np.ndarray
) -> list[tuple[float, np.ndarray]]:
    """The corners of the ramp from ``start`` to ``target`` that the motors passed on the
    way to ``now``, each with its share of the way (by cycles): none when ``now`` is not
    on that ramp (another target came, the robot did not follow it)."""
    cycles = float(np.max(np.abs(now - start) / rate))
    corners = ramp_corners(start, target, rate)
    counts = np.max(np.abs(corners - start) / rate, axis=1)
    if cycles <= 0 or not np.any(counts >= cycles):
        return []
    k = int(np.searchsorted(counts, cycles))  # the corner at or after ``now``
    before, after = corners[k - 1], corners[k]
    span = counts[k] - counts[k - 1]
    on_way = before + (after - before) * ((cycles - counts[k - 1]) / span if span else 1.0)
    if np.max(np.abs(on_way - now) / rate) > ON_RAMP:
        return []
    return [(float(c / cycles), corners[j]) for j, c in enumerate(counts[:k]) if 0 < c < cycles]


def arm_along(arm: np.ndarray, motor_path: np.ndarray, half_width: np.ndarray) -> np.ndarray:
    """The arm (joint coordinates) after its motors went through the corners of
    ``motor_path`` (rows, joint coordinates), straight in between."""
    for q in motor_path:
        arm = np.clip(arm, q - half_width, q + half_width)
    return np.asarray(arm)


def landing(
    play: JointPlayModel,
    arm: npt.ArrayLike,
    start: npt.ArrayLike,
    target: npt.ArrayLike,
    rate: npt.ArrayLike,
) -> np.ndarray:
    """Where the arm (joint coordinates ``arm``, its motors at pose ``start``) ends when
    the link ramps the motors to pose ``target`` at ``rate`` per cycle (joint coordinates)."""
    n = len(play.dofs)
    path = ramp_corners(
        _finite(start, n, "a start"), _finite(target, n, "a target"), _rates(rate, n)
    )
    return arm_along(_finite(arm, n, "an arm"), path @ play.joint_map.T, play.half_width)


def _rates(rate: npt.ArrayLike, n: int) -> np.ndarray:
    out = _finite(rate, n, "a rate limit")
    if np.any(out <= 0):
        raise ValueError(f"a rate limit must be > 0 in every DOF, got {out.tolist()}")
    return out


@dataclass(frozen=True)
class PlayStep:
    """``total``: the motor pose to send (the frame of the poses given); ``aim``: where
    the law wants the arm (its pose at the sample's instant plus δ); ``landing``: where the
    arm is predicted to end (both poses of the controlled DOFs); ``landed``: a fixed point
    was found and lands on the aim — False: from ``step_through_play``, ``total`` is the
    plain step x_t + δ; from ``motor_target``, the last attempt (not to be sent)."""

    total: np.ndarray
    aim: np.ndarray
    landing: np.ndarray
    landed: bool
    rounds: int


def _motor_end(
    aim: np.ndarray, arm: np.ndarray, motor: np.ndarray, play: JointPlayModel
) -> np.ndarray:
    """Per joint, where the motor must end for the arm (at ``arm`` before the last stretch
    of the way) to end at ``aim``: past it by h on the side it comes from, or — already
    there — the motor where it is, brought inside the band around the aim."""
    h, equal = play.half_width, equal_within(play)
    stay = np.clip(motor, aim - h, aim + h)
    return np.asarray(
        np.where(aim > arm + equal, aim + h, np.where(aim < arm - equal, aim - h, stay))
    )


@dataclass(frozen=True)
class StandBand:
    """What leaving a reversing joint alone is judged on: ``band``, the stand band per DOF
    (pose units), and ``error``, the law's estimated error at the sample (its step goes
    against it: after the arm moves by Δ the error is ``error + Δ``)."""

    band: np.ndarray
    error: np.ndarray


def _left_alone(
    play: JointPlayModel,
    aim: np.ndarray,
    then: np.ndarray,
    arm: np.ndarray,
    motor: np.ndarray,
    stand: StandBand,
) -> np.ndarray:
    """The aim with the joints that would reverse by less than their share of the stand
    band left where their arms stand — one by one, the least missing first, and each only
    when afterwards every DOF's error is inside the band or still takes ``KEPT`` of the
    step's progress. A joint reverses when its motor is not at the edge that drags the arm
    the way it must go (it would cross the band first); its share: what leaving every such
    joint may miss in every DOF, n joints at the most. Judged on the step's size alone, a
    low gain's step just outside the band was left, and so was every later one."""
    h, equal = play.half_width, equal_within(play)
    wanted = aim - arm
    dragging = np.where(wanted > 0, motor - arm >= h - equal, arm - motor >= h - equal)
    effect = np.abs(play.to_pose)  # DOF i moves by |(M⁻¹)ᵢⱼ| per unit of joint j
    band = stand.band
    with np.errstate(divide="ignore"):
        share = np.min(np.where(effect > 0, band[:, None] / (len(band) * effect), np.inf), axis=0)
    small = np.flatnonzero(~dragging & (np.abs(wanted) < share))
    step = play.to_pose @ (aim - then)
    enough = np.maximum(band, np.abs(stand.error) - KEPT * np.abs(step))
    out = aim.copy()
    for joint in sorted(small, key=lambda j: float(np.max(effect[:, j] / band) * abs(wanted[j]))):
        trial = out.copy()
        trial[joint] = arm[joint]
        if np.all(np.abs(stand.error + play.to_pose @ (trial - then)) <= enough):
            out = trial
    return out


def motor_target(
    play: JointPlayModel,
    arm_then: npt.ArrayLike,
    delta: npt.ArrayLike,
    motor_now: npt.ArrayLike,
    arm_now: npt.ArrayLike,
    rate: npt.ArrayLike,
    leave: StandBand | None = None,
) -> PlayStep:
    """The motor pose that lands the arm at its joints ``arm_then`` (at the sample's
    instant) moved by the pose step ``delta``, from motors at pose ``motor_now`` with the
    arm at joints ``arm_now``, the link ramping at ``rate`` a cycle per DOF. ``leave``
    (pose units per DOF, e.g. the stand band): a joint whose arm would have to reverse by
    so little that leaving it misses the aim by less than that stays where it is — a
    crossing of the whole band for it lands no better than the model knows the play.
    ``landed`` False: the iteration found no motor pose that keeps the side each arm comes
    from."""
    n = len(play.dofs)
    then = _finite(arm_then, n, "the arm at the sample")
    step = _finite(delta, n, "a step")
    start = _finite(motor_now, n, "the motor pose")
    arm = _finite(arm_now, n, "the arm now")
    rates = _rates(rate, n)
    M = play.joint_map
    aim = then + M @ step
    if leave is not None:
        band = StandBand(_finite(leave.band, n, "a band"), _finite(leave.error, n, "an error"))
        aim = _left_alone(play, aim, then, arm, M @ start, band)
    end = _motor_end(aim, arm, M @ start, play)
    tried = [end]
    for rounds in range(1, ROUNDS + 1):
        before, landed = _way(play, arm, start, end, rates)
        again = _motor_end(aim, before, end, play)
        if np.allclose(again, end, rtol=0.0, atol=EQUAL_FLOOR):
            return _verdict(play, aim, end, landed, rounds)
        if len(tried) > 1 and np.allclose(again, tried[-2], rtol=0.0, atol=EQUAL_FLOOR):
            # two ends take turns: the joints that flip come from below with one and from
            # above with the other, so the arm lands on the aim between them
            return _between(play, aim, arm, start, end, again, rates, rounds)
        end = again
        tried.append(end)
    before, landed = _way(play, arm, start, end, rates)
    return _verdict(play, aim, end, landed, ROUNDS, possible=False)


def _way(
    play: JointPlayModel, arm: np.ndarray, start: np.ndarray, end: np.ndarray, rate: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The arm (joints) before the last straight stretch and at the end of the way to
    the motor joints ``end``."""
    M, h = play.joint_map, play.half_width
    path = ramp_corners(start, play.to_pose @ end, rate) @ M.T
    before = arm_along(arm, path[:-1], h)
    return before, arm_along(before, path[-1:], h)


def _verdict(
    play: JointPlayModel,
    aim: np.ndarray,
    end: np.ndarray,
    landed: np.ndarray,
    rounds: int,
    possible: bool = True,
) -> PlayStep:
    ok = possible and bool(np.all(np.abs(landed - aim) <= 2 * equal_within(play)))
    to_pose = play.to_pose
    return PlayStep(to_pose @ end, to_pose @ aim, to_pose @ landed, ok, rounds)


def _between(
    play: JointPlayModel,
    aim: np.ndarray,
    arm: np.ndarray,
    start: np.ndarray,
    one: np.ndarray,
    other: np.ndarray,
    rate: np.ndarray,
    rounds: int,
) -> PlayStep:
    """The motor ends of the joints that differ between ``one`` and ``other`` (the others
    stay) solved for their arms to land on the aim: halved between the two ends (a motor
    that ends higher leaves its arm higher), then — the joints pull on each other, so the
    halving can stop short — Newton's steps, the slopes taken by differences (the landing
    is piecewise linear in the ends)."""
    flips = np.flatnonzero(~np.isclose(one, other, rtol=0.0, atol=EQUAL_FLOOR))
    low, high = np.minimum(one, other)[flips], np.maximum(one, other)[flips]
    bounds = low.copy(), high.copy()
    end = one.copy()
    tries = 0

    def landed_at(ends: np.ndarray) -> np.ndarray:
        nonlocal tries
        tries += 1
        return _way(play, arm, start, ends, rate)[1]

    for _ in range(HALVINGS):
        end[flips] = (low + high) / 2
        error = (landed_at(end) - aim)[flips]
        high = np.where(error > 0, end[flips], high)
        low = np.where(error < 0, end[flips], low)
    nudge = 1e-6 * (bounds[1] - bounds[0])
    for _ in range(NEWTON):
        landed = landed_at(end)
        if np.all(np.abs(landed - aim) <= equal_within(play)):
            return _verdict(play, aim, end, landed, rounds + tries)
        slopes = np.empty((len(flips), len(flips)))
        for k, joint in enumerate(flips):
            moved = end.copy()
            moved[joint] += nudge[k]
            slopes[:, k] = (landed_at(moved) - landed)[flips] / nudge[k]
        try:
            change = np.linalg.solve(slopes, (aim - landed)[flips])
        except np.linalg.LinAlgError:
            break
        end[flips] = np.clip(end[flips] + change, *bounds)
    return _verdict(play, aim, end, landed_at(end), rounds + tries)


def step_through_play(
    tracker: ArmTracker,
    t: float,
    x_t: npt.ArrayLike,
    delta: npt.ArrayLike,
    rate: npt.ArrayLike,
    leave: StandBand | None = None,
) -> PlayStep:
    """The motor pose to send so that the arm lands at its pose at the sample's instant
    ``t`` plus the law's step ``delta``, from the tracker's state now. ``x_t``: the motor
    pose at ``t`` — the plain step x_t + δ is sent when no landing is found (``landed``
    False), when the landing differs from it by more than the band of a joint (what the
    play can explain), or when the tracker does not reach back to ``t``. ``leave``: as for
    ``motor_target``."""
    n = tracker.size
    motor_then = _finite(x_t, n, "the motor pose at the sample")
    step = _finite(delta, n, "a step")
    then = tracker.joints_at(t)
    if then is None:
        plain = motor_then + step
        return PlayStep(plain, plain, plain, False, 0)
    now = tracker.joints_now()
    found = motor_target(tracker.play, then, step, tracker.motor, now, rate, leave)
    plain = motor_then + step
    if found.landed and _within_the_play(tracker.play, found.total, plain):
        return found
    return PlayStep(plain, found.aim, plain, False, found.rounds)


def _within_the_play(play: JointPlayModel, total: np.ndarray, plain: np.ndarray) -> bool:
    """Does the motor pose ``total`` differ from the plain step by at most what the play
    explains — per joint the band (2·h), rounding aside? The arm is within h of its motor
    at the sample and the landing ends each motor within h of the arm's aim."""
    M = play.joint_map
    rounding = 1e-9 * (1.0 + np.abs(M) @ np.abs(plain))
    beyond = np.abs(M @ (total - plain)) - 2 * play.half_width - equal_within(play)
    return bool(np.all(beyond <= rounding))
