"""Evaluations: synthetic profiles with known edges, steps, angles and gaps (noise, missing
points, shadows, spikes), profiles from the physics model, and distances."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from simulators.physics.example import example_cell
from vsd.evaluation.distance import median_distance
from vsd.evaluation.profile import base_line_angle, edge_position, gap_width, step_height

SPACING = 0.1


def _profile(rng, edge=10.03, near=80.0, far=100.0, noise=0.01, width=40.0):
    x = np.arange(-width / 2, width / 2, SPACING) + 10.0
    z = np.where(x < edge, far, near) + noise * rng.standard_normal(len(x))
    return x, z


@pytest.mark.parametrize("edge", [10.0, 10.03, 10.051, 9.97])
def test_edge_position_is_finer_than_the_point_spacing(rng, edge):
    errors = []
    for _ in range(20):
        x, z = _profile(rng, edge=edge)
        result = edge_position(x, z)
        assert result.ok
        errors.append(result.value - edge)
    assert np.abs(errors).max() <= SPACING / 2 + 1e-9  # at worst half a point off


def test_edge_survives_missing_points_and_a_shadow(rng):
    x, z = _profile(rng)
    z[rng.random(len(z)) < 0.2] = np.nan  # 20 % missing
    z[(x > 10.5) & (x < 11.5)] = np.nan  # a shadow beside the step
    assert edge_position(x, z).value == pytest.approx(10.03, abs=0.6)
    assert step_height(x, z).value == pytest.approx(20.0, abs=0.02)


def test_wall_spots_pin_the_edge_exactly(rng):
    x, z = _profile(rng, edge=10.0)
    wall = np.full(8, 10.0), np.linspace(82, 98, 8)  # spots on the step's face
    xs, zs = np.concatenate([x, wall[0]]), np.concatenate([z, wall[1]])
    assert edge_position(xs, zs).value == pytest.approx(10.0, abs=1e-9)


def test_a_wall_with_one_spot_between_the_plateaus_still_has_its_edge(rng):
    """The simulated stripe at negative X in the positions cell's training: three spots on
    the step's face, one in the middle band and two near the plateaus' levels. The corner
    spot's neighbour towards the far plateau was a wall spot, not a plateau spot, and the
    profile had "no spot beyond the corner" — edge_x missing at a fifth of the positions
    between X = −1.1 and 0 mm, and at the working point the linear range had no bins."""
    x, z = _profile(rng, edge=10.0, near=65.0, far=85.0)
    wall = np.full(3, 10.0), np.array([82.6, 75.3, 68.7])  # far, middle, near band
    xs, zs = np.concatenate([x, wall[0]]), np.concatenate([z, wall[1]])
    assert edge_position(xs, zs).value == pytest.approx(10.0, abs=SPACING / 2)


def test_a_flat_or_empty_profile_is_a_missing_value_with_a_reason(rng):
    x = np.arange(0, 10, SPACING)
    flat = edge_position(x, 50 + 0.01 * rng.standard_normal(len(x)))
    assert math.isnan(flat.value) and "no step" in flat.reason
    empty = edge_position(x, np.full(len(x), np.nan))
    assert not empty.ok
    assert not base_line_angle(x[:5], x[:5]).ok


@pytest.mark.parametrize("degrees", [0.0, 3.0, -12.5, 30.0])
def test_base_line_angle_ignores_spikes_and_a_step(rng, degrees):
    x = np.arange(-20, 20, SPACING)
    z = 100 + np.tan(np.radians(degrees)) * x + 0.01 * rng.standard_normal(len(x))
    z[rng.random(len(z)) < 0.05] += 5.0  # reflections
    z[x > 15] += 10.0  # a step at the end
    assert base_line_angle(x, z).value == pytest.approx(degrees, abs=0.02)


@pytest.mark.parametrize("degrees", [-3.0, 0.5, 2.0])
def test_base_line_angle_of_a_lap_joint_ignores_the_upper_sheet(rng, degrees):
    # a third of the view is the upper sheet, 20 mm above the base plate
    x = np.linspace(-32.0, 32.0, 1280)
    z = 100 + np.tan(np.radians(degrees)) * x + 0.01 * rng.standard_normal(len(x))
    z[x > 10.0] = 80.0 + 0.01 * rng.standard_normal(np.count_nonzero(x > 10.0))
    z[rng.choice(len(x), 5, replace=False)] += 20.0  # spikes
    assert base_line_angle(x, z).value == pytest.approx(degrees, abs=0.02)


def test_base_line_angle_with_repeated_x_values(rng):
    x = np.repeat(np.linspace(-20.0, 20.0, 200), 2)
    z = 50 + 0.1 * x + 0.01 * rng.standard_normal(len(x))
    assert base_line_angle(x, z).value == pytest.approx(np.degrees(np.arctan(0.1)), abs=0.02)


def test_gap_width_between_two_parts(rng):
    x = np.arange(-20, 20, SPACING)
    z = np.where((x > -1.52) & (x < 2.03), 110.0, 100.0) + 0.01 * rng.standard_normal(len(x))
    assert gap_width(x, z).value == pytest.approx(3.55, abs=SPACING)
    assert not gap_width(x, np.where(x > 0, 110.0, 100.0)).ok  # only one side


def test_edge_in_profiles_of_the_physics_model_follows_the_tool():
    cell = example_cell(noise=1.0, camera=False)
    home = cell.robot.home.copy()
    found = []
    for dx in (-1.0, 0.0, 1.5):
        cell.robot.move_to(home + [dx, 0, 0, 0, 0, 0])
        cell.run_for(1.0)
        profile = cell.latest("stripe").data
        found.append(edge_position(profile.x[0], profile.z[0]).value)
    # the edge moves opposite to the tool in the sensor frame, 1:1
    assert found[0] - found[1] == pytest.approx(1.0, abs=0.06)
    assert found[1] - found[2] == pytest.approx(1.5, abs=0.06)


@given(
    st.lists(st.one_of(st.floats(-1e3, 1e3), st.just(float("nan"))), min_size=1, max_size=30),
    st.integers(1, 10),
)
def test_median_distance_is_a_median_of_valid_values_or_a_reason(values, window):
    result = median_distance(values, window)
    recent = [v for v in values[-window:] if not math.isnan(v)]
    if recent:
        assert result.value == pytest.approx(float(np.median(recent)))
    else:
        assert not result.ok and "no valid value" in result.reason


def test_evaluations_are_configured_by_name_and_checked_at_configuration_time(rng):
    from vsd.evaluation.registry import EvaluationConfigError, evaluator

    x, z = _profile(rng)
    assert evaluator("step_height", min_step=2.0)((x, z)).value == pytest.approx(20, abs=0.02)
    assert evaluator("distance", window=3)([1.0, 5.0, 2.0, 3.0]).value == 3.0
    with pytest.raises(EvaluationConfigError, match="unknown evaluation"):
        evaluator("edge")
    with pytest.raises(EvaluationConfigError, match="no parameter window"):
        evaluator("edge_position", window=3)
    with pytest.raises(EvaluationConfigError, match="must be a number"):
        evaluator("gap_width", min_step="big")
