"""3964R jobs after a fault (issue 17): the jobs loop outlives any exception, a fault of the
cell or of the serial line mid-job ends that job safely, the daemon recovers over 3964R as
over RSI, and the next job converges. Moves never leave the envelope.

The fault scenarios run on the simulated cell (the KRL program stand-in on a pty) from a
model trained_3964r once over 3964R."""

from __future__ import annotations

import asyncio
import json
import shutil
import time
from types import SimpleNamespace

import numpy as np
import pytest

from simulators.simulated_cell import Simulation, run
from vsd.config.models import ControlConfig, TrainingConfig
from vsd.daemon.jobs import JobFailedError
from vsd.daemon.serial_jobs import (
    APPROACH,
    POSE_TOLERANCE,
    StopAndGoTraining,
    checked_goal,
    move_inside,
    stop_and_go_plan,
)
from vsd.daemon.states import FAULT, READY
from vsd.model_store import ModelStore


def _quiet(_text: str) -> None:
    pass


# -- moves inside the envelope (sans I/O) --------------------------------------------------


def test_a_training_range_beyond_the_envelope_never_commands_beyond_it():
    """``training.range: {X: 80}`` with envelope 5: the first MOVE was -100 (issue 17)."""
    plan = stop_and_go_plan({"X": 80.0, "Y": 2.0}, {"X": 5.0, "Y": 5.0}, 9)
    targets = np.array([target for _, target, _ in plan])
    assert np.abs(targets[:, 0]).max() == pytest.approx(5.0)  # the approach point
    assert np.abs(targets).max() <= 5.0 + 1e-12
    first = [t[0] for dof, t, _ in plan if dof == "X"]
    assert first[0] == pytest.approx(-5.0) and len(set(np.round(first, 9))) == 10  # all new
    # a range inside the envelope is kept as it is
    y = [t[1] for dof, t, _ in plan if dof == "Y"]
    assert y[0] == pytest.approx(-APPROACH * 2.0) and max(y) == pytest.approx(2.0)


def test_the_stop_and_go_training_of_a_cell_caps_its_moves_and_says_so():
    """The daemon's training object with the typed sections (a range the configuration
    check refuses, here built past it): every planned target inside the envelope."""
    said: list[str] = []
    config = SimpleNamespace(
        dofs=SimpleNamespace(train=["X", "Y"]),
        training=TrainingConfig(range={"X": 80.0}),
        control=ControlConfig(envelope={"X": 5.0}),
    )
    training = StopAndGoTraining(SimpleNamespace(config=config, say=said.append), 9)
    reach = np.abs(np.array([target for _, target, _ in training.plan])).max(axis=0)
    np.testing.assert_allclose(reach, [5.0, APPROACH * 2.0, 0, 0, 0, 0])
    assert said == ["  training X: range capped to ±4 by the envelope"]


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), 0.0, -1.0])
def test_a_training_plan_with_an_unusable_range_or_envelope_is_refused(bad):
    with pytest.raises(JobFailedError, match="not usable"):
        stop_and_go_plan({"X": bad}, {"X": 5.0}, 9)
    with pytest.raises(JobFailedError, match="not usable"):
        stop_and_go_plan({"X": 2.0}, {"X": bad}, 9)


def test_every_move_goal_is_checked_non_finite_fails_and_beyond_is_clipped():
    envelope = [5.0, 5.0, 5.0, 0.5, 0.5, 0.5]
    np.testing.assert_allclose(
        checked_goal([100, -100, 1, 0, 0, 2], envelope), [5, -5, 1, 0, 0, 0.5]
    )
    for bad in (float("nan"), float("inf")):
        with pytest.raises(JobFailedError):
            checked_goal([0, 0, bad, 0, 0, 0], envelope)
        with pytest.raises(JobFailedError):
            checked_goal([0] * 6, [5, 5, 5, bad, 0.5, 0.5])


ENVELOPE = [5.0, 5.0, 5.0, 0.5, 0.5, 0.5]


def test_a_robot_outside_the_envelope_is_not_moved_back_the_job_fails():
    """A CORR from X = 6 (envelope 5): clipping the goal alone gave a MOVE of -1 mm,
    a move the controller never asked for; now the job fails."""
    for pose in ([6.0, 0, 0, 0, 0, 0], [0, 0, -5.01, 0, 0, 0], [0, 0, 0, 0, 0, 0.6]):
        with pytest.raises(JobFailedError, match="outside the envelope") as failure:
            move_inside(pose, [0.1, 0, 0, 0, 0, 0], ENVELOPE)
        assert failure.value.event == "control_failed"


def test_a_robot_inside_the_envelope_moves_at_most_to_its_edge():
    edge = [5.0 + POSE_TOLERANCE / 2, 0, 0, 0, 0, 0]  # as the robot reports the edge
    np.testing.assert_allclose(
        move_inside(edge, [0.1] * 6, ENVELOPE), [-POSE_TOLERANCE / 2] + [0.1] * 3 + [0.1] * 2
    )
    np.testing.assert_allclose(
        move_inside([4.9, 0, 0, 0.45, 0, 0], [1.0, -0.2, 0, 0.2, 0, 0], ENVELOPE),
        [0.1, -0.2, 0, 0.05, 0, 0],
    )
    with pytest.raises(JobFailedError):
        move_inside([0.0] * 6, [float("nan")] + [0.0] * 5, ENVELOPE)


# -- faults on the simulated cell ----------------------------------------------------------


@pytest.fixture(scope="module")
def trained_3964r(tmp_path_factory):
    storage = tmp_path_factory.mktemp("trained_3964r-3964r")
    asyncio.run(run(Simulation(cycles=0, seed=1, link="3964r", storage=storage), _quiet))
    return storage


def _from(trained_3964r, tmp_path) -> Simulation:
    storage = tmp_path / "cell"
    shutil.copytree(trained_3964r, storage)
    return Simulation(cycles=0, seed=1, link="3964r", storage=storage, retrain=False)


async def _until(check, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not check():
        assert time.monotonic() < deadline, what
        await asyncio.sleep(0.02)


async def _moves(hardware) -> int:
    return (await hardware.acall("program"))["moves"]


async def _fault_then_converge(hardware, daemon, program, fault, heal):
    """A correction job, ``fault`` once the robot made the job's first move (mid-job: a
    fault at the job's first instant, before any step, is not this scenario), ``heal`` once
    the job failed; then the cell must recover and the next job converge."""
    await hardware.acall("place", [0.6, -0.5, 0.4, 0, 0, 0], {})
    done = len(daemon.results)
    job = asyncio.create_task(program.correct())  # a program run of its own: moves from 0
    await _until(lambda: daemon.states.state == "controlling", 30, "the job did not start")
    deadline = time.monotonic() + 30
    while await _moves(hardware) < 1:
        assert time.monotonic() < deadline, "the job made no move"
        await asyncio.sleep(0.02)
    await fault()
    await _until(lambda: len(daemon.results) > done, 60, "the job did not fail")
    failed = daemon.results[done]
    await heal()
    await job  # the robot program ended (stopped on FAIL, or gave up on the line)
    states = [t.target for t in daemon.states.history]
    await _until(lambda: daemon.states.state == READY, 30, "the cell did not recover")
    again = await program.correct()
    truth = np.array(await hardware.acall("truth"))[:3]
    jobs_alive = not daemon._tasks[-1].done()
    return failed, states, again, truth, jobs_alive


def test_a_sensor_fault_mid_job_over_3964r_is_recovered_and_the_next_job_converges(
    trained_3964r, tmp_path
):
    async def scenario(hardware, daemon, program):
        async def fault():  # the only sensors that see Y (the side laser, the camera), for
            # longer than a measurement waits for them (their FreshWait: 0.5 s, 0.72 s)
            await hardware.acall("silence", "dy", 2.5)
            await hardware.acall("silence", "camera", 2.5)

        async def heal():
            pass

        return await _fault_then_converge(hardware, daemon, program, fault, heal)

    failed, states, again, truth, alive = asyncio.run(
        run(_from(trained_3964r, tmp_path), _quiet, scenario)
    )
    assert not failed["ok"] and "dy" in failed["reason"]
    assert FAULT in states and alive
    # the failed job's steps are stored as a converged one's are (why it failed, where)
    runs = [json.loads(p.read_text()) for p in (tmp_path / "cell" / "controls").glob("*.json")]
    failed_runs = [r for r in runs if not r["converged"]]
    assert len(failed_runs) == 1 and "dy" in failed_runs[0]["reason"], runs
    assert failed_runs[0]["steps"] and failed_runs[0]["signals"][4] == "dy"
    assert again["ok"] and again["converged"], again
    assert np.abs(truth).max() < 0.01


def test_a_serial_line_fault_mid_job_is_recovered_and_the_next_job_converges(
    trained_3964r, tmp_path
):
    async def scenario(hardware, daemon, program):
        async def fault():  # the robot's side of the line goes dead; its program gives up
            await hardware.acall("line_faults", {"mute": 1.0}, 1.0)

        async def heal():
            await hardware.acall("line_faults", {}, 30.0)

        return await _fault_then_converge(hardware, daemon, program, fault, heal)

    failed, states, again, truth, alive = asyncio.run(
        run(_from(trained_3964r, tmp_path), _quiet, scenario)
    )
    assert not failed["ok"] and "3964R" in failed["reason"], failed
    assert FAULT in states and alive
    assert again["ok"] and again["converged"], again
    assert np.abs(truth).max() < 0.01


def test_a_simulated_3964r_cell_that_has_a_model_trains_again_when_asked(trained_3964r, tmp_path):
    """`vsd simulate --link 3964r` a second time on the same storage: the robot program
    trains only when the daemon has no model or the operator asked, so the simulation asks
    as an operator would (it failed with "training default failed: converged")."""
    storage = tmp_path / "cell"
    shutil.copytree(trained_3964r, storage)
    sim = Simulation(cycles=0, seed=1, link="3964r", storage=storage)  # retrain: the default
    out = asyncio.run(run(sim, _quiet))
    assert out["trainings"] == 1
    assert ModelStore(storage / "models").load().version == 2


def test_a_robot_that_falls_silent_between_requests_fails_the_correction_after_its_time_out():
    # a correction runs and the robot sends nothing more (it is moving, then its program
    # gave up or the line died): with no answer outstanding no send can fail, so before,
    # the loop waited for a request for ever and the cell said "controlling"
    from types import SimpleNamespace

    from vsd.daemon.serial_jobs import SILENT_GRACE, SerialJobs

    failures = []
    daemon = SimpleNamespace(job_failed=failures.append)
    jobs = SerialJobs(daemon)
    jobs.control = SimpleNamespace(timeout=0.05, run_so_far=lambda: {"steps": []})
    jobs.control_started = time.monotonic()

    class SilentRobot:
        async def request(self):
            await asyncio.sleep(3600)

    started = time.monotonic()
    assert asyncio.run(jobs._next_request(SilentRobot())) is None
    assert time.monotonic() - started >= 0.05 + SILENT_GRACE - 0.01  # not before its time-out
    assert [f.event for f in failures] == ["link_lost"] and jobs.control is None
    assert "no request from the robot" in str(failures[0])


@pytest.mark.parametrize("job", ["training", "reteach"])
def test_a_robot_that_falls_silent_during_a_training_or_re_teach_fails_that_job(job):
    # the robot moves to a stop of the training (or the re-teach) and sends nothing more:
    # the cell said "training" for ever; now the job fails once the robot has been silent
    # for longer than a whole correction may take (a stop's move is far shorter)
    from types import SimpleNamespace

    from vsd.daemon.serial_jobs import SILENT_GRACE, SerialJobs

    failures = []
    daemon = SimpleNamespace(
        job_failed=failures.append, config=SimpleNamespace(control=SimpleNamespace(timeout=0.05))
    )
    jobs = SerialJobs(daemon)
    setattr(jobs, job, SimpleNamespace())

    class SilentRobot:
        async def request(self):
            await asyncio.sleep(3600)

    started = time.monotonic()
    assert asyncio.run(jobs._next_request(SilentRobot())) is None
    assert time.monotonic() - started >= 0.05 + SILENT_GRACE - 0.01
    assert [f.event for f in failures] == ["link_lost"] and getattr(jobs, job) is None
    assert "no request from the robot" in str(failures[0])
    assert failures[0].job == ("nominal" if job == "reteach" else None)
