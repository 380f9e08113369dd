"""The proportional controller of thesis 7.2, pure numerics.

From the control-signal deviations Δs (signals minus their nominal values) the estimated
pose error is Δr = Jᵀ Δs (DOF units: mm, degrees). One step moves the robot by −Kp·Δr; the
rotational part is taken along the great circle (SLERP from the identity to the full
rotation, fraction Kp), so large rotations do not distort. The job is done when every
|Δrᵢ| has stayed below its tolerance for the hold time. The total correction never leaves
the envelope.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

ROTATIONS = ("A", "B", "C")  # KUKA: about Z, Y, X


@dataclass
class ControllerSettings:
    gain: float = 0.5  # Kp
    tolerance: dict = field(default_factory=dict)  # per DOF; default 0.01 mm / 0.01°
    hold: float = 0.1  # s inside the tolerance before the job counts as converged
    envelope: dict = field(default_factory=dict)  # per DOF |total correction|; default 5/0.5
    # adaptive gain (near, far, width): Kp(x) = far + (near − far)·exp(−x / width), x the
    # largest |Δr|: ViSP's exponential shape, high far from the target and low near it
    schedule: tuple[float, float, float] | None = None

    def __post_init__(self):
        if not 0 < self.gain <= 1:
            raise ValueError("the gain Kp must be in (0, 1]")
        if self.schedule is not None:
            near, far, width = self.schedule
            if not (0 < near <= 1 and 0 < far <= 1 and width > 0):
                raise ValueError("the gain schedule needs near, far in (0, 1] and width > 0")
        if not self.hold >= 0:  # NaN too
            raise ValueError("the hold time must be >= 0 s")

    def gain_at(self, error: np.ndarray) -> float:
        """Kp for this estimated error (the fixed gain without a schedule)."""
        if self.schedule is None:
            return self.gain
        near, far, width = self.schedule
        x = float(np.max(np.abs(error))) if len(error) else 0.0
        if not np.isfinite(x):
            return near  # fail closed: the smallest step
        return far + (near - far) * float(np.exp(-x / width))

    def tolerance_of(self, dof: str) -> float:
        return float(self.tolerance.get(dof, 0.01))

    def envelope_of(self, dof: str) -> float:
        return float(self.envelope.get(dof, 0.5 if dof in ROTATIONS else 5.0))


@dataclass(frozen=True)
class Step:
    error: np.ndarray  # Δr: estimated pose error per DOF
    correction: np.ndarray  # this step's move per DOF
    total: np.ndarray  # correction applied so far, envelope included
    converged: bool
    clipped: bool  # the envelope limited this step


class ProportionalController:
    def __init__(self, J: np.ndarray, dofs: list[str], settings: ControllerSettings | None = None):
        self.J = np.asarray(J, float)
        if self.J.shape[1] != len(dofs):
            raise ValueError(f"J has {self.J.shape[1]} columns for {len(dofs)} DOFs")
        self.dofs = list(dofs)
        self.settings = settings or ControllerSettings()
        self.tolerance = np.array([self.settings.tolerance_of(d) for d in dofs])
        self.envelope = np.array([self.settings.envelope_of(d) for d in dofs])
        self.total = np.zeros(len(dofs))
        self._inside_since: float | None = None

    def restart_hold(self) -> None:
        """Judge the hold anew from the next step on (the steps before it are not to be
        trusted: the loop stalled, a signal was re-derived away, a check failed)."""
        self._inside_since = None

    def inside(self, error: np.ndarray) -> bool:
        """Every DOF's estimated error within its tolerance (NaN is not)."""
        return bool(np.all(np.abs(np.asarray(error, float)) <= self.tolerance))

    def error(self, ds: np.ndarray) -> np.ndarray:
        """Δr = Jᵀ Δs; a missing signal (NaN) contributes nothing (it must have been
        deactivated in J before: see ``observability``)."""
        return self.J.T @ np.nan_to_num(np.asarray(ds, float))

    def step(self, ds: np.ndarray, now: float, judge_hold: bool = True) -> Step:
        """The next step; ``judge_hold`` False: the caller judges the stop criterion
        (async: on standing samples, ``vsd.control.hold``), this one always moves."""
        error = self.error(ds)
        inside = self.inside(error)
        if inside and judge_hold:
            self._inside_since = now if self._inside_since is None else self._inside_since
        else:
            self._inside_since = None
        converged = (
            judge_hold
            and self._inside_since is not None
            and now - self._inside_since >= self.settings.hold
        )
        move = np.zeros_like(error) if converged else self._move(-error)
        wanted = self.total + move
        total = np.clip(wanted, -self.envelope, self.envelope)
        clipped = bool(np.any(total != wanted))
        move = total - self.total
        self.total = total
        return Step(error, move, total.copy(), converged, clipped)

    def _move(self, full: np.ndarray) -> np.ndarray:
        """Kp of the way: translations linearly, rotations along the great circle."""
        gain = self.settings.gain_at(full)
        move = gain * full
        rot = [i for i, d in enumerate(self.dofs) if d in ROTATIONS]
        if len(rot) > 1:
            angles = np.zeros(3)
            for i in rot:
                angles[ROTATIONS.index(self.dofs[i])] = full[i]
            whole = Rotation.from_euler("ZYX", angles, degrees=True)
            part = Slerp([0, 1], Rotation.concatenate([Rotation.identity(), whole]))([gain])[0]
            a, b, c = part.as_euler("ZYX", degrees=True)
            for i in rot:
                move[i] = (a, b, c)[ROTATIONS.index(self.dofs[i])]
        return move
