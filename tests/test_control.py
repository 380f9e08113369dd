"""The control law, sensor failure during control, the cell state machine, and a closed loop
on the cell physics: trained, identified, then production cycles that must converge."""

from __future__ import annotations

import numpy as np
import pytest

from simulators.physics.example import HOME, example_cell, example_signals
from simulators.physics.play import JointPlay, typical_joint_map
from simulators.physics.robot import RobotConfig
from simulators.trace import SyntheticPlan, record_training
from vsd.control.law import ControllerSettings, ProportionalController
from vsd.control.observability import rederive
from vsd.daemon.states import (
    CONTROLLING,
    FAULT,
    IDLE,
    READY,
    CellStateMachine,
    TransitionRefusedError,
)
from vsd.identification.methods import identify
from vsd.identification.problem import IdentificationProblem


def test_a_step_is_kp_of_the_way_and_converges_after_the_hold_time():
    J = np.eye(3)
    controller = ProportionalController(J, ["X", "Y", "Z"], ControllerSettings(gain=0.5, hold=0.2))
    step = controller.step(np.array([1.0, -2.0, 0.0]), 0.0)
    np.testing.assert_allclose(step.correction, [-0.5, 1.0, 0.0])
    assert not step.converged
    assert not controller.step(np.full(3, 0.005), 1.0).converged  # inside, not long enough
    assert controller.step(np.full(3, 0.005), 1.25).converged


def test_a_step_that_leaves_the_hold_to_its_caller_always_moves():
    # async judges the stop criterion on standing samples itself (vsd.control.hold)
    controller = ProportionalController(np.eye(1), ["X"], ControllerSettings(gain=0.5, hold=0.0))
    step = controller.step(np.array([0.004]), 0.0, judge_hold=False)
    assert not step.converged
    np.testing.assert_allclose(step.correction, [-0.002])
    assert controller.step(np.array([0.004]), 0.0).converged  # the law's own hold: at once


@pytest.mark.parametrize("hold", [-0.1, float("nan")])
def test_a_negative_or_nan_hold_time_is_refused(hold):
    with pytest.raises(ValueError, match="hold"):
        ControllerSettings(hold=hold)


def test_rotations_follow_the_great_circle_and_the_envelope_holds():
    dofs = ["X", "A", "B", "C"]
    settings = ControllerSettings(gain=0.5, envelope={"X": 1.0, "C": 30.0})
    controller = ProportionalController(np.eye(4), dofs, settings)
    step = controller.step(np.array([10.0, 0.0, 0.0, 20.0]), 0.0)
    assert step.correction[0] == pytest.approx(-1.0) and step.clipped  # envelope
    assert step.correction[3] == pytest.approx(-10.0, abs=1e-9)  # one axis: plain half
    both = ProportionalController(np.eye(4), dofs, ControllerSettings(gain=0.5))
    move = both.step(np.array([0.0, 0.0, 0.4, 0.4]), 0.0).correction
    # half of a combined rotation: close to half each for small angles, not exactly
    assert move[2] == pytest.approx(-0.2, abs=1e-3) and move[3] == pytest.approx(-0.2, abs=1e-3)
    with pytest.raises(ValueError):
        ControllerSettings(gain=1.5)


def test_a_failed_sensor_is_deactivated_while_the_rest_can_see_every_dof():
    F = np.array([[1.0, 0.0, 0.9, 0.0], [0.0, 1.0, 0.0, 0.8]])
    signals = ["a", "b", "c", "d"]
    ok = rederive(F, ["X", "Y"], signals, failed={"a"})
    assert ok.observable and np.all(ok.J[0] == 0)
    np.testing.assert_allclose(F[:, [1, 2, 3]] @ ok.J[[1, 2, 3]], np.eye(2), atol=1e-12)
    blind = rederive(F, ["X", "Y"], signals, failed={"a", "c"})
    assert not blind.observable and "no working signal sees X" in blind.reason
    with pytest.raises(ValueError):
        rederive(F, ["X", "Y"], signals, failed={"zz"})


def test_fewer_working_signals_than_dofs_never_see_every_dof():
    # one laser left that sees X, and Y and Z only through identification noise (1e-4):
    # J over it is 1×3, whose one singular value made κ = 1, "observable", and Y and Z were
    # estimated as zero (seen on the simulated cell with only dx's values at hand)
    F = np.array([[1.0, 0.0, 0.0, 0.9], [1e-4, 1.0, 0.0, 0.0], [-1e-4, 0.0, 1.0, 0.0]])
    found = rederive(F, ["X", "Y", "Z"], ["a", "b", "c", "d"], failed={"b", "c", "d"})
    assert not found.observable and found.condition == np.inf


def test_the_state_machine_refuses_jobs_in_the_wrong_state_and_logs_transitions():
    seen = []
    cell = CellStateMachine(listeners=[seen.append])
    with pytest.raises(TransitionRefusedError, match="'correct' is not possible while idle"):
        cell.handle("correct")
    for event in ("train", "nominal_done", "training_done", "identified", "correct"):
        cell.handle(event, reason="test")
    assert cell.state == CONTROLLING and len(seen) == 5
    cell.handle("link_lost", reason="no telegram for 20 ms")
    assert cell.state == FAULT
    assert cell.handle("recovered").target == READY  # a model exists
    fresh = CellStateMachine()
    fresh.handle("train")
    assert fresh.handle("abort").target == IDLE


def test_closed_loop_on_the_physics_converges_to_a_hundredth_despite_play():
    """Train X Y Z on the five laser distance sensors, identify, then move the part and
    correct, stop-and-go (as over 3964R): the tool must end within 0.01 mm of where the
    moved part wants it, although every joint has 0.05 mm of play."""
    play = JointPlay([0.05] * 6, typical_joint_map())
    cell = example_cell(
        robot=RobotConfig(home=HOME, play=play, seed=1), seed=1, noise=0.5, camera=False
    )
    signals = [s for s in example_signals(camera=False) if s.evaluation == "distance"]
    plan = SyntheticPlan(dofs=("X", "Y", "Z"), speeds=(2.0,), amplitude=dict.fromkeys("XYZ", 2.0))
    trace, _ = record_training(cell, signals, plan)
    result = identify(IdentificationProblem.from_trace(trace), "weighted")
    home = cell.robot.home.copy()

    def deviations():
        cell.run_for(0.05)  # let the sensors sample the pose the robot came to rest at
        values = [
            np.mean([cell.latest(s.sensor).data.distance[0] for _ in range(1)]) for s in signals
        ]
        return np.array(values) - trace.s0

    rng = np.random.default_rng(7)
    for _ in range(3):
        offset = np.zeros(6)
        offset[:3] = rng.uniform(-1.0, 1.0, 3)
        cell.place_work_object(offset)
        controller = ProportionalController(
            result.J, list(plan.dofs), ControllerSettings(gain=0.8, hold=0.0)
        )
        target = cell.robot.reported_pose()
        for k in range(30):
            step = controller.step(deviations(), float(k))
            if step.converged:
                break
            target[:3] += step.correction
            cell.robot.move_to(target)
            while not cell.robot.at_rest:
                cell.run_for(cell.robot.config.cycle)
        assert step.converged, step.error
        # ground truth: the part moved by offset, so the tool should stand at home + offset
        true_error = cell.robot.true[:3] - (home[:3] + offset[:3])
        assert np.all(np.abs(true_error) < 0.01), true_error
