"""The numerics of the training's joint play model (``vsd.control.joint_play``): the joint
map fitted from the telegrams' poses and axes, and the play per joint from the arm's
positions the sensors saw after approaching the working point from each side.

The fit: Δaxes = M·Δpose + c by least squares over every training row (the nominal
standstill and every DOF's legs), the columns the trained DOFs; the controlled DOFs'
columns are then the joint map. The moving joints are the axes whose motion over the
training, as the controlled DOFs explain it, is at least ``MOVING_SHARE`` of the most
moving axis' (and above the telegram's resolution): a robot whose controlled DOFs move more
joints than there are DOFs (a real arm's wrist following a translation) has no square map
and no joint model.

The determination (``PlayPlan``): every moving joint approached from below together
(P − Σ b_j·u_j, then P, where u_j = M⁻¹·e_j moves joint j alone by 1°), then each joint in
turn from above (P + b_j·u_j, then P). Between two consecutive standstills at P only joint j
went through a reversal, so M·(x_after − x_before) of the arm's positions is joint j's full
band of play in its own component and ~0 in the others. No goal leaves the trained range:
a plan whose goals would (the sum of directions, magnified by the map's conditioning) has
its travel scaled down until the largest fits.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from vsd.control.joint_play import JointPlayError, JointPlayModel

AXES = ("A1", "A2", "A3", "A4", "A5", "A6")  # AIPos' attributes, in the telegram's order
TRANSLATIONS = ("X", "Y", "Z")
# a joint that moves less than this share of the most moving one's travel is taken as
# standing: the simulated arm's XYZ moves three axes, the wrist rows not at all
MOVING_SHARE = 0.05
AXIS_RESOLUTION = 1e-4  # °: AIPos comes with four decimals
# a fitted axis whose residual exceeds this share of its travel does not follow the pose
# linearly over the trained range (quantisation is < 0.1 % on the simulated cell)
MISFIT_SHARE = 0.02
# the determination: another joint's component of a difference beyond this share of the
# travel means the joint map does not describe the arm; a band more than this share of the
# travel may have been cut short by it: a travel shorter than the band drags the arm only
# part of the way, and what is measured then is anything up to the travel
LEAK_SHARE = 0.1
BAND_TRAVEL = 0.5
# a goal cut to the trained range stays this share of it from P: the link's guard clips at
# the envelope's edge, and a clipped target is never reached
REACH_SHARE = 0.99


@dataclass(frozen=True)
class JointFit:
    """The fitted joint map of the controlled DOFs (``joint_map``: moving joints × DOFs,
    square and invertible), each moving joint's half travel over the training (°) and its
    largest residual (°)."""

    dofs: tuple[str, ...]
    joints: tuple[str, ...]
    joint_map: np.ndarray
    travel: np.ndarray
    residual: np.ndarray

    def line(self) -> str:
        worst = int(np.argmax(self.residual / self.travel))
        share = self.residual[worst] / (2 * self.travel[worst])
        return (
            f"joint map: {', '.join(self.dofs)} move {', '.join(self.joints)} (residual up to "
            f"{self.residual[worst]:.2g}° on {self.joints[worst]}, {share:.2%} of its travel)"
        )


def fit_joint_map(
    poses: np.ndarray, axes: np.ndarray, trained: Sequence[str], controlled: Sequence[str]
) -> JointFit:
    """The joint map from training rows: ``poses`` (rows × trained DOFs, the reported
    pose), ``axes`` (rows × 6, AIPos of the same telegram, NaN when not sent).
    ``JointPlayError`` saying why there is none."""
    poses, axes = np.asarray(poses, float), np.asarray(axes, float)
    trained, controlled = list(trained), list(controlled)
    _check_shapes(poses, axes, trained, controlled)
    finite = np.all(np.isfinite(poses), axis=1) & np.all(np.isfinite(axes), axis=1)
    if not finite.any():
        raise JointPlayError("the robot sends no axis positions (AIPos)")
    if finite.sum() < 2 * (len(trained) + 1):
        raise JointPlayError(f"only {int(finite.sum())} training rows have axis positions")
    poses, axes = poses[finite], axes[finite]
    deviation = poses - poses.mean(axis=0)
    design = np.column_stack([deviation, np.ones(len(deviation))])
    coefficients, *_ = np.linalg.lstsq(design, axes, rcond=None)
    full = coefficients[:-1].T  # 6 × trained
    columns = [trained.index(d) for d in controlled]
    explained = deviation[:, columns] @ full[:, columns].T
    travel = (explained.max(axis=0) - explained.min(axis=0)) / 2
    moving = _moving(travel, controlled)
    residual = np.abs(axes - design @ coefficients).max(axis=0)[moving]
    span = (axes.max(axis=0) - axes.min(axis=0))[moving]
    _check_linear(residual, span, [AXES[j] for j in moving])
    joints = tuple(AXES[j] for j in moving)
    joint_map = full[np.ix_(moving, columns)]
    JointPlayModel(tuple(controlled), joints, joint_map, np.zeros(len(joints)))  # its checks
    return JointFit(tuple(controlled), joints, joint_map, travel[moving], residual)


def _check_shapes(
    poses: np.ndarray, axes: np.ndarray, trained: list[str], controlled: list[str]
) -> None:
    if poses.ndim != 2 or poses.shape[1] != len(trained):
        raise JointPlayError(f"poses are {poses.shape}, need rows × {len(trained)} trained DOFs")
    if axes.shape != (len(poses), len(AXES)):
        raise JointPlayError(f"axes are {axes.shape}, need {len(poses)} rows × {len(AXES)}")
    unknown = [d for d in controlled if d not in trained]
    if not controlled or unknown:
        raise JointPlayError(f"controlled DOFs {controlled} are not among the trained {trained}")


def _moving(travel: np.ndarray, controlled: list[str]) -> list[int]:
    """The axes that move with the controlled DOFs; as many as there are DOFs, or why not."""
    largest = float(travel.max())
    if not largest > 10 * AXIS_RESOLUTION:
        raise JointPlayError(
            f"the axes do not move with {', '.join(controlled)} (at most {largest:.2g}°)"
        )
    moving = [j for j in range(len(AXES)) if travel[j] >= MOVING_SHARE * largest]
    if len(moving) != len(controlled):
        joints = ", ".join(f"{AXES[j]} {travel[j]:.3g}°" for j in moving)
        raise JointPlayError(
            f"{', '.join(controlled)} move {len(moving)} joints ({joints}); the model needs as "
            "many moving joints as controlled DOFs"
        )
    return moving


def _check_linear(residual: np.ndarray, span: np.ndarray, joints: list[str]) -> None:
    allowed = np.maximum(MISFIT_SHARE * span, 2 * AXIS_RESOLUTION)
    bad = [
        f"{j} residual up to {r:.2g}° ({r / s:.1%} of its travel {s:.3g}°)"
        for j, r, s, a in zip(joints, residual, span, allowed, strict=True)
        if not r <= a
    ]
    if bad:
        raise JointPlayError(
            "the joint map does not fit the axes linearly over the trained range: " + "; ".join(bad)
        )


def _checked_reach(reach: npt.ArrayLike, dofs: Sequence[str]) -> np.ndarray:
    reach = np.asarray(reach, float)
    if reach.shape != (len(dofs),) or not np.all(np.isfinite(reach) & (reach > 0)):
        raise JointPlayError(
            "the determination's moves would leave the trained range (no room around the "
            f"working point: {dict(zip(dofs, np.atleast_1d(reach).tolist(), strict=False))})"
        )
    return reach


def arm_position(J: np.ndarray, s0: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The arm's pose deviation from the nominal (trained DOFs) that control signals ``s``
    show: Jᵀ (s − s0), as the controller estimates its error (NaN: a signal is missing)."""
    ds = np.asarray(s, float) - np.asarray(s0, float)
    if not np.all(np.isfinite(ds)):
        return np.full(np.asarray(J).shape[1], np.nan)
    return np.asarray(J, float).T @ ds


@dataclass(frozen=True)
class PlayPlan:
    """The determination's standstills: ``targets[k]`` the pose deviation (controlled DOFs)
    to go to, ``measure[k]`` whether the arm is measured there (the standstills at P).
    ``scale``: the share of the asked travel kept so that every move stays in the reach."""

    fit: JointFit
    travel: np.ndarray  # b_j (°) per joint
    scale: float = 1.0

    @classmethod
    def of(cls, fit: JointFit, share: float, reach: npt.ArrayLike) -> PlayPlan:
        """b_j: ``share`` of joint j's half travel over the training, scaled down where a
        move would go farther from P than ``reach`` (per controlled DOF: the training's
        range, inside the envelope). The goals sum joint directions and the map's
        conditioning magnifies them: they can leave the range the training stayed in."""
        if not 0 < share <= 1:
            raise JointPlayError(f"the determination's travel share must be in (0, 1], not {share}")
        asked = cls(fit, share * fit.travel)
        scale = asked.scale_into(_checked_reach(reach, fit.dofs))
        return cls(fit, scale * asked.travel, scale)

    def scale_into(self, reach: np.ndarray) -> float:
        """The share of this plan's travel whose every goal lies within ``reach`` (at most
        ``REACH_SHARE`` of it: the link's guard clips at the edge): 1 when it does already."""
        largest = self.excursion()
        room = np.divide(
            REACH_SHARE * reach, largest, out=np.full_like(reach, np.inf), where=largest > 0
        )
        return float(min(1.0, room.min()))

    def excursion(self) -> np.ndarray:
        """The largest distance from P per controlled DOF over the plan's goals."""
        return np.max([np.abs(target) for target, _ in self.moves()], axis=0)

    @property
    def directions(self) -> np.ndarray:
        """u_j as columns: the pose deviation that moves joint j alone by 1°."""
        return np.asarray(np.linalg.inv(self.fit.joint_map))

    def moves(self) -> list[tuple[np.ndarray, bool]]:
        """(target pose deviation, measure there) in order: all joints from below, then
        each joint from above."""
        u = self.directions
        zero = np.zeros(len(self.fit.dofs))
        out = [(-(u @ self.travel), False), (zero, True)]
        for j in range(len(self.travel)):
            out += [(u[:, j] * self.travel[j], False), (zero, True)]
        return out

    def result(self, positions: Sequence[np.ndarray]) -> JointPlayModel:
        """The model from the arm's positions measured at P (one per ``measure``: first
        all joints from below, then after each joint's approach from above)."""
        positions = [np.asarray(p, float) for p in positions]
        n = len(self.travel)
        if len(positions) != n + 1:
            raise JointPlayError(f"{len(positions)} measurements for {n} joints (need {n + 1})")
        if not all(np.all(np.isfinite(p)) and p.shape == (n,) for p in positions):
            raise JointPlayError("a signal gave no values while the robot stood")
        bands = np.array([self._band(j, positions[j], positions[j + 1]) for j in range(n)])
        return JointPlayModel(self.fit.dofs, self.fit.joints, self.fit.joint_map, bands / 2)

    def _band(self, j: int, before: np.ndarray, after: np.ndarray) -> float:
        """Joint j's full band: its component of M·(after − before); checked."""
        q = self.fit.joint_map @ (after - before)
        name, b = self.fit.joints[j], self.travel[j]
        others = np.delete(np.abs(q), j)
        if len(others) and not others.max() <= LEAK_SHARE * b:
            k = int(np.argmax(np.where(np.arange(len(q)) == j, -np.inf, np.abs(q))))
            raise JointPlayError(
                f"turning {name} alone moved {self.fit.joints[k]} by {q[k]:+.2g}° as the "
                f"sensors see it ({abs(q[k]) / b:.0%} of the travel): the joint map or the "
                "identified model does not describe the arm"
            )
        band = float(q[j])
        if not np.isfinite(band) or band < 0:
            raise JointPlayError(
                f"{name}'s band {band:+.2g}° is negative: the sensors do not see a play there"
            )
        if band >= BAND_TRAVEL * b:
            raise JointPlayError(
                f"{name}'s band {band:.2g}° is close to the travel {b:.2g}°: play larger than "
                "the determination's travel (raise training.play_travel)"
            )
        return band

    def lines(self, model: JointPlayModel) -> list[str]:
        """One line per joint: its half width in ° and at the tool."""
        u = self.directions
        dofs = list(self.fit.dofs)
        moved = [i for i, d in enumerate(dofs) if d in TRANSLATIONS]
        unit = "mm" if moved else "°"
        rows = moved or list(range(len(dofs)))
        out = []
        for j, (name, h) in enumerate(zip(model.joints, model.half_width, strict=True)):
            at_tool = h * float(np.linalg.norm(u[rows, j]))
            out.append(
                f"joint play {name} ±{h:.2g}° ({at_tool:.2g} {unit} at the tool; travel "
                f"{self.travel[j]:.2g}°)"
            )
        return out
