"""Asynchronous control over RSI (thesis 7.1–7.2): measure while the robot moves.

The sync loop waits for the robot to stand before each measurement. Here every new
control-signal sample (its time is when the data was taken: the hub already shifted it by
the signal's delay) is paired with the pose the robot had at that instant, looked up in the
IPOC-timed poses recorded every look, and the new target is that pose plus the control
law's step (Kp·Jᵀ Δs, rotations along the great circle as in sync). So the loop does not
re-apply what the robot executed during the sensor delay. The link keeps streaming the
buffered target every cycle at the rate limit. The stop criterion is judged only on
samples taken while the robot stood (nearly) still; a "converged" decision is then
confirmed by the sync path's settled, clean measurement, so DONE means the same in both
modes.
"""

from __future__ import annotations

import time
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from vsd.control.hold import StandingHold, moves
from vsd.daemon.jobs import MIN_VALUES, control_signals, settle

if TYPE_CHECKING:  # control.py imports this module
    from vsd.daemon.control import Controller

MODES = ("sync", "async")
STILL_POSE = 1e-4  # mm or °: pose change across a sample's window that still counts as standing
HISTORY = 4096  # poses kept: 16 s at one look per 4 ms, far more than any sensor delay
# s of the job's own, unstalled looking without a value at a sample's instant: the signal
# has failed. Longer than a laser's standing wait (jobs.FreshWait): a healthy driver on a
# loaded machine delivers its backlog in bursts (0.4 s apart seen at load 15 on 2 cores), and
# while a sample waits the loop decides nothing (the robot ends the step decided on fresh data
# and stands).
SIGNAL_WAIT = 1.0
# × the tolerance: a moving sample whose estimate is within this is not decided on. Pairing
# a moving sample with the reported (motor-side) pose is exact only while the arm follows
# it; joint play lets the arm stay behind by up to the play when the motion reverses, and
# near the target — errors of the order of the play — a decision on such a sample sends the
# robot back and forth through the play. Measured on the simulated cell (play 0.05 mm) at a
# load of 11-13: the commanded pose crept 80 µm over 1.7 s, 8 µm a sample, while the
# estimated error stayed at 12 µm.
NEAR = 5.0
# s the robot has stood (per the RSI pose stream) before its data count as a standing
# robot's: sync's STILL, the wait before its settled measurement
SETTLE = 0.02


class PoseHistory:
    """The robot's executed correction (controlled DOFs) at each telegram's instant, to look
    the pose up at a sample's time. The correction is the reported pose's change since a
    standstill at a known total correction (RIst and RKorr share the base frame)."""

    def __init__(self, t0: float, pose0: np.ndarray, total0: np.ndarray, capacity: int = HISTORY):
        self.offset = np.asarray(total0, float) - np.asarray(pose0, float)
        self.times = np.full(capacity, np.nan)
        self.poses = np.full((capacity, len(self.offset)), np.nan)
        self.count = 0
        self.add(t0, pose0)

    def add(self, t: float, pose: np.ndarray) -> None:
        if self.count and t <= self.times[(self.count - 1) % len(self.times)]:
            return  # the same telegram seen again
        if not np.all(np.isfinite(pose)) or not np.isfinite(t):
            return
        slot = self.count % len(self.times)
        self.times[slot], self.poses[slot] = t, np.asarray(pose, float) + self.offset
        self.count += 1

    def _ordered(self) -> tuple[np.ndarray, np.ndarray]:
        n, cap = self.count, len(self.times)
        if n <= cap:
            return self.times[:n], self.poses[:n]
        order = np.r_[n % cap : cap, 0 : n % cap]
        return self.times[order], self.poses[order]

    def at(self, t: float) -> np.ndarray | None:
        """The executed correction at ``t`` (interpolated; the newest after the newest
        telegram); None when ``t`` is older than what is kept."""
        times, poses = self._ordered()
        if t < times[0]:
            return None
        k = int(np.searchsorted(times, t))
        if k >= len(times):
            return np.array(poses[-1])
        if times[k] == t or k == 0:
            return np.array(poses[k])
        f = (t - times[k - 1]) / (times[k] - times[k - 1])
        return np.asarray(poses[k - 1] + f * (poses[k] - poses[k - 1]))

    def stood_since(self) -> float:
        """The instant since which the pose has not changed (by more than ``STILL_POSE``):
        ``still_since`` the newest telegram, the oldest one kept when it never moved."""
        times, _ = self._ordered()
        return max(self.still_since(float(times[-1])), float(times[0]))

    def still_since(self, t: float) -> float:
        """The first telegram's instant from which the pose stayed, up to ``t``, within
        ``STILL_POSE`` of the pose at ``t`` (the robot has stood since: the end of its last
        motion); −inf when that is not all kept, ``t`` when it moved right up to it."""
        here = self.at(t)
        if here is None:
            return -np.inf
        times, poses = self._ordered()
        upto = times <= t
        times, poses = times[upto], poses[upto]
        moved = np.flatnonzero(np.abs(poses - here).max(axis=1) > STILL_POSE)
        if not len(moved):
            return -np.inf  # stood over all that is kept
        return float(times[moved[-1] + 1]) if moved[-1] + 1 < len(times) else t

    def spread(self, begin: float, end: float) -> float:
        """Largest pose change over [begin, end] (inf when that is not all kept)."""
        first, last = self.at(begin), self.at(end)
        if first is None or last is None:
            return float("inf")
        times, poses = self._ordered()
        inside = poses[(times >= begin) & (times <= end)]
        every = np.vstack([first, last, inside]) if len(inside) else np.vstack([first, last])
        return float(np.max(every.max(axis=0) - every.min(axis=0)))


@dataclass(frozen=True)
class AsyncSample:
    t: float  # when the data was taken (the slowest live signal's newest value)
    begin: float  # the previous sample's instant: this one's window is (begin, t]
    s: np.ndarray  # control signals (NaN: failed)
    still: bool  # the robot stood over the whole window


def next_sample(
    hub: Any,
    C: np.ndarray,
    history: PoseHistory,
    after: float,
    now: float,
    opened: float,
    failed: Collection[str] = (),
    wait: float | None = None,
    pace: Collection[str] = (),
) -> AsyncSample | None:
    """The newest control-signal sample taken after ``after``, or None while a signal has
    nothing newer. A signal is failed (NaN) only when it brought no valid value within
    ``wait`` (default ``SIGNAL_WAIT``) of this job's looking (``opened``: when the wait for
    this sample began, or the loop's last stall: data queued meanwhile are not missing); one
    failed already (``failed``: hub names) is not waited for until it is back. Every other
    signal has data after the instant, so it has a value there: standing, its mean over the
    window (sensor noise averaged as in sync); moving, or with no value inside the window
    (a burst stamped around it), its valid values interpolated at the one instant.

    ``pace`` (hub names, ``pacing_signals``): the instant is their newest value's — a
    camera's frame — once every other live signal has passed it (for at most ``wait``), so
    that a frame that arrives before a fast sensor's next value is not interpolated between
    two frames at that sensor's newest instant."""
    wait = SIGNAL_WAIT if wait is None else wait
    values, times, _ = hub.latest(now, np.inf)
    newer = np.isfinite(values) & (times > after)
    waited = np.array([name in failed for name in hub.names]) & ~newer
    if not newer.any() or (not np.all(newer | waited) and now - opened <= wait):
        return None
    live = newer
    t = float(times[live].min())
    pacing = live & np.array([name in pace for name in hub.names], bool)
    if pacing.any():
        frame = float(times[pacing].min())
        if not np.any(live & (times < frame)):
            t = frame
        elif now - opened <= wait:
            return None  # a faster signal has not passed the frame yet
    begin = after if np.isfinite(after) else t
    still = history.spread(begin, t) <= STILL_POSE
    if not still:
        # the robot stopped inside the window: its data from the stop plus SETTLE on saw a
        # standing robot; the sample is a standing one over that part of its window, so the
        # hold starts with it instead of the next sample
        rest = history.still_since(t) + SETTLE
        if begin < rest < t and history.spread(rest, t) <= STILL_POSE:
            begin, still = rest, True
    at_t = _valid_at(hub, t)
    sensor = _window_means(hub, begin, t) if still and t > begin else at_t
    sensor = np.where(np.isfinite(sensor), sensor, at_t)
    sensor = np.where(live, sensor, np.nan)
    return AsyncSample(t, begin, control_signals(sensor, C), still)


def pacing_signals(
    names: Sequence[str], rates: npt.ArrayLike, failed: Collection[str] = ()
) -> set[str]:
    """The hub signals whose values set the samples' instants: those of the slowest
    configured rate (a camera's) among the ones not failed; none when no rate is known."""
    rates = np.asarray(rates, float)
    known = np.isfinite(rates) & (rates > 0) & np.array([n not in failed for n in names], bool)
    if not known.any():
        return set()
    slowest = float(rates[known].min())
    return {n for n, r, k in zip(names, rates, known, strict=True) if k and r <= slowest}


def hold_signals(
    hub: Any, C: np.ndarray, begin: float, end: float, failed: Collection[str] = ()
) -> np.ndarray | None:
    """The confirming measurement of a met hold: control signals from each signal's mean
    over the hold's data (begin, end] — a robot that stood over all of it, in windows each
    found clean — as sync's settled measurement takes them: at least ``MIN_VALUES`` valid
    values of every signal not failed already (``failed``: hub names, NaN); None while one
    has fewer (the hold goes on until it has)."""
    sensor = np.full(len(hub.names), np.nan)
    for k, name in enumerate(hub.names):
        if name in failed:
            continue
        chosen = _window_values(hub, name, begin, end)
        if len(chosen) < MIN_VALUES:
            return None
        sensor[k] = float(np.mean(chosen))
    return control_signals(sensor, C)


def _valid_at(hub: Any, t: float) -> np.ndarray:
    """Every signal at ``t``, interpolated between its valid values (an invalid value next
    to the instant does not make a live signal missing); NaN outside what is kept."""
    out = np.full(len(hub.names), np.nan)
    for k, name in enumerate(hub.names):
        times, values = hub.rings[name].ordered()
        valid = np.isfinite(values)
        times, values = times[valid], values[valid]
        if len(times) and times[0] <= t <= times[-1]:
            out[k] = float(np.interp(t, times, values))
    return out


def _window_values(hub: Any, name: str, begin: float, end: float) -> np.ndarray:
    """A signal's valid values of (begin, end]."""
    times, values = hub.rings[name].ordered()
    return np.asarray(values[(times > begin) & (times <= end) & np.isfinite(values)])


def _window_means(hub: Any, begin: float, end: float) -> np.ndarray:
    out = np.full(len(hub.names), np.nan)
    for k, name in enumerate(hub.names):
        chosen = _window_values(hub, name, begin, end)
        if len(chosen):
            out[k] = float(np.mean(chosen))
    return out


async def run_async(controller: Controller) -> dict[str, Any]:
    """``Controller.run`` in async mode: the same decisions, checks and result. The stop
    criterion is judged on contiguous standing samples (``vsd.control.hold``); near the
    target a sample moves the robot only outside the stand band, so the robot comes to
    rest and the hold can run; a met hold is confirmed by its own data (the robot stood
    over all of it), whose signals decide the next step when they do not confirm."""
    from vsd.daemon.control import STILL, Looks
    from vsd.daemon.jobs import Watch

    c, robot = controller, controller.robot
    started = time.monotonic()
    looks = Looks(Watch(robot, c.timeout, "control", c.link_timeout), robot)
    c.law.total = robot.target[c.axes].copy()
    await settle(robot, looks, STILL)  # the reference: a standing robot at a known total
    t0, pose0, _ = robot.pose()
    history = PoseHistory(t0, pose0[c.axes], robot.target[c.axes])
    c.follow_arm(t0, pose0)  # from where the previous job and the move since left it
    c.arm_frame = history.offset
    c.landings["known at start"] = c.arm_known()
    hold = StandingHold(c.law.settings.hold)
    after = opened = time.monotonic()  # samples of data taken from now on
    hiccups = stalls = looks.hiccups
    sent = -np.inf  # when the last step was sent
    steps = 0
    c.mark("reference", data=round(t0 - c.started, 4))

    c.hold_restarts = hold.restarts  # reported with the result: why holds restarted
    while True:
        await looks.tick()
        if looks.hiccups != stalls:  # the loop stalled: what the drivers queued is not missing
            stalls, opened = looks.hiccups, time.monotonic()
        t, pose, _ = robot.pose()
        history.add(t, pose[c.axes])
        c.follow_arm(t, pose)
        failed = _failed_hub_signals(c)
        pace = pacing_signals(c.hub.names, c.rates, failed)
        sample = next_sample(
            c.hub, c.C, history, after, time.monotonic(), opened, failed, pace=pace
        )
        if sample is None:
            continue
        after, opened = sample.t, time.monotonic()
        c.mark(
            "sample",
            data=round(sample.t - c.started, 4),
            begin=round(sample.begin - c.started, 4),
            still=sample.still,
        )
        if looks.hiccups != hiccups or c._backlog(sample.begin):
            hiccups = looks.hiccups  # a stall: this window's data are not to be trusted
            c.remeasured += 1
            hold.restart("stall")
            continue
        at = history.at(sample.t)
        if at is None:
            continue
        failed_before = set(c.failed)
        if not sample.still and not c.form_fits(sample.s):
            c.remeasured += 1  # a timing error of a moving robot's sample: not decided on
            hold.restart("moving")
            continue
        step = c.decide(sample.s, at, judge_hold=False)
        if not sample.still and not moves(step.error, c.law.tolerance, NEAR):
            # near the target a moving sample is not decided on: the robot ends its step
            # and the standing samples decide (see NEAR)
            c.stand_here(step, record=False)
            hold.restart("moving")
            continue
        if c.failed != failed_before:
            hold.restart("re-derived")  # the samples before saw other signals
        inside = c.law.inside(step.error)
        c.mark(
            "judged",
            inside=inside,
            moves=moves(step.error, c.law.tolerance),
            error=float(np.max(np.abs(step.error))),
        )
        # data from before the last step sent are of a standstill the robot has left (a
        # late frame received after the step): they do not hold
        met = hold.feed(sample.begin, sample.t, sample.still and sample.t >= sent, inside)
        # the confirming measurement: the hold's own data (the robot stood over all of it,
        # every window clean), with enough values of every signal; the hold goes on until
        s = (
            None
            if not met or hold.since is None
            else (hold_signals(c.hub, c.C, hold.since, sample.t, failed))
        )
        if s is not None:
            c.stand_here(step)  # the converged decision: the robot stays where it stands
            c.mark(
                "hold met",
                since=round(float(hold.since or 0) - c.started, 4),
                stood=round(history.stood_since() - c.started, 4),
            )
            confirmed = c._confirmed(s, set(c.failed))
            c.mark("confirmed" if confirmed is not None else "not confirmed")
            if confirmed is not None:
                done = replace(step, converged=True, total=c.law.total.copy())
                return c.result(done, steps, started, confirmed)
            hold.restart("not confirmed")
            step = c.decide(s, at, judge_hold=False)  # the robot stood at ``at`` meanwhile
        if not moves(step.error, c.law.tolerance):
            c.stand_here(step, record=False)  # inside the stand band: the robot stands
            continue
        if sample.still:
            # the arm's step, landed through the play. Not on a moving sample: its instant
            # is off by the sensors' timing (tens of ms on a loaded machine, 0.1 mm at the
            # rate limit), more than the play, and landing exactly on a misplaced aim made
            # the approach overshoot more often than the plain step's lag does
            step = c.through_play(step, at, sample.t, history.offset)
        target = robot.target.copy()
        target[c.axes] = step.total
        robot.move_to(target)  # a step per decision, as in sync (the run record's steps)
        c.mark("step", size=float(np.max(np.abs(step.total - at))))
        sent = time.monotonic()
        steps += 1


def _failed_hub_signals(c: Controller) -> set[str]:
    """The hub signals behind the control signals failed so far (not waited for)."""
    if not c.failed:
        return set()
    C = np.asarray(c.C)
    columns = [c.model.signals.index(n) for n in c.failed if n in c.model.signals]
    used: Iterable[Any] = np.flatnonzero(np.any(C[:, columns] != 0, axis=1)) if columns else []
    return {c.hub.names[k] for k in used}
