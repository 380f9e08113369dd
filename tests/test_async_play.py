"""Async steps landed through the joint play, on the manual-clock cell of
``tests/test_async_loop.py`` with gears: per joint a play of ±0.05 mm (the simulated
robot's), the shoulder and elbow carrying X and Z together. The reported pose is the
motors'; the sensors see the arm. Before the job the motors came down from above (the
program's PTP to VSD_NOMINAL), so every arm rests at the top of its band and a step up
reverses every joint: without the play known the motor creeps through the band at
Kp·|e| a sample."""

from __future__ import annotations

import numpy as np
import pytest

import tests.test_async_loop as loop
from simulators.physics.play import typical_joint_map
from vsd.control.joint_play import JointPlayModel
from vsd.control.play_step import ArmTracker
from vsd.daemon.jobs import JobFailedError

MAP = typical_joint_map()[:3, :3]
HALF = np.full(3, 0.05)
PLAY = loop.Play(MAP, HALF)
MODEL = JointPlayModel(("X", "Y", "Z"), ("A1", "A2", "A3"), MAP, HALF)
ABOVE = np.array([0.2, 0.2, 0.4])  # every joint ≥ 0.2 mm above the nominal pose
# the arms rest at the top of their bands, +0.05 mm a joint above the motors at zero; the
# part a few µm above that in every joint: the motors must go up across the whole band
UP = np.linalg.solve(MAP, HALF + np.array([0.003, 0.004, 0.003]))
STAND_BAND = loop.TOLERANCE / 4


# what the robot reports at zero correction (RIst): the built-in cell's working point
HOME = np.array([1200.0, -350.0, 900.0, 0.0, 0.0, 0.0])


def _known_arm(home: np.ndarray | None = None) -> ArmTracker:
    """The tracker after the previous job, which ended with the motors at ``ABOVE`` (it is
    fed the robot's reported pose, RIst)."""
    tracker = ArmTracker(MODEL)
    tracker.follow(0.5, ABOVE + (0.0 if home is None else home[:3]))  # the clock starts at 1
    return tracker


def _run(monkeypatch, part, arm=None, **options):
    return loop._correct(monkeypatch, part, noise=0.0002, play=PLAY, arm=arm, tool=ABOVE, **options)


@pytest.mark.parametrize("home", [None, HOME], ids=["pose = correction", "RIst"])
def test_a_step_that_reverses_every_joint_lands_in_one_step_with_the_play_known(monkeypatch, home):
    arm = _known_arm(home)
    result, error = _run(monkeypatch, UP, arm=arm, home=home)
    assert result["converged"] and result["verified"]
    assert result["joint_play"]["known at start"]
    assert result["steps"] == 1 and result["joint_play"]["landed"] == 1
    assert np.abs(error).max() <= STAND_BAND  # the arm landed inside the stand band
    step = result["run"]["steps"][0]
    sent = np.array(loop._correct.robot.moves[0][1])
    # the record says what was sent: the motors past the aim by the play
    assert np.allclose(step["total"], sent)
    assert np.abs(sent - np.array(step["arm_total"])).max() > 0.01


def test_the_same_part_without_the_play_known_creeps_through_the_band(monkeypatch):
    result, error = _run(monkeypatch, UP, timeout=30.0)
    assert result["converged"] and np.abs(error).max() <= loop.TOLERANCE
    assert "joint_play" not in result
    assert result["steps"] >= 10  # Kp·|e| a sample through a 0.1 mm band (90 here)


def test_an_unknown_arm_still_converges(monkeypatch):
    # the first job after the daemon's start: the tracker has never seen the motors
    for part in ([0.3, -0.2, 0.1], UP, [-0.05, 0.02, -0.08]):
        result, error = _run(monkeypatch, part, arm=ArmTracker(MODEL))
        assert result["converged"] and np.abs(error).max() <= loop.TOLERANCE
        assert not result["joint_play"]["known at start"]


def test_the_envelope_holds_with_the_motors_pushed_past_the_aim_at_its_edge(monkeypatch):
    # the arm must reach X 0.09 with the envelope at 0.1: the landing wants the motors
    # beyond it, the correction sent stops at the envelope, and the record says so
    envelope = 0.1
    with pytest.raises(JobFailedError):
        _run(monkeypatch, [0.09, 0.0, 0.0], arm=_known_arm(), envelope=envelope, timeout=2.0)
    sent = np.array([target for _, target, _ in loop._correct.robot.moves])
    assert len(sent) and np.abs(sent).max() <= envelope
    assert np.isclose(np.abs(sent).max(), envelope)  # it was pushed to the edge
    job = loop._correct.robot.moves[0][0]
    tools = np.array([tool for t, tool in loop._correct.cell.path if t >= job])
    assert np.abs(tools).max() <= envelope + 1e-12


def test_the_record_and_the_law_keep_what_was_sent(monkeypatch):
    result, _ = _run(monkeypatch, [0.3, -0.2, 0.1], arm=_known_arm())
    assert result["converged"]
    moves = [target for _, target, _ in loop._correct.robot.moves]
    stepped = [s for s in result["run"]["steps"] if "arm_total" in s]
    assert len(stepped) == len(moves) == result["steps"]
    for record, sent in zip(stepped, moves, strict=True):
        assert np.allclose(record["total"], sent)
        executed = np.array(record["executed"])
        assert np.allclose(record["correction"], sent - executed)
    assert np.allclose(result["total"], moves[-1])  # the converged total stands there


def test_without_play_the_landing_is_the_plain_step(monkeypatch):
    # a model whose joints have no play: the same steps as the loop without it
    plain, _ = loop._correct(monkeypatch, [0.3, -0.2, 0.1], noise=0.0005)
    no_play = JointPlayModel(("X", "Y", "Z"), ("A1", "A2", "A3"), MAP, np.zeros(3))
    tracked, _ = loop._correct(monkeypatch, [0.3, -0.2, 0.1], noise=0.0005, arm=ArmTracker(no_play))
    assert tracked["steps"] == plain["steps"]
    for a, b in zip(plain["run"]["steps"], tracked["run"]["steps"], strict=True):
        assert np.allclose(a["total"], b["total"], atol=1e-9)


# a part 30–40 µm above the arms in every joint, outside the tolerance (sync steps on
# every measurement inside it too, until the hold is met)
FAR = np.linalg.solve(MAP, HALF + np.array([0.03, 0.04, 0.03]))


@pytest.mark.parametrize("known", [True, False])
def test_sync_lands_through_the_play_too(monkeypatch, known):
    # sync: the robot stands at each measurement; each look of its settling feeds the
    # tracker, and the step lands from where the arm stands: 1 step there, then the
    # hold's (3 in all; 7 without the play known, below)
    arm = _known_arm() if known else ArmTracker(MODEL)
    result, error = _run(monkeypatch, FAR, arm=arm, mode="sync", timeout=30.0)
    assert result["converged"] and np.abs(error).max() <= loop.TOLERANCE
    assert result["joint_play"]["known at start"] is known
    if known:
        assert result["steps"] <= 3 and result["joint_play"]["landed"] == result["steps"]


def test_sync_without_the_play_known_takes_the_band_in_steps(monkeypatch):
    result, _ = _run(monkeypatch, FAR, mode="sync", timeout=30.0)
    assert result["converged"] and result["steps"] >= 6


def test_a_loop_that_sees_one_telegram_in_three_still_lands_in_one_step(monkeypatch):
    # a loaded machine's loop skips telegrams: the tracker fills in the ramp it told
    result, error = _run(monkeypatch, UP, arm=_known_arm(), every=3)
    assert result["converged"] and result["steps"] == 1
    assert np.abs(error).max() <= STAND_BAND


def _with_gain(monkeypatch, gain: float) -> None:
    config = loop._config

    def configured(*args, **kwargs):
        out = config(*args, **kwargs)
        out.control.gain = gain
        return out

    monkeypatch.setattr(loop, "_config", configured)


def test_a_low_gain_step_just_outside_the_tolerance_moves_the_arm(monkeypatch):
    # Kp 0.1, the part 10.5 µm above the arms in X: each step reverses the shoulder and
    # the elbow by a fraction of the stand band — left alone, the robot stood still just
    # inside the tolerance (7 µm off) and the hold ran there
    _with_gain(monkeypatch, 0.1)
    part = np.linalg.solve(MAP, HALF) + np.array([1.05 * loop.TOLERANCE, 0.0, 0.0])
    result, error = _run(monkeypatch, part, arm=_known_arm(), timeout=10.0)
    assert result["converged"] and np.abs(error).max() <= loop.TOLERANCE / 2
    assert result["joint_play"]["landed"] >= 1
