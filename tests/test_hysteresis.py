"""Chapter 6 against the cell physics: sample delay and joint play go in, the hysteresis
analysis must give them back; compensation must repair the direct solution."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from simulators.physics.example import HOME, example_cell, example_signals
from simulators.physics.play import JointPlay, typical_joint_map
from simulators.physics.robot import RobotConfig
from simulators.trace import SyntheticPlan, record_training
from vsd.cli.main import main
from vsd.hysteresis import compensate, determine, robust_fit
from vsd.hysteresis.segments import steady_motion
from vsd.identification.methods import identify
from vsd.identification.problem import IdentificationError, IdentificationProblem
from vsd.trace import Trace
from vsd.trace_csv import write_trace

DELAY = 0.078  # the thesis' experiment: Δt = −78 ms
PLAY = 0.02


def _trace(speeds=(1.0,), dual=None, delay=DELAY, play=PLAY, seed=0, signals=None, amplitude=1.0):
    joint_play = JointPlay([play] * 6, typical_joint_map()) if play else None
    cell = example_cell(
        robot=RobotConfig(home=HOME, play=joint_play, seed=seed),
        seed=seed,
        delay=delay,
        noise=0.5,
        camera=False,
    )
    plan = SyntheticPlan(
        dofs=("X", "Y", "Z"),
        speeds=speeds,
        dual_speed=dual,
        amplitude=dict.fromkeys("XYZ", amplitude),
    )
    return record_training(cell, signals or example_signals(camera=False), plan)


@pytest.fixture(scope="module")
def three_speeds():
    """Three traces at three speeds, with the thesis' delay and joint play."""
    runs = [_trace((v,), seed=i) for i, v in enumerate((0.5, 1.0, 2.0))]
    return [trace for trace, _ in runs], runs[0][1]


def _effective_delay(truth) -> float:
    return float(np.mean(truth.sample_delay))  # −(sensor delay + half a sensor period)


# -- robust fits and constant-speed selection ---------------------------------------------


def test_robust_fits_ignore_a_group_of_outliers_least_squares_does_not(rng):
    x = np.linspace(-1, 1, 400)
    forward = np.arange(400) % 2 == 0
    X = np.column_stack([x, forward, ~forward]).astype(float)
    y = 0.8 * x + np.where(forward, 0.05, -0.05) + 0.002 * rng.standard_normal(400)
    y[forward & (x > 0.6)] += 0.4  # a group of outliers (Fig. 6.12)
    truth = np.array([0.8, 0.05, -0.05])
    plain = robust_fit(X, y, "none").coefficients[:, 0]
    assert np.abs(plain - truth).max() > 0.02
    for method in ("huber", "tukey"):
        fit = robust_fit(X, y, method)
        np.testing.assert_allclose(
            fit.coefficients[:, 0], truth, atol=0.003 if method == "tukey" else 0.02
        )
    # Tukey gives the outliers no weight at all
    tukey = robust_fit(X, y, "tukey")
    assert np.all(tukey.weights[forward & (x > 0.65), 0] == 0)


@given(
    arrays(float, (30, 2), elements=st.one_of(st.floats(-1e6, 1e6), st.just(np.nan))),
    st.sampled_from(["none", "huber", "tukey"]),
)
@settings(max_examples=150, deadline=None)
def test_robust_fit_copes_with_any_data(Y, method):
    X = np.column_stack([np.linspace(-1, 1, 30), np.ones(30)])
    fit = robust_fit(X, Y, method)
    assert fit.coefficients.shape == (2, 2)
    assert np.all(np.isfinite(fit.coefficients))


@pytest.mark.parametrize(("speed", "amplitude"), [(0.1, 2.0), (2.4, 2.0), (0.8, 0.5)])
def test_constant_speed_selection_works_for_slow_fast_and_rotary_traces(speed, amplitude, rng):
    # a triangle trace with quantised positions and jittering timestamps; the last case is
    # a rotation (deg/s, ±0.5°)
    dt, a = 0.012, 20.0
    legs, t, r, now, pos = [amplitude, -amplitude, 0.0], [], [], 0.0, 0.0
    from simulators.physics.motion import Trapezoid

    for target in legs:
        move = Trapezoid(target - pos, speed, a)
        for tau in np.arange(0, move.duration, dt):
            t.append(now + tau)
            r.append(pos + move.position(tau))
        now += move.duration
        pos = target
    t = np.array(t) + rng.uniform(-0.0005, 0.0005, len(t))
    r = np.round(np.array(r), 4)
    motion = steady_motion(t, r)
    assert len(motion.speeds) == 1
    assert motion.speeds[0] == pytest.approx(speed, rel=0.01)
    ramp = speed / a
    turn_times = np.cumsum([0.0] + [abs(d) / speed + ramp for d in (amplitude, 2 * amplitude)])
    near_turn = np.min(np.abs(t[:, None] - turn_times[None, :]), axis=1) < ramp
    assert not motion.steady[near_turn].any()
    assert motion.steady.mean() > 0.3  # what is left is the constant-speed travel


# -- determination against the physics -----------------------------------------------------


def test_delay_and_play_come_back_from_traces_at_several_speeds(three_speeds):
    traces, truth = three_speeds
    result = determine(traces, robust="huber")
    assert result.sample_delay == pytest.approx(_effective_delay(truth), abs=0.003)
    np.testing.assert_allclose(result.robot_model.H0, truth.H_r0, atol=0.003)
    # the coupling of the joints shows off the diagonal (X moves Z: shoulder and elbow)
    assert abs(truth.H_r0[0, 2]) > 0.003
    assert result.robot_model.H0[0, 2] == pytest.approx(truth.H_r0[0, 2], abs=0.002)
    # three speeds give standard errors, and the F of the fits is the physics' one
    assert np.all(np.isfinite(np.diag(result.robot_model.dT_error)))
    np.testing.assert_allclose(result.F, truth.feature_jacobian, atol=0.02)
    delays, reasons = result.signal_delay()
    assert delays[0, 3] == pytest.approx(-(DELAY + 0.5 / 1500), abs=0.003)  # dx sees X
    assert np.isnan(delays[0, 0]) and "too small" in reasons[0][0]  # dz1 does not


def test_the_dual_speed_trace_gives_the_same_from_one_run():
    trace, truth = _trace(dual=(0.5, 2.0), seed=5)
    result = determine([trace], robust="tukey")
    assert sorted({round(e.speed, 2) for e in result.entries}) == [0.5, 2.0]
    assert result.sample_delay == pytest.approx(_effective_delay(truth), abs=0.005)
    np.testing.assert_allclose(result.robot_model.H0, truth.H_r0, atol=0.005)


def test_hysteresis_from_a_pure_delay_grows_with_speed_on_the_diagonal_only():
    trace, truth = _trace((0.5, 1.5, 3.0), play=0.0, seed=2)
    result = determine([trace])
    for entry in result.entries:
        h_r = entry.h_s @ result.J
        i = result.dofs.index(entry.dof)
        assert h_r[i] == pytest.approx(entry.speed * _effective_delay(truth), abs=0.004)
        off = np.delete(h_r, i)
        assert np.abs(off).max() < 0.003
    np.testing.assert_allclose(result.robot_model.H0, 0.0, atol=0.003)


def test_hysteresis_from_pure_play_is_speed_independent_and_couples_dofs():
    trace, truth = _trace((0.5, 2.0), delay=0.0, seed=3)
    result = determine([trace])
    for dof in result.dofs:
        rows = [e.h_s @ result.J for e in result.entries if e.dof == dof]
        np.testing.assert_allclose(rows[0], rows[1], atol=0.003)
    np.testing.assert_allclose(np.diag(result.robot_model.dT), 0.0, atol=0.003)
    np.testing.assert_allclose(result.robot_model.H0, truth.H_r0, atol=0.003)
    assert np.abs(result.robot_model.H0 - np.diag(np.diag(result.robot_model.H0))).max() > 0.003


def test_result_is_stable_when_signals_are_added():
    # Table 6.1: from three signals (one per DOF) up to seven, delay and H_r0 stay put
    names = ["dz1", "dx", "dy", "dz2", "edge_x", "dz3", "edge_gap"]
    everything = {s.name: s for s in example_signals(camera=False)}
    delays, diagonals = [], []
    for count in range(3, 8):
        chosen = [everything[n] for n in names[:count]]
        trace, _ = _trace((0.5, 2.0), seed=7, signals=chosen)
        result = determine([trace])
        delays.append(result.sample_delay)
        diagonals.append(np.diag(result.robot_model.H0))
    assert np.ptp(delays) < 0.003
    assert np.ptp(np.array(diagonals), axis=0).max() < 0.004


# -- compensation ----------------------------------------------------------------------------


def test_compensation_lowers_the_direct_solutions_condition_and_restores_its_weighting():
    # fast trace, long delay: the direct solution bends J towards the hysteresis (6.3.2)
    trace, _ = _trace((3.0,), delay=0.12, seed=4, amplitude=2.0)
    fixed, result = compensate(trace)
    assert fixed.metadata["hysteresis"] == "compensated"
    raw = {m: identify(IdentificationProblem.from_trace(trace), m) for m in ("direct", "weighted")}
    comp = {m: identify(IdentificationProblem.from_trace(fixed), m) for m in ("direct", "weighted")}
    assert comp["direct"].condition < raw["direct"].condition
    assert comp["direct"].rss.sum() < 0.05 * raw["direct"].rss.sum()

    def gap(res):
        return np.linalg.norm(res["direct"].J - res["weighted"].J) / np.linalg.norm(
            res["weighted"].J
        )

    assert gap(comp) < 0.5 * gap(raw)
    # the hysteresis of the compensated trace is gone
    again = determine([fixed], settle=0.0)  # only constant-speed samples are left
    assert np.abs(again.H_s).max() < 0.002 < np.abs(result.H_s).max()


def test_a_step_without_constant_speed_is_kept_and_reported():
    trace, _ = _trace((1.0,), seed=6)
    stalled = trace.s.copy()
    step = trace.steps[1]
    broken = Trace(
        trace.dofs,
        trace.signals,
        trace.t,
        trace.r.copy(),
        stalled,
        trace.steps,
        dict(trace.metadata),
    )
    broken.r[step.start : step.stop] = broken.r[step.start]  # this DOF never moved
    fixed, result = compensate(broken)
    assert any("no constant-speed motion" in n for n in result.notes)
    assert len(fixed.rows_of_dof(step.name)) == len(step)
    with pytest.raises(IdentificationError, match="no training step"):
        determine([Trace.from_blocks(["X"], ["a"], [("nominal", [0.0], [[0.0]], [[1.0]])])])


# -- the command -----------------------------------------------------------------------------


def test_vsd_hysteresis_json_follows_the_contract(three_speeds, tmp_path, capsys):
    traces, truth = three_speeds
    paths = []
    for i, trace in enumerate(traces):
        paths.append(str(tmp_path / f"t{i}.csv"))
        write_trace(trace, paths[-1])
    assert main(["hysteresis", *paths, "--robust", "tukey", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in (
        "dofs",
        "signals",
        "per_speed",
        "H_s",
        "H_r",
        "dT_s",
        "H_s0",
        "dT_r",
        "H_r0",
        "sample_delay",
        "signal_delay",
    ):
        assert key in out
    assert out["dofs"] == ["X", "Y", "Z"] and len(out["per_speed"]) == 9
    assert {"dof", "speed", "h_s"} <= set(out["per_speed"][0])
    assert np.array(out["H_s"]).shape == (3, 7) and np.array(out["H_r0"]).shape == (3, 3)
    assert out["sample_delay"] == pytest.approx(_effective_delay(truth), abs=0.003)
    # one speed: no speed model
    assert main(["hysteresis", paths[0], "--json"]) == 0
    single = json.loads(capsys.readouterr().out)
    assert single["dT_s"] is None and single["sample_delay"] is None
    assert main(["hysteresis", paths[0]]) == 0
    assert "needs at least two speeds" in capsys.readouterr().out
    # identify with compensation
    assert (
        main(["identify", paths[2], "--method", "direct", "--compensate-hysteresis", "--json"]) == 0
    )
    assert json.loads(capsys.readouterr().out)["hysteresis_compensated"] is True


def test_vsd_hysteresis_rejects_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("step,t,r.X,s.a\nX,0,abc,1\n")
    assert main(["hysteresis", str(bad)]) == 1
    assert "bad.csv" in capsys.readouterr().err
    one = tmp_path / "one.csv"
    other = tmp_path / "other.csv"
    one.write_text("step,t,r.X,s.a\nX,0,0,1\nX,1,1,2\n")
    other.write_text("step,t,r.X,s.b\nX,0,0,1\nX,1,1,2\n")
    assert main(["hysteresis", str(one), str(other)]) == 1
    assert "other DOFs or signals" in capsys.readouterr().err
    assert main(["hysteresis", str(one), "--settle", "-1"]) == 2
    with pytest.raises(SystemExit):
        main(["hysteresis", str(one), "--robust", "bogus"])
