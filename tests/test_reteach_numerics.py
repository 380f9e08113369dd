"""The nominal re-teach's numerics (vsd.control.nominal) on plain arrays."""

import numpy as np
import pytest

from vsd.control.nominal import check_sensitivity, new_nominal

DOFS = ["X", "Y", "Z"]
SIGNALS = ["dz1", "dz2", "dz3", "dx", "dy", "hole_x", "hole_y"]
# rows: DOFs; columns: signals (ΔS = Fᵀ Δr)
F = np.array(
    [
        [0.0, 0.0, 0.0, -1.0, 0.0, -1.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, -1.0, 0.0, -1.0],
        [-1.0, -1.0, -1.0, 0.0, 0.0, 0.0, 0.0],
    ]
)
S0 = np.array([25.0, 25.0, 25.0, 30.0, 20.0, 0.0, 0.0])
NOISE = np.full(7, 0.001)


def test_a_swapped_sensor_gets_its_new_s0_and_the_robots_own_deviation_is_taken_out():
    deviation = np.array([0.12, -0.08, 0.15])  # the robot came back off its trained pose
    measured = S0 + F.T @ deviation
    measured[0] += 0.3  # dz1 replaced: mounted 0.3 mm further away
    found = new_nominal(F, DOFS, SIGNALS, S0, NOISE, measured, groups=[["hole_x", "hole_y"]])
    assert found.retaught == ["dz1"]
    np.testing.assert_allclose(found.pose_deviation, deviation, atol=1e-9)
    np.testing.assert_allclose(found.shift, [0.3, 0, 0, 0, 0, 0, 0], atol=1e-9)
    assert "dz1" not in found.reference


def test_named_signals_only_are_retaught_the_others_keep_their_s0():
    deviation = np.array([0.0, 0.05, -0.1])
    measured = S0 + F.T @ deviation
    measured[5] -= 0.2  # the camera moved
    measured[6] += 0.1
    found = new_nominal(F, DOFS, SIGNALS, S0, NOISE, measured, named=["hole_x", "hole_y"])
    assert found.retaught == ["hole_x", "hole_y"]
    np.testing.assert_allclose(found.shift, [0, 0, 0, 0, 0, -0.2, 0.1], atol=1e-9)


def test_a_changed_sensitivity_is_named_and_an_unchanged_one_is_not():
    h = 0.25
    changed = F.copy()
    changed[:, 3] *= 0.7  # dx: another sensor type, 30 % less sensitive
    changed[0, 0] = 0.2  # dz1 turned on its mount: it now sees X
    rng = np.random.default_rng(1)
    plus = np.array([S0 + changed.T @ (h * e) for e in np.eye(3)]) + rng.normal(0, 1e-4, (3, 7))
    minus = np.array([S0 - changed.T @ (h * e) for e in np.eye(3)])
    check = check_sensitivity(F, SIGNALS, NOISE, [0, 1, 2], [h] * 3, plus, minus, samples=100)
    assert check.changed == ["dz1", "dx"]
    assert check.relative[3] == pytest.approx(0.3, abs=0.01)
    unchanged = check_sensitivity(F, SIGNALS, NOISE, [0, 1, 2], [h] * 3, S0 + F * h, S0 - F * h)
    assert unchanged.changed == []


def test_a_signal_without_values_keeps_its_s0_and_a_named_one_is_refused():
    measured = S0 + F.T @ np.array([0.05, 0.0, -0.05])
    measured[0] += 0.3
    measured[5] = np.nan  # the camera lost its frames meanwhile
    found = new_nominal(F, DOFS, SIGNALS, S0, NOISE, measured, groups=[["hole_x", "hole_y"]])
    assert found.retaught == ["dz1"] and found.missing == ["hole_x"]
    assert found.s0[5] == S0[5] and found.shift[0] == pytest.approx(0.3)
    with pytest.raises(ValueError, match="hole_x"):
        new_nominal(F, DOFS, SIGNALS, S0, NOISE, measured, named=["hole_x"])
