"""The correction guard between the controller and the robot: whatever the controller
asks for, what goes out stays inside the envelope (total offset per DOF) and below the rate
limit (change per cycle).

The controller sets a target: the total offset it wants from the pose at RSI_ON. Every
cycle the guard moves its total towards the target by at most the rate limit and clips it
to the envelope. Relative mode sends the change of the total (the increment), absolute mode
the total itself. A target older than ``stale_after`` seconds is not fresh: relative mode
then sends zero increments at once (a held increment keeps a robot moving), absolute mode
holds the total. After ``stop()`` the increments ramp down to zero over ``ramp_cycles``.

The guard fails closed on numbers (``min``, ``max`` and clipping let NaN through): a limit
(envelope, rate) that is not finite — whoever let it in — makes every cycle hold still
(zero increments, or the unchanged total), as does any non-finite intermediate result; a
non-finite target is refused. ``refusal`` says why the guard holds still ("" when not).
"""

from __future__ import annotations

import math


class CorrectionGuard:
    def __init__(
        self,
        envelope,
        rate,
        *,
        mode: str = "relative",
        stale_after: float = 0.05,
        ramp_cycles: int = 10,
        cycle: float = 0.004,
    ):
        self.cycle = cycle
        self.envelope = [float(v) for v in envelope]
        self.rate = [float(v) for v in rate]
        if len(self.envelope) != len(self.rate) or not self.envelope:
            raise ValueError("envelope and rate limit need one value per DOF")
        if any(v < 0 for v in self.envelope + self.rate):
            raise ValueError("envelope and rate limit must be >= 0")
        if mode not in ("relative", "absolute"):
            raise ValueError(f"mode must be relative or absolute, not {mode!r}")
        self.mode, self.stale_after, self.ramp_cycles = mode, stale_after, max(1, ramp_cycles)
        n = len(self.envelope)
        self.total = [0.0] * n  # offset sent so far (what the robot has been told)
        self.step = [0.0] * n  # the last cycle's change
        self._target = [0.0] * n
        self._target_time = -math.inf
        self._stopping: int | None = None  # cycles left in the ramp-down
        self._speed = math.inf  # the current target's own speed, units/s
        self._last_cycle = None  # when the previous cycle's output went out

    def set_target(self, target, now: float, speed: float | None = None) -> None:
        """The controller's wish: total offset per DOF. Non-finite values are refused.
        ``speed`` (> 0, units/s) moves there no faster than that in every DOF, below the
        rate limit: a training ramp at constant speed, made here, cycle by cycle — by the
        time that passed, so a telegram the robot never sent does not slow it down."""
        values = [float(v) for v in target]
        if len(values) != len(self.total) or not all(math.isfinite(v) for v in values):
            raise ValueError(f"a target needs {len(self.total)} finite values")
        self._target, self._target_time, self._stopping = values, now, None
        self._speed = speed if speed is not None and speed > 0 else math.inf

    def stop(self) -> None:
        """The controller has finished: ramp the motion down to a standstill."""
        if self._stopping is None:
            self._stopping = self.ramp_cycles

    def restart(self) -> None:
        """A new RSI session (RSI_ON): the robot's offset starts from zero again."""
        n = len(self.total)
        self.total, self.step, self._target = [0.0] * n, [0.0] * n, [0.0] * n
        self._target_time, self._stopping = -math.inf, None

    def fresh(self, now: float) -> bool:
        return now - self._target_time <= self.stale_after

    @property
    def refusal(self) -> str:
        """Why every cycle holds still ("": the limits are usable)."""
        limits = (*self.envelope, *self.rate)
        if not all(math.isfinite(v) for v in limits):
            return f"non-finite limits: envelope {self.envelope}, rate {self.rate}"
        return ""

    def hold_still(self) -> list[float]:
        self.step = [0.0] * len(self.total)
        return list(self.step) if self.mode == "relative" else list(self.total)

    def next_cycle(self, now: float, cycles: int | None = None) -> list[float]:
        """This cycle's output: the increment (relative) or the total (absolute).
        ``cycles``: how many of the robot's cycles passed since the previous telegram (from
        its IPOC); a ramp advances by that, else by the time that passed here."""
        if self.refusal:
            self._last_cycle = now
            return self.hold_still()
        if self._stopping is not None:
            share = self._stopping / (self._stopping + 1)
            self._stopping = max(0, self._stopping - 1)
            wanted = [s * share for s in self.step]
        elif not self.fresh(now):
            wanted = [0.0] * len(self.total)
        else:
            wanted = [t - c for t, c in zip(self._target, self.total, strict=True)]
        if cycles is not None:
            elapsed = self.cycle * cycles
        else:
            elapsed = self.cycle if self._last_cycle is None else now - self._last_cycle
        self._last_cycle = now
        ramp = self._speed * min(max(elapsed, 0.0), 4 * self.cycle)
        new_step, new_total = [], []
        for i, want in enumerate(wanted):
            limit = min(self.rate[i], ramp)
            limited = min(max(want, -limit), limit)
            total = min(max(self.total[i] + limited, -self.envelope[i]), self.envelope[i])
            new_step.append(total - self.total[i])
            new_total.append(total)
        if not all(math.isfinite(v) for v in new_step + new_total):
            return self.hold_still()  # NaN got in somewhere: nothing moves on it
        self.step, self.total = new_step, new_total
        return list(new_step) if self.mode == "relative" else list(self.total)
