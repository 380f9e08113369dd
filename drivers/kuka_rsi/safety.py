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

The rate limit holds per cycle of time, not only per telegram: a telegram with the IPOC
of the one before (``cycles == 0``: a repeat, a replayed datagram) holds still without
changing anything, and each cycle's share of the rate comes from an allowance that grows
by one cycle's worth per cycle of time that passed (``now``), up to ``BURST`` cycles. The
robot's one telegram a cycle gets its whole rate while it arrives within half a cycle of
when it is due (a longer stall's backlog gets less: slower, never faster); a flood
from the robot's address and port (spoofed, or the same datagram again and again) moves
the total by at most ``rate × (BURST + T / cycle)`` in any T seconds: the robot, which takes
one reply a cycle, is never told more than that, and the total stays what it was told.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

BURST = 2.0  # cycles of rate allowance a late telegram may use (arrival jitter)


class CorrectionGuard:
    def __init__(
        self,
        envelope: Sequence[float],
        rate: Sequence[float],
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
        self._last_cycle: float | None = None  # when the previous cycle's output went out
        self._allowance = BURST  # cycles of the rate limit available now

    def set_target(self, target: Sequence[float], now: float, speed: float | None = None) -> None:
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
        self._allowance = BURST

    def fresh(self, now: float) -> bool:
        return now - self._target_time <= self.stale_after

    @property
    def refusal(self) -> str:
        """Why every cycle holds still ("": the limits are usable)."""
        if math.isfinite(sum(self.envelope) + sum(self.rate)):  # every cycle: the cheap test
            return ""
        limits = (*self.envelope, *self.rate)
        if not all(math.isfinite(v) for v in limits):
            return f"non-finite limits: envelope {self.envelope}, rate {self.rate}"
        return ""

    def hold_still(self) -> list[float]:
        self.step = [0.0] * len(self.total)
        return list(self.step) if self.mode == "relative" else list(self.total)

    def _share(self, passed: float) -> float:
        """The share of the rate limit this cycle may use (1 in steady operation), taken
        from the allowance after ``passed`` seconds (by our clock: a spoofer sets the IPOC)
        have added theirs."""
        gained = passed / self.cycle if passed > 0 else 0.0  # NaN and a clock step back: 0
        self._allowance = min(BURST, self._allowance + gained)
        share = min(1.0, self._allowance)
        self._allowance -= share
        return share

    def next_cycle(self, now: float, cycles: int | None = None) -> list[float]:
        """This cycle's output: the increment (relative) or the total (absolute).
        ``cycles``: how many of the robot's cycles passed since the previous telegram (from
        its IPOC); a ramp advances by that, else by the time that passed here."""
        if self.refusal:
            self._last_cycle = now
            return self.hold_still()
        if cycles == 0:  # the robot's clock has not moved: nothing may change
            return [0.0] * len(self.total) if self.mode == "relative" else list(self.total)
        if self._stopping is not None:
            share = self._stopping / (self._stopping + 1)
            self._stopping = max(0, self._stopping - 1)
            wanted = [s * share for s in self.step]
        elif not self.fresh(now):
            wanted = [0.0] * len(self.total)
        else:
            wanted = [t - c for t, c in zip(self._target, self.total, strict=True)]
        passed = self.cycle if self._last_cycle is None else now - self._last_cycle
        elapsed = self.cycle * cycles if cycles is not None else passed
        self._last_cycle = now
        ramp = self._speed * min(max(elapsed, 0.0), 4 * self.cycle)
        allowed = self._share(passed)
        new_step, new_total = [], []
        for i, want in enumerate(wanted):
            limit = min(self.rate[i] * allowed, ramp)
            limited = min(max(want, -limit), limit)
            total = min(max(self.total[i] + limited, -self.envelope[i]), self.envelope[i])
            new_step.append(total - self.total[i])
            new_total.append(total)
        finite = math.isfinite(sum(new_step) + sum(new_total))  # a finite sum: all finite
        if not finite and not all(math.isfinite(v) for v in new_step + new_total):
            return self.hold_still()  # NaN got in somewhere: nothing moves on it
        self.step, self.total = new_step, new_total
        return list(new_step) if self.mode == "relative" else list(self.total)
