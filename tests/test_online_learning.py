"""The Jacobian that learns from production (vsd.identification.online): pure numerics on
simulated control jobs (the proportional controller of 7.2 on a linear cell)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from vsd.identification.online import (
    JobPairs,
    LearnSettings,
    OnlineJacobian,
    _weighted_without,
    job_pairs,
)

M, N = 3, 8
DOFS = ["X", "Y", "Z"]
SIGNALS = [f"s{j}" for j in range(N)]
SIGMA = np.full(N, 1e-3)


def weighted(F: np.ndarray) -> np.ndarray:
    return _weighted_without(F, SIGMA, np.ones(F.shape[1], bool))


def feature_matrix(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    while True:
        F = rng.normal(size=(M, N))
        if np.linalg.cond(F) < 20:
            return F


# joint-like axes of the robot's play (the simulated cell's shoulder and elbow share X and Z)
JOINTS = np.array([[0.0, 1.0, 0.0], [0.8, 0.0, 0.6], [-0.6, 0.0, 0.8]])


def control_job(
    F_true, J_used, rng, noise=1e-3, gain=0.7, tolerance=0.005, play=0.0, offset=1.0
) -> list[dict]:
    """One job's run record: a part off by up to ±``offset`` per DOF, control until
    converged. ``play``: half width of a dead zone per joint-like axis (``JOINTS``): the
    arm follows the commanded pose only once the slack is taken up, and after a reversal
    stands still while the motor crosses the band — the pose in the record is the
    commanded one, as the robot reports it."""
    part = rng.uniform(-offset, offset, M)
    pose, steps = np.zeros(M), []
    # the approach left the play anywhere in its band
    arm = JOINTS @ rng.uniform(-1, 1, M) * play if play else np.zeros(M)
    for _ in range(40):
        motor = JOINTS @ pose
        arm = np.clip(arm, motor - play, motor + play)
        true = np.linalg.solve(JOINTS, arm) if play else pose
        ds = F_true.T @ (true - part) + rng.normal(size=N) * noise
        error = J_used.T @ ds
        move = np.zeros(M) if np.abs(error).max() <= tolerance else -gain * error
        steps.append(
            {"ds": ds.tolist(), "correction": move.tolist(), "total": (pose + move).tolist()}
        )
        pose = pose + move
        if not move.any():
            break
    return steps


def learner(F0, **kwargs) -> OnlineJacobian:
    return OnlineJacobian(weighted(F0), F0, SIGMA, DOFS, SIGNALS, DOFS, np.full(M, 0.75), **kwargs)


def run_jobs(online, F_true, jobs: int, seed: int, noise=1e-3, **job):
    """Jobs controlled with the accepted model; the last candidate and verdict."""
    rng = np.random.default_rng(seed)
    J = online.J0.copy()
    candidate = verdict = None
    for _ in range(jobs):
        online.add_job(job_pairs(control_job(F_true, J, rng, noise, **job), N))
        candidate = online.candidate()
        if candidate is not None:
            verdict = online.judge(candidate, J)
            if verdict.accepted:
                J = candidate.J
    return J, candidate, verdict


def test_job_pairs_are_centred_on_the_jobs_clean_steps():
    steps = [
        {"ds": [1.0, 2.0], "correction": [-0.5], "total": [0.5]},  # measured at 1.0
        {"ds": [None, 1.0], "correction": [-0.2], "total": [0.3]},  # a failed signal: left out
        {"ds": [0.2, 0.4], "correction": [-0.1], "total": [0.2]},  # at 0.3
        {"ds": [0.0, 0.1], "correction": [0.0], "total": [0.2]},  # converged at 0.2
    ]
    pairs = job_pairs(steps, 2)
    np.testing.assert_allclose(pairs.dR, [[0.5], [-0.2], [-0.3]])
    np.testing.assert_allclose(pairs.dS, [[0.6, 7 / 6], [-0.2, -13 / 30], [-0.4, -11 / 15]])
    assert len(job_pairs(steps[:1], 2)) == 0


def test_too_few_jobs_make_no_candidate_and_bad_jobs_are_not_kept():
    online = learner(feature_matrix(0))
    assert online.candidate() is None
    assert not online.add_job(JobPairs(np.full((2, M), np.nan), np.zeros((2, N))))
    assert not online.add_job(JobPairs(np.zeros((2, M + 1)), np.zeros((2, N))))
    assert online.jobs == []


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_an_unchanged_cell_keeps_its_jacobian(seed):
    F = feature_matrix(seed)
    online = learner(F)
    _, candidate, verdict = run_jobs(online, F, 6, seed, noise=0.0)
    assert candidate.relearnt == () and candidate.untrusted == ()
    np.testing.assert_allclose(candidate.J, online.J0, atol=1e-8)
    assert verdict.accepted, verdict.reasons


@settings(max_examples=15, deadline=None)
@example(seed=29, signal=7, factor=0.8)  # J only 0.29× as far off: the column is right
@example(seed=1147, signal=0, factor=0.7)  # learnt at job 9, untrusted again at 11
@example(seed=359, signal=7, factor=0.7)  # never learnt; the RLS refinement moved J by 2.4e-4
@given(
    seed=st.integers(0, 10_000),
    signal=st.integers(0, N - 1),
    factor=st.sampled_from([0.7, 0.8, 1.2, 1.3]),
)
def test_a_changed_sensitivity_is_found_and_learnt(seed, signal, factor):
    F = feature_matrix(seed)
    F_true = F.copy()
    F_true[:, signal] *= factor
    online = learner(F)
    rng = np.random.default_rng(seed)
    J, accepted = online.J0.copy(), []
    for _ in range(12):  # jobs controlled with the model in use
        online.add_job(job_pairs(control_job(F_true, J, rng, 1e-3), N))
        candidate = online.candidate()
        if candidate is not None and online.judge(candidate, J).accepted:
            J = candidate.J
            accepted.append(candidate)
    # never another signal; sometimes twelve noisy jobs leave the changed one not yet
    # trusted, or its learnt version fails the form check: then its trained column is kept
    # and only the prior-weighted refinement of every column moved J — a small part of the
    # way a fresh training would (≤ 0.3 % seen in 600 cases; 1e-4 absolute was too tight)
    assert all(set(c.relearnt) <= {SIGNALS[signal]} for c in accepted)
    learnt = [c for c in accepted if c.relearnt]
    fresh = weighted(F_true)  # what a new training with the weighted method would give
    if not learnt:
        assert np.abs(J - online.J0).max() <= 0.02 * np.abs(online.J0 - fresh).max()
        return
    # its column as the trust rule promises (relative standard error 0.05; ≤ 1.9 % seen)
    column = learnt[-1].F[:, signal]
    error = np.linalg.norm(column - F_true[:, signal]) / np.linalg.norm(F_true[:, signal])
    assert error < 3 * online.settings.trust, error
    bound = np.abs(online.J0).sum(axis=0) * (1 + online.settings.worsening)
    if np.all(np.abs(fresh).sum(axis=0) <= 0.99 * bound):
        # J much closer to a fresh training's (after/before ≤ 0.29 in ~2,600 cases)
        before = np.abs(online.J0 - fresh).max()
        assert np.abs(J - fresh).max() < 0.5 * before
    else:  # the cell as it is now needs weights beyond the bound: never used
        assert np.all(np.abs(J).sum(axis=0) <= bound)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000), signal=st.integers(0, N - 1))
def test_the_robots_play_is_not_taken_for_a_changed_sensor(seed, signal):
    """The simulated cell's robot: play 0.05 per joint, parts within ±0.5. The commanded
    poses of a job are off the true ones by up to the play, and after a reversal the arm
    stands still while the commanded pose moves: a fit on the commanded poses takes
    unchanged signals for changed. The signals the model knows see the true motion."""
    F = feature_matrix(seed)
    F_true = F.copy()
    F_true[:, signal] *= 1.2
    online = learner(F)
    J, candidate, _ = run_jobs(online, F_true, 10, seed, play=0.05, offset=0.5)
    assert candidate.relearnt == (SIGNALS[signal],), candidate.relearnt
    fresh = weighted(F_true)
    bound = np.abs(online.J0).sum(axis=0) * (1 + online.settings.worsening)
    if np.all(np.abs(fresh).sum(axis=0) <= 0.99 * bound):
        assert np.abs(J - fresh).max() < 0.2 * np.abs(online.J0 - fresh).max()


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000), play=st.sampled_from([0.0, 0.05]))
def test_a_new_signal_is_untrusted_until_its_column_is_known(seed, play):
    """A signal added after training (its sensor installed later): left out until its
    column is known from production, then in J as a fresh training would put it — with
    the robot's play too (the commanded poses are not what the new sensor saw)."""
    F_true = feature_matrix(seed)
    F0 = F_true.copy()
    F0[:, -1] = 0.0  # the model knows nothing of the signal added after training
    J0 = _weighted_without(F0, SIGMA, np.arange(N) < N - 1)
    online = OnlineJacobian(J0, F0, SIGMA, DOFS, SIGNALS, DOFS, np.full(M, 0.75), new=[SIGNALS[-1]])
    rng = np.random.default_rng(seed)
    # one job moves along one direction only: its column is not known yet
    online.add_job(job_pairs(control_job(F_true, J0, rng), N))
    online.add_job(job_pairs(control_job(F_true, J0, rng), N))
    online.add_job(job_pairs(control_job(F_true, J0, rng), N))
    first = online.candidate(holdout=2)
    assert first.untrusted == (SIGNALS[-1],)
    assert np.all(first.J[-1] == 0.0)
    J, candidate, _ = run_jobs(online, F_true, 12, seed + 1, play=play)
    assert candidate.relearnt == (SIGNALS[-1],)
    assert candidate.columns[SIGNALS[-1]].relative_error <= online.settings.trust
    np.testing.assert_allclose(J, weighted(F_true), atol=0.02 * np.abs(J0).max())


def test_a_worse_candidate_is_refused():
    F = feature_matrix(3)
    online = learner(F)
    run_jobs(online, F, 4, 3)
    candidate = online.candidate()
    bad = type(candidate)(candidate.J * 0.5, candidate.F, candidate.jobs, (), ())
    verdict = online.judge(bad, online.J0)
    assert not verdict.accepted
    assert any("held-out COD" in r for r in verdict.reasons)
    blind = type(candidate)(np.full_like(candidate.J, np.nan), candidate.F, candidate.jobs, (), ())
    assert "the candidate J is not finite" in online.judge(blind, online.J0).reasons


def test_forgetting_bounds_the_memory():
    F = feature_matrix(4)
    online = learner(F, settings=LearnSettings(forgetting=0.5))
    run_jobs(online, F, 40, 4)
    assert len(online.jobs) <= int(np.ceil(np.log(1e-6) / np.log(0.5))) + 1


@pytest.mark.parametrize(
    "kwargs",
    [{"forgetting": 0.0}, {"forgetting": 1.5}, {"trust": float("nan")}, {"min_jobs": 1}],
)
def test_settings_are_checked(kwargs):
    with pytest.raises(ValueError):
        LearnSettings(**kwargs)


def test_a_relearnt_signal_is_not_judged_by_its_old_column():
    """Once a version relearnt a changed signal, a candidate with its trained column back
    is judged against the pose the other signals see, not one its old column helps make:
    refused. (Judged by its own view of which signals are sound, it passed, and the
    simulated cell's learning flipped dz1 back after one noisy job.)"""
    F = feature_matrix(7)
    F_true = F.copy()
    F_true[:, 2] *= 1.2
    online = learner(F)
    J, candidate, verdict = run_jobs(online, F_true, 8, 7)
    assert verdict.accepted and candidate.relearnt == (SIGNALS[2],)
    online.changed |= set(candidate.relearnt)  # as the daemon does once it stored it
    run_jobs(online, F_true, 1, 8)
    trained = type(candidate)(online.J0, online.F0, candidate.jobs, (), ())
    verdict = online.judge(trained, J)
    assert not verdict.accepted and any("held-out COD" in r for r in verdict.reasons)
    assert online.candidate().relearnt == (SIGNALS[2],)  # it stays relearnt
