"""The async stop criterion (thesis 7.2's "tolerance held for the hold time"), pure logic.

In async the robot moves while the daemon measures, so the hold is judged only on samples
of a standing robot, and on the data's own clock: each sample covers the window (its
predecessor's instant, its instant], so a run of contiguous standing samples inside the
tolerance says the error stayed inside over the whole span of their data. The hold is met
when that span reaches the hold time. A moving sample, one outside, or a gap between
windows (a window dropped as unclean) starts it over.

A decision moves the robot, which makes the next sample a moving one; so near the target a
sample moves the robot only when its estimate is outside the stand band (``STAND_SHARE`` of
the tolerance): inside it the robot stands and the hold can run. The band is narrower than
the tolerance so that the robot comes to rest with a margin — a part left just inside the
tolerance would make the settled confirming measurement a coin toss.
"""

from __future__ import annotations

import math

import numpy as np

STAND_SHARE = 0.25  # of each DOF's tolerance: an estimate within it does not move the robot
GAP = 1e-6  # s: windows farther apart than this are not contiguous


def moves(error: np.ndarray, tolerance: np.ndarray, share: float = STAND_SHARE) -> bool:
    """Does this estimated error move the robot (outside the stand band)? A non-finite
    error does not (hold still)."""
    error = np.asarray(error, float)
    if not np.all(np.isfinite(error)):
        return False
    return bool(np.any(np.abs(error) > share * np.asarray(tolerance, float)))


class StandingHold:
    """The hold over contiguous standing samples; ``why`` names the last restart."""

    def __init__(self, hold: float):
        if not math.isfinite(hold) or hold < 0:
            raise ValueError("the hold time must be a finite number >= 0 s")
        self.hold = hold
        self.since: float | None = None  # data time from which the robot stood inside
        self.last: float | None = None  # the newest counted sample's instant
        self.why = "start"
        self.restarts: dict[str, int] = {}  # holds that had begun and restarted, by why

    def restart(self, why: str) -> None:
        if self.since is not None:
            self.restarts[why] = self.restarts.get(why, 0) + 1
        self.since = self.last = None
        self.why = why

    def feed(self, begin: float, t: float, still: bool, inside: bool) -> bool:
        """One sample (window (begin, t]); True when the hold is met with it."""
        if not (math.isfinite(begin) and math.isfinite(t)) or t < begin:
            self.restart("bad time")
            return False
        if not still or not inside:
            self.restart("moving" if not still else "outside")
            return False
        if self.since is None or self.last is None or abs(begin - self.last) > GAP:
            if self.since is not None:
                self.restart("gap")
            self.since = begin
        self.last = t
        return t - self.since >= self.hold
