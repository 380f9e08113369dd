"""Robot poses as rigid transforms: X Y Z in mm, A B C in degrees, KUKA convention.

KUKA's A, B, C are intrinsic Z-Y'-X'' Euler angles: A about Z, then B about the new Y,
then C about the newest X (thesis 2.2). scipy's ``Rotation`` does the algebra; rotations are
interpolated with SLERP (thesis 2.3), translations linearly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

DOF_NAMES = ("X", "Y", "Z", "A", "B", "C")


@dataclass(frozen=True)
class Pose:
    """A frame: position (mm) and orientation, relative to its parent frame."""

    position: np.ndarray
    rotation: Rotation

    @classmethod
    def identity(cls) -> Pose:
        return cls(np.zeros(3), Rotation.identity())

    @classmethod
    def from_xyzabc(cls, values) -> Pose:
        """From (X, Y, Z, A, B, C): mm and degrees."""
        x, y, z, a, b, c = (float(v) for v in values)
        return cls(np.array([x, y, z]), Rotation.from_euler("ZYX", [a, b, c], degrees=True))

    @classmethod
    def from_xyzabc_rows(cls, rows) -> Pose:
        """A stack of k poses from a k×6 array (the frames of a moving tool, say); every
        method works on stacks element by element."""
        rows = np.atleast_2d(np.asarray(rows, float))
        return cls(rows[:, :3].copy(), Rotation.from_euler("ZYX", rows[:, 3:], degrees=True))

    def unstack(self) -> list[Pose]:
        """A stack of poses as a list of single ones (a single pose: a list of one)."""
        positions = np.atleast_2d(self.position)
        rotations = [self.rotation] if self.rotation.single else list(self.rotation)
        return [Pose(p, r) for p, r in zip(positions, rotations, strict=True)]

    def xyzabc(self) -> np.ndarray:
        """(X, Y, Z, A, B, C), or a k×6 array for a stack of poses."""
        abc = self.rotation.as_euler("ZYX", degrees=True)
        return np.concatenate([self.position, abc], axis=-1)

    def matrix(self) -> np.ndarray:
        """The homogeneous 4×4 transform."""
        out = np.eye(4)
        out[:3, :3] = self.rotation.as_matrix()
        out[:3, 3] = self.position
        return out

    def __matmul__(self, other: Pose) -> Pose:
        """Composition: ``self @ other`` maps ``other``'s frame into ``self``'s parent."""
        return Pose(
            self.position + self.rotation.apply(other.position), self.rotation * other.rotation
        )

    def inverse(self) -> Pose:
        inv = self.rotation.inv()
        return Pose(-inv.apply(self.position), inv)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Points (…×3) from this frame into the parent frame."""
        return self.position + self.rotation.apply(points)

    def apply_direction(self, directions: np.ndarray) -> np.ndarray:
        return self.rotation.apply(directions)

    def offset(self, deltas) -> Pose:
        """This pose moved by (ΔX … ΔC) in its own coordinates, like a KUKA RSI correction
        in the tool frame: translation along the tool axes, then the Euler rotation."""
        return self @ Pose.from_xyzabc(deltas)

    def distance(self, other: Pose) -> tuple[float, float]:
        """Translation (mm) and rotation angle (degrees) between two poses."""
        delta = self.inverse() @ other
        return float(np.linalg.norm(delta.position)), float(np.degrees(delta.rotation.magnitude()))


def interpolate(start: Pose, end: Pose, fractions) -> list[Pose]:
    """Poses between ``start`` (0) and ``end`` (1): linear in position, SLERP in rotation."""
    fractions = np.atleast_1d(np.asarray(fractions, float))
    slerp = Slerp([0.0, 1.0], Rotation.concatenate([start.rotation, end.rotation]))
    rotations = slerp(np.clip(fractions, 0.0, 1.0))
    positions = start.position + np.outer(fractions, end.position - start.position)
    return [Pose(p, r) for p, r in zip(positions, rotations, strict=True)]


def pose_error(actual, wanted) -> np.ndarray:
    """How far the frame ``actual`` is from ``wanted`` (both X Y Z A B C in one parent
    frame), seen from ``wanted``: the translation along its axes (mm) and the rotation that
    remains (A B C, degrees). Component-wise differences are wrong once the poses are
    rotated: a part turned by 0.5° about its origin, 20 mm away, moves the tool's wanted
    position by 0.17 mm that is no error at all."""
    return (Pose.from_xyzabc(wanted).inverse() @ Pose.from_xyzabc(actual)).xyzabc()
