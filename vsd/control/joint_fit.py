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
turn from above (B + b_j·u_j, then back to B, its base) and on down by the band just read,
B − c_j·u_j (the calibration: joint j's motor goes on the same way, so its arm follows the
motor exactly). Between the three standstills only joint j moves: M·(after − before) of the
arm's positions is joint j's band as the sensors read it, M·(after − calibration) their
reading of a known motor travel c_j of the same length at the same place, and the band is
the first scaled by c_j over the second. The sensors' slope at P need not be the trained
one: a camera's centroid locked to its pixels reads a 0.1 mm move near P up to 1.2× what
its slope over the training says (the simulated cell's 160×120 camera, 0.575 mm a pixel);
both readings carry that gain, their ratio does not. The next joint's base is this one's
calibration point: the others never move. No goal leaves the trained range: a plan whose
goals would (the sum of directions, magnified by the map's conditioning, and the bases the
calibrations shift by at most ``BAND_TRAVEL`` of a travel) has its travel scaled down
until the largest fits.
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
# the calibration's travel: the band as read, and at least this share of the travel (a
# joint without play still has a move to read the sensors' gain by)
CALIBRATION_SHARE = 0.1
# the sensors' reading of the calibration's move over the motor's: outside these, what they
# see is not that move (a camera's pixel locking stays within ±0.3 on the simulated cell)
GAIN_RANGE = (0.5, 2.0)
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
    """The determination's standstills: ``next_moves(seen)`` the pose deviations (controlled
    DOFs) to go to next and whether the arm is measured there, from what was measured so
    far; ``result(seen)`` the model from every measurement. ``scale``: the share of the
    asked travel kept so that every move stays in the reach."""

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
        """The largest distance from P per controlled DOF the plan's goals can reach: all
        joints from below, and each joint's approach from above off a base that the earlier
        joints' calibrations moved by up to ``BAND_TRAVEL`` of their travel each."""
        u = np.abs(self.directions)
        shifts = np.cumsum(BAND_TRAVEL * u * self.travel, axis=1)  # after joint j's: column j
        bases = np.column_stack([np.zeros(len(self.travel)), shifts])
        above = u * self.travel + bases[:, :-1]
        return np.max(
            np.column_stack([np.abs(self.directions @ self.travel), above, bases]), axis=1
        )

    @property
    def directions(self) -> np.ndarray:
        """u_j as columns: the pose deviation that moves joint j alone by 1°."""
        return np.asarray(np.linalg.inv(self.fit.joint_map))

    def next_moves(self, seen: Sequence[np.ndarray]) -> list[tuple[np.ndarray, bool]]:
        """The moves up to the next measured standstill, given the arm's positions measured
        so far ([] when every one is): all joints from below to P; per joint j from above
        and back to its base; on down by the band as read (checked: ``JointPlayError``)."""
        n, k = len(self.travel), len(seen)
        u = self.directions
        if k == 0:
            return [(-(u @ self.travel), False), (np.zeros(n), True)]
        if k > 2 * n:
            return []
        j = (k - 1) // 2
        base = self._base(seen, j)
        if k % 2:  # joint j's before is measured: from above, back to the base
            return [(base + u[:, j] * self.travel[j], False), (base, True)]
        band = self._band(j, seen[k - 2], seen[k - 1])
        return [(base - u[:, j] * self._calibration(j, band), True)]

    def _base(self, seen: Sequence[np.ndarray], j: int) -> np.ndarray:
        """Where joint j's approach from above returns to: P less the calibrations before."""
        u = self.directions
        base = np.zeros(len(self.travel))
        for i in range(j):
            band = self._band(i, seen[2 * i], seen[2 * i + 1])
            base -= u[:, i] * self._calibration(i, band)
        return base

    def _calibration(self, j: int, band: float) -> float:
        """Joint j's calibration travel (°) after its band as read."""
        return max(band, CALIBRATION_SHARE * float(self.travel[j]))

    def result(self, positions: Sequence[np.ndarray]) -> JointPlayModel:
        """The model from the arm's positions measured (per ``next_moves``: all joints from
        below, then per joint after its approach from above and after its calibration):
        each band as read, over the sensors' gain (``gains``)."""
        positions = self._checked(positions)
        bands = [  # in the order measured: the first check that fails says why
            self._band(j, *positions[2 * j : 2 * j + 2])
            / self._gain(j, positions[2 * j : 2 * j + 3])
            for j in self._joints
        ]
        return JointPlayModel(
            self.fit.dofs, self.fit.joints, self.fit.joint_map, np.array(bands) / 2
        )

    def gains(self, positions: Sequence[np.ndarray]) -> np.ndarray:
        """Per joint: the sensors' reading of its calibration move over the motor's travel
        (1: the identified model's slope holds at P); checked."""
        positions = self._checked(positions)
        return np.array([self._gain(j, positions[2 * j : 2 * j + 3]) for j in self._joints])

    @property
    def _joints(self) -> range:
        return range(len(self.travel))

    def _checked(self, positions: Sequence[np.ndarray]) -> list[np.ndarray]:
        positions = [np.asarray(p, float) for p in positions]
        n = len(self.travel)
        if len(positions) != 2 * n + 1:
            raise JointPlayError(f"{len(positions)} measurements for {n} joints (need {2 * n + 1})")
        if not all(np.all(np.isfinite(p)) and p.shape == (n,) for p in positions):
            raise JointPlayError("a signal gave no values while the robot stood")
        return positions

    def _gain(self, j: int, seen: Sequence[np.ndarray]) -> float:
        """From joint j's before, after and calibration: the calibration's reading over its
        travel."""
        before, after, calibration = seen
        travel = self._calibration(j, self._band(j, before, after))
        read = self._component(j, after - calibration)
        gain = read / travel
        if not GAIN_RANGE[0] <= gain <= GAIN_RANGE[1]:
            raise JointPlayError(
                f"{self.fit.joints[j]} moved {travel:.2g}° and the sensors read {read:+.2g}° "
                f"({gain:.2f}×): they do not see the joint's move"
            )
        return gain

    def _component(self, j: int, difference: np.ndarray) -> float:
        """Joint j's component of M·difference (of two standstills between which only
        joint j moved); the others' checked to be ~0."""
        q = self.fit.joint_map @ difference
        travel = float(self.travel[j])
        others = np.delete(np.abs(q), j)
        if len(others) and not others.max() <= LEAK_SHARE * travel:
            k = int(np.argmax(np.where(np.arange(len(q)) == j, -np.inf, np.abs(q))))
            raise JointPlayError(
                f"turning {self.fit.joints[j]} alone moved {self.fit.joints[k]} by {q[k]:+.2g}° "
                f"as the sensors see it ({abs(q[k]) / travel:.0%} of the travel): the joint map "
                "or the identified model does not describe the arm"
            )
        return float(q[j])

    def _band(self, j: int, before: np.ndarray, after: np.ndarray) -> float:
        """Joint j's full band as the sensors read it: its component of
        M·(after − before); checked."""
        name, b = self.fit.joints[j], float(self.travel[j])
        band = self._component(j, after - before)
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

    def lines(self, model: JointPlayModel, gains: npt.ArrayLike | None = None) -> list[str]:
        """One line per joint: its half width in ° and at the tool (and with ``gains``, how
        the sensors read its moves near P against the identified model's slope)."""
        u = self.directions
        dofs = list(self.fit.dofs)
        moved = [i for i, d in enumerate(dofs) if d in TRANSLATIONS]
        unit = "mm" if moved else "°"
        rows = moved or list(range(len(dofs)))
        said = (
            [""] * len(model.joints)
            if gains is None
            else [f"; the sensors read its moves {g:.2f}×" for g in np.asarray(gains, float)]
        )
        out = []
        for j, (name, h) in enumerate(zip(model.joints, model.half_width, strict=True)):
            at_tool = h * float(np.linalg.norm(u[rows, j]))
            out.append(
                f"joint play {name} ±{h:.2g}° ({at_tool:.2g} {unit} at the tool; travel "
                f"{self.travel[j]:.2g}°{said[j]})"
            )
        return out
