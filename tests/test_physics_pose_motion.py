"""Poses (KUKA X Y Z A B C as rigid transforms, SLERP) and trapezoid motion profiles."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from simulators.physics.example import HOME, example_cell
from simulators.physics.motion import Trapezoid
from simulators.physics.pose import Pose, interpolate, pose_error

angles = st.tuples(
    st.floats(-1000, 1000),
    st.floats(-1000, 1000),
    st.floats(-1000, 1000),
    st.floats(-179, 179),
    st.floats(-89, 89),
    st.floats(-179, 179),
)


def test_kuka_angles_rotate_about_z_then_y_then_x():
    a_only = Pose.from_xyzabc([0, 0, 0, 90, 0, 0])
    np.testing.assert_allclose(a_only.apply([1.0, 0, 0]), [0, 1.0, 0], atol=1e-12)
    b_only = Pose.from_xyzabc([0, 0, 0, 0, 90, 0])
    np.testing.assert_allclose(b_only.apply([0, 0, 1.0]), [1.0, 0, 0], atol=1e-12)
    c_only = Pose.from_xyzabc([0, 0, 0, 0, 0, 90])
    np.testing.assert_allclose(c_only.apply([0, 1.0, 0]), [0, 0, 1.0], atol=1e-12)
    # intrinsic Z-Y'-X'': the matrix is Rz(A)·Ry(B)·Rx(C)
    a, b, c = np.radians([30.0, 20.0, 10.0])
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rx = np.array([[1, 0, 0], [0, np.cos(c), -np.sin(c)], [0, np.sin(c), np.cos(c)]])
    pose = Pose.from_xyzabc([1, 2, 3, 30, 20, 10])
    np.testing.assert_allclose(pose.matrix()[:3, :3], rz @ ry @ rx, atol=1e-12)


@given(angles)
@settings(max_examples=100)
def test_xyzabc_round_trip_and_inverse(values):
    pose = Pose.from_xyzabc(values)
    np.testing.assert_allclose(pose.xyzabc(), values, atol=1e-7)
    identity = pose @ pose.inverse()
    np.testing.assert_allclose(identity.matrix(), np.eye(4), atol=1e-9)
    np.testing.assert_allclose((pose @ Pose.identity()).matrix(), pose.matrix(), atol=1e-12)


def test_an_offset_moves_along_the_tool_axes():
    tool = Pose.from_xyzabc([100, 0, 0, 90, 0, 0])  # tool X points along base Y
    moved = tool.offset([5, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(moved.position, [100, 5, 0], atol=1e-12)
    assert tool.distance(moved) == pytest.approx((5.0, 0.0), abs=1e-12)


def test_slerp_interpolation_keeps_constant_angular_speed():
    start = Pose.from_xyzabc([0, 0, 0, 0, 0, 0])
    end = Pose.from_xyzabc([10, 0, 0, 90, 0, 0])
    poses = interpolate(start, end, np.linspace(0, 1, 5))
    np.testing.assert_allclose([p.xyzabc()[3] for p in poses], [0, 22.5, 45, 67.5, 90], atol=1e-9)
    np.testing.assert_allclose([p.position[0] for p in poses], [0, 2.5, 5, 7.5, 10])


@pytest.mark.parametrize(
    ("distance", "v", "a"), [(10.0, 2.0, 4.0), (-0.2, 2.0, 4.0), (3.0, 0.1, 1.0)]
)
def test_trapezoid_respects_its_limits_and_arrives(distance, v, a):
    move = Trapezoid(distance, v, a)
    t = np.linspace(-0.1, move.duration + 0.1, 4001)
    s = np.array([move.position(x) for x in t])
    speed = np.array([move.speed(x) for x in t])
    assert s[0] == 0.0 and s[-1] == pytest.approx(distance)
    assert np.all(np.abs(speed) <= v + 1e-12)
    dt = t[1] - t[0]
    assert np.all(np.abs(np.diff(speed)) <= a * dt + 1e-9)
    # speed is the derivative of the position
    np.testing.assert_allclose(np.gradient(s, t)[5:-5], speed[5:-5], atol=a * dt * 2)
    # monotone towards the target
    assert np.all(np.diff(s) * np.sign(distance) >= -1e-12)


def test_a_short_move_is_a_triangle():
    move = Trapezoid(0.2, max_speed=2.0, max_acceleration=4.0)
    assert move.peak_speed == pytest.approx(np.sqrt(0.2 * 4.0))
    assert move.duration == pytest.approx(2 * move.peak_speed / 4.0)


def test_the_pose_error_is_seen_from_where_the_tool_should_be():
    wanted = [100.0, 0.0, 50.0, 90.0, 0.0, 0.0]  # turned by 90° about Z
    np.testing.assert_allclose(pose_error(wanted, wanted), 0, atol=1e-12)
    # 0.01 mm off along the base's X is 0.01 mm along the wanted frame's −Y
    off = [100.01, 0.0, 50.0, 90.0, 0.0, 0.0]
    np.testing.assert_allclose(pose_error(off, wanted), [0, -0.01, 0, 0, 0, 0], atol=1e-9)
    # a rotation left over, about the wanted frame's own axes
    turned = (Pose.from_xyzabc(wanted) @ Pose.from_xyzabc([0, 0, 0, 0, 0.02, 0])).xyzabc()
    np.testing.assert_allclose(pose_error(turned, wanted), [0, 0, 0, 0, 0.02, 0], atol=1e-9)


def test_a_rotated_part_carries_the_wanted_tool_pose_with_it():
    """A part turned about its own origin: the tool that follows it exactly has no error,
    although component by component it is off (what the ground truth used to say)."""
    cell = example_cell(camera=False)
    offset = np.array([0.3, -0.2, 0.1, 0.5, -0.3, 0.2])
    cell.place_work_object(offset)
    wanted = cell.wanted_tool_pose(HOME)
    naive = wanted - (np.asarray(HOME) + offset)
    assert np.abs(naive[:3]).max() > 0.05  # the part's origin is not the tool's
    np.testing.assert_allclose(pose_error(wanted, wanted), 0, atol=1e-9)
    np.testing.assert_allclose(wanted[3:], offset[3:], atol=1e-9)  # HOME is not rotated
    # a translated part: the wanted pose is HOME moved by the offset
    cell.place_work_object([0.4, 0.1, -0.2, 0, 0, 0])
    np.testing.assert_allclose(cell.wanted_tool_pose(HOME), np.add(HOME, [0.4, 0.1, -0.2, 0, 0, 0]))
