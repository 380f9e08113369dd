"""The robot's joints near the working point, as the controller needs them to land a step
through the play of the gears (thesis 2.4, 6.4: a model-based compensation of the
mechanical hysteresis).

The reported pose (RIst) and the axis positions (AIPos) are motor-side: the encoders sit on
the motors. The arm behind a gear with play follows a motor only once the motor has taken
up the slack, so after a reversal a joint's arm stands still until its motor has crossed
the whole band (twice the half width). Near the working point the axes move linearly with
the controlled DOFs: Δaxes = joint_map · Δpose, fitted in training from the telegrams'
RIst and AIPos. The play's half width per joint comes from the training's play
determination (each joint approached from both sides at the same motor position; the
sensors see the arm).

This module only holds the model and checks it; the tracking of the arm behind the motors
and the step through the play are in ``vsd.control.play_step``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# a joint map this ill-conditioned cannot be inverted to a Cartesian step reliably: the
# identification's default max_condition. A joint's band is then κ times larger at the tool
# than a well-conditioned map makes it (κ 400: a 10 µm step landed 7.6 mm away)
MAX_JOINT_MAP_CONDITION = 100.0
# a half width beyond this (° of an axis) is not a gear's play but a fault or a misfit
MAX_HALF_WIDTH = 1.0


class JointPlayError(ValueError):
    """A joint play model (stored or fitted) that cannot be used; the message says why."""


@dataclass(frozen=True)
class JointPlayModel:
    """``dofs``: the controlled DOFs (the joint map's columns, in ``control.dofs`` order);
    ``joints``: the axes they move (its rows, e.g. "A2"); ``joint_map``: Δaxis (°) per Δpose
    (mm or °), square and invertible; ``half_width``: the play per joint, ± (°) around the
    motor, ≥ 0."""

    dofs: tuple[str, ...]
    joints: tuple[str, ...]
    joint_map: np.ndarray
    half_width: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.dofs)
        if n == 0 or len(self.joints) != n:
            raise JointPlayError(
                f"joint play: {len(self.joints)} joints for {n} DOFs (the model needs as many "
                "moving joints as controlled DOFs)"
            )
        m = np.asarray(self.joint_map, float)
        h = np.asarray(self.half_width, float)
        if m.shape != (n, n):
            raise JointPlayError(f"joint play: the joint map is {m.shape}, needs {n}×{n}")
        if h.shape != (n,):
            raise JointPlayError(f"joint play: {h.size} half widths for {n} joints")
        if not (np.all(np.isfinite(m)) and np.all(np.isfinite(h))):
            raise JointPlayError("joint play: the joint map and half widths must be finite")
        if np.any(h < 0) or np.any(h > MAX_HALF_WIDTH):
            raise JointPlayError(
                f"joint play: half widths must be within 0 … {MAX_HALF_WIDTH}°, got "
                + ", ".join(f"{j} {v:g}" for j, v in zip(self.joints, h, strict=True))
            )
        condition = float(np.linalg.cond(m))
        if not condition < MAX_JOINT_MAP_CONDITION:
            raise JointPlayError(
                f"joint play: the joint map is ill-conditioned (κ = {condition:.3g}, "
                f"at most {MAX_JOINT_MAP_CONDITION:g})"
            )
        object.__setattr__(self, "joint_map", m)
        object.__setattr__(self, "half_width", h)

    @property
    def to_pose(self) -> np.ndarray:
        """Δpose per Δaxes: the joint map's inverse."""
        return np.asarray(np.linalg.inv(self.joint_map))

    def record(self) -> dict[str, Any]:
        """The model as JSON-able values (the model file's ``joint_play``)."""
        return {
            "dofs": list(self.dofs),
            "joints": list(self.joints),
            "joint_map": self.joint_map.tolist(),
            "half_width": self.half_width.tolist(),
        }

    @classmethod
    def from_record(cls, record: Mapping[str, Any]) -> JointPlayModel:
        """The model from a stored record; ``JointPlayError`` naming what is wrong."""
        if not isinstance(record, Mapping):
            raise JointPlayError("joint play: the record is not a mapping")
        try:
            dofs = _names(record["dofs"], "dofs")
            joints = _names(record["joints"], "joints")
            joint_map = _numbers(record["joint_map"], "joint_map")
            half_width = _numbers(record["half_width"], "half_width")
        except KeyError as exc:
            raise JointPlayError(f"joint play: the record has no {exc.args[0]!r}") from None
        return cls(dofs, joints, joint_map, half_width)


def _names(value: Any, field: str) -> tuple[str, ...]:
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise JointPlayError(f"joint play: {field} must be a list of names")
    if not all(isinstance(v, str) and v for v in value):
        raise JointPlayError(f"joint play: {field} must be a list of names")
    return tuple(value)


def _numbers(value: Any, field: str) -> np.ndarray:
    try:
        out = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise JointPlayError(f"joint play: {field} must hold numbers") from None
    if out.dtype == object:
        raise JointPlayError(f"joint play: {field} must hold numbers")
    return out
