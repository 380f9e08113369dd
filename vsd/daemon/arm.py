"""The arm behind the robot's motors, kept from one correction job to the next.

Where the arm stands inside each joint's play at a job's start is what the previous job
and the move between the jobs left. The exported KRL program goes RSI_OFF, PTP
VSD_NOMINAL, RSI_ON between jobs: a PTP moves every axis monotonically, so one motor pose
of the new session (its first, at VSD_NOMINAL) fed after the last one of the previous job
is that move exactly, and the tracker goes on as if it had seen it. The tracker is fed
RIst, the robot's own pose, so the zero of each session's correction does not matter.

What the tracker cannot know is a move that is not monotone in every joint: a program
that goes elsewhere between jobs and comes back. Its bounds then no longer hold the arm,
and the first step of the next job misses by up to the whole band (2h) in a joint; it is a
step like any other, the sensors see where the arm landed, and the steps after it land
again, because that step moved every joint it needed across the band (the bounds of a
joint that moved 2h one way are exact whatever they were). Forgetting at every new
session would instead cost every job's first step up to h a joint (the middle of an
unknown band) on the exported program — so the tracker is kept, and forgotten only where
it is known to be wrong: a job that did not end converged (it may have ended moving), a
job of another kind (training, re-teach: their moves are not seen), a link lost or its
process restarted, a reload that swaps the link (the new one counts from zero again),
another model or position, the daemon's start.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from vsd.control.joint_play import JointPlayModel
from vsd.control.play_step import ArmTracker
from vsd.model_store import joint_play_of


def landing_play(model: Any, control: Any) -> JointPlayModel | None:
    """The joint play a correction job lands its steps through: the model's, its half
    widths taken at ``control.play_share`` (None: ``control.joint_play`` off, or the model
    has none). A step that takes up more play than the gears have lands past the target,
    reverses, and lands past again; one that takes up less lands short and goes on the
    same way."""
    play = joint_play_of(model) if control.joint_play == "auto" else None
    if play is None:
        return None
    return replace(play, half_width=float(control.play_share) * play.half_width)


def link_mark(link: Any) -> tuple[float, float]:
    """What changes when the link was lost or its process restarted: (restarts, links
    lost) from its counters."""
    status = link.status()
    lost = sum(c.value for c in status.counters if c.name.endswith("links_lost"))
    return float(status.restarts), float(lost)


class ArmKeeper:
    """The one arm tracker of the cell's robot link, kept across correction jobs."""

    def __init__(self) -> None:
        self.tracker: ArmTracker | None = None
        self._key: tuple[str, tuple[float, float]] | None = None

    def for_job(
        self,
        play: JointPlayModel | None,
        controlled: Sequence[str],
        position: str,
        mark: tuple[float, float],
    ) -> ArmTracker | None:
        """The tracker for a correction job with this joint play (None: the job steps
        plainly — no play, or one of other DOFs than the controlled ones). A new one
        (unknown) for another model, position, or after a lost or restarted link."""
        if play is None or tuple(play.dofs) != tuple(controlled):
            self.forget()
            return None
        key = (position, mark)
        same = self.tracker is not None and self.tracker.play.record() == play.record()
        if not same or key != self._key:
            self.tracker = ArmTracker(play)
        self._key = key
        return self.tracker

    def ended(self, job: str, ok: bool, mark: tuple[float, float]) -> None:
        """A job ended: a converged correction leaves the arm known where it stands (the
        link's mark noted, for the next job); anything else forgets it."""
        if job != "correct" or not ok:
            self.forget()
        elif self._key is not None:
            self._key = (self._key[0], mark)

    def forget(self) -> None:
        self.tracker, self._key = None, None
