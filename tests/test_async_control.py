"""Asynchronous control over RSI (issue 20): the pose history a sample is paired with, the
samples taken while the robot moves or stands, the mode's configuration, the simulated cell
converging in async mode over RSI TCP, and a lost link failing the job in either mode
(sync is the default; async is chosen in the YAML or with vsd simulate --control-mode)."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest

from drivers.sensor import Sample
from simulators.simulated_cell import Simulation, run
from tests.test_simulate import _config_file, _controlling, _from, _place, _quiet
from vsd.cli.main import main
from vsd.config import ConfigError, SignalConfig, control_mode, load_config
from vsd.daemon.async_control import (
    SETTLE,
    SIGNAL_WAIT,
    PoseHistory,
    hold_signals,
    next_sample,
    pacing_signals,
)
from vsd.daemon.signals import SignalHub
from vsd.daemon.states import FAULT

# -- the pose at a sample's instant ----------------------------------------------------------


def test_the_pose_history_gives_the_executed_correction_at_a_past_instant():
    # the robot stood at RIst 100 with a total correction of 0.5 already applied
    history = PoseHistory(1.0, np.array([100.0]), np.array([0.5]))
    history.add(1.1, np.array([100.2]))
    history.add(1.2, np.array([100.4]))
    np.testing.assert_allclose(history.at(1.15), [0.8])  # between two telegrams
    np.testing.assert_allclose(history.at(5.0), [0.9])  # after the newest: the newest
    assert history.at(0.5) is None  # before what is kept: no pose to pair with
    assert history.spread(1.0, 1.2) == pytest.approx(0.4)
    assert history.spread(1.2, 1.3) == 0.0  # stood since the last telegram


def test_the_pose_history_keeps_its_newest_poses_and_ignores_repeats_and_non_finite():
    history = PoseHistory(0.0, np.zeros(2), np.zeros(2), capacity=4)
    for k in range(1, 10):
        history.add(float(k), np.array([k, -k], float))
    history.add(9.0, np.array([99.0, 99.0]))  # the same telegram seen again
    history.add(10.0, np.array([np.nan, 0.0]))
    assert history.at(5.0) is None  # overwritten
    np.testing.assert_allclose(history.at(8.5), [8.5, -8.5])
    np.testing.assert_allclose(history.at(20.0), [9.0, -9.0])


def _hub(delay_b: float = 0.0) -> SignalHub:
    signals = {
        "a": SignalConfig(sensor="a", evaluation="distance"),
        "b": SignalConfig(sensor="b", evaluation="distance", delay=delay_b),
    }
    return SignalHub(signals, delays={"b": delay_b})


def test_a_sample_is_taken_at_the_slowest_signals_newest_instant_shifted_by_its_delay():
    hub = _hub(delay_b=0.02)
    history = PoseHistory(0.0, np.zeros(1), np.zeros(1))
    history.add(1.0, np.array([1.0]))  # the robot moving: 1 mm/s
    for k in range(11):  # a: 100 Hz, value 10 + t
        t = 0.9 + k * 0.01
        hub.on_sample(Sample("a", t, 10.0 + t))
    hub.on_sample(Sample("b", 0.97, 5.0))  # taken at 0.95 (its delay)
    hub.on_sample(Sample("b", 1.02, 6.0))  # taken at 1.00
    C = np.eye(2)
    sample = next_sample(hub, C, history, after=0.96, now=1.03, opened=1.0)
    assert sample is not None and sample.t == pytest.approx(1.0)
    assert not sample.still  # the robot moved between 0.96 and 1.0
    np.testing.assert_allclose(sample.s, [11.0, 6.0])  # both at t = 1.0
    assert next_sample(hub, C, history, sample.t, 1.03, 1.03) is None  # nothing newer


def test_a_sample_is_taken_at_the_pacing_signals_frame_not_between_two_of_its_frames():
    # a latched camera (10 Hz) whose frame arrives before the fast sensor's next value: the
    # sample waits for the fast one to pass the frame and is taken at the frame, with the
    # frame's own value — not at the fast signal's newest instant, with the camera
    # interpolated across the 0.1 s between two frames while the robot moves
    hub = _hub()
    history = PoseHistory(0.0, np.zeros(1), np.zeros(1))
    history.add(0.2, np.array([0.2]))  # moving all along
    hub.on_sample(Sample("b", 0.0, 1.0))
    hub.on_sample(Sample("b", 0.1, 2.0))  # the frame at 0.1
    for k in range(10):  # a at 100 Hz, up to 0.095 so far
        hub.on_sample(Sample("a", 0.005 + 0.01 * k, 3.0))
    pace = {"b"}
    assert next_sample(hub, np.eye(2), history, 0.0, 0.102, 0.0, pace=pace) is None
    hub.on_sample(Sample("a", 0.105, 3.0))
    sample = next_sample(hub, np.eye(2), history, 0.0, 0.106, 0.0, pace=pace)
    assert sample is not None and sample.t == pytest.approx(0.1)
    np.testing.assert_allclose(sample.s, [3.0, 2.0])
    # the next sample is the next frame's: nothing between frames
    for k in range(11, 20):
        hub.on_sample(Sample("a", 0.005 + 0.01 * k, 3.0))
    assert next_sample(hub, np.eye(2), history, sample.t, 0.196, 0.106, pace=pace) is None
    # a pacing signal that failed paces nothing: the others' instants are the samples'
    failed = next_sample(hub, np.eye(2), history, sample.t, 0.196, 0.106, {"b"}, pace=pace)
    assert failed is not None and failed.t == pytest.approx(0.195) and np.isnan(failed.s[1])
    # a fast signal that stays behind the frame longer than the wait does not stall it
    stale = _hub()
    stale.on_sample(Sample("a", 0.05, 3.0))
    stale.on_sample(Sample("b", 0.1, 2.0))
    late = 0.1 + SIGNAL_WAIT + 0.01
    sample = next_sample(stale, np.eye(2), history, 0.0, late, 0.1, pace=pace)
    assert sample is not None and sample.t == pytest.approx(0.05)


def test_the_pace_is_the_slowest_live_signal_by_its_configured_rate():
    rates = np.array([750.0, 10.0, 10.0, np.nan, 100.0])
    names = ["dz1", "hole_x", "hole_y", "odd", "edge"]
    assert pacing_signals(names, rates) == {"hole_x", "hole_y"}
    assert pacing_signals(names, rates, failed={"hole_x", "hole_y"}) == {"edge"}
    assert pacing_signals(names, np.full(5, np.nan)) == set()  # no rates known: no pace


def test_a_standing_robots_sample_averages_its_window_and_a_silent_signal_fails_in_time():
    hub = _hub()
    history = PoseHistory(0.0, np.zeros(1), np.zeros(1))
    for k in range(10):
        t = 0.5 + k * 0.01
        hub.on_sample(Sample("a", t, 1.0 + (-1) ** k * 0.1))  # noise about 1.0
    hub.on_sample(Sample("b", 0.1, 3.0))  # b fell silent long ago
    # b is waited for during SIGNAL_WAIT of looking (a stall of its driver is not a failure) …
    assert next_sample(hub, np.eye(2), history, after=0.5, now=0.6, opened=0.5) is None
    # … then failed; once failed, it is not waited for again
    for opened, failed in ((0.59 - SIGNAL_WAIT, ()), (0.6, {"b"})):
        sample = next_sample(hub, np.eye(2), history, 0.5, 0.6, opened, failed)
        assert sample is not None and sample.still
        assert sample.s[0] == pytest.approx(1.0, abs=0.02)  # the mean of the window
        assert np.isnan(sample.s[1])  # failed: J is re-derived without it


def test_a_live_signal_without_a_value_inside_the_window_is_interpolated_not_failed():
    # b has data after the window, but none inside it (a burst-delivering driver whose
    # values came late and were stamped around the window): it is not missing, so the sample
    # takes its value at the instant, NaN-free (NaN would fail b and re-derive J)
    hub = _hub()
    history = PoseHistory(0.0, np.zeros(1), np.zeros(1))
    for k in range(10):
        hub.on_sample(Sample("a", 0.5 + k * 0.01, 1.0))
    hub.on_sample(Sample("b", 0.40, 2.0))
    hub.on_sample(Sample("b", 0.62, 2.0))
    sample = next_sample(hub, np.eye(2), history, after=0.5, now=0.63, opened=0.5)
    assert sample is not None and sample.still and sample.t == pytest.approx(0.59)
    np.testing.assert_allclose(sample.s, [1.0, 2.0])


def test_a_moving_sample_interpolates_over_valid_values_only():
    hub = _hub()
    history = PoseHistory(0.0, np.zeros(1), np.zeros(1))
    history.add(1.0, np.array([1.0]))  # moving
    for k in range(11):
        hub.on_sample(Sample("a", 0.9 + k * 0.01, 3.0))
    hub.on_sample(Sample("b", 0.95, 4.0))
    hub.on_sample(Sample("b", 0.99, float("nan")))  # one invalid value just before t
    hub.on_sample(Sample("b", 1.01, 6.0))
    sample = next_sample(hub, np.eye(2), history, after=0.96, now=1.02, opened=0.96)
    assert sample is not None and not sample.still and sample.t == pytest.approx(1.0)
    np.testing.assert_allclose(sample.s, [3.0, 4.0 + 2.0 * 5 / 6])


def test_a_burst_gap_shorter_than_the_signal_wait_is_waited_out_not_failed():
    # a healthy driver on a loaded machine: nothing for 0.4 s, then its backlog
    hub = _hub()
    history = PoseHistory(0.0, np.zeros(1), np.zeros(1))
    hub.on_sample(Sample("a", 1.0, 1.0))
    hub.on_sample(Sample("b", 0.55, 2.0))
    assert next_sample(hub, np.eye(2), history, after=0.6, now=1.0, opened=0.6) is None
    late = 0.6 + SIGNAL_WAIT + 0.01
    sample = next_sample(hub, np.eye(2), history, after=0.6, now=late, opened=0.6)
    assert sample is not None and np.isnan(sample.s[1])  # silent for the whole wait: failed


def test_a_sample_whose_window_holds_the_stop_is_standing_from_the_stop_on():
    # the robot stopped at 1.0 (the pose stream's first unchanged pose); the sample at 1.08
    # covers (0.98, 1.08]: its data from the stop plus SETTLE on saw a standing robot, so it
    # is a standing sample over that part of its window (the hold need not wait for the
    # next one), its means over that part only
    hub = _hub()
    history = PoseHistory(0.0, np.zeros(1), np.zeros(1))
    for k in range(1, 26):  # 4 ms telegrams: moving until 1.0, then standing
        t = 0.9 + 0.004 * k
        history.add(t, np.array([min(t, 1.0)]))
    history.add(1.1, np.array([1.0]))
    for k in range(21):  # a at 200 Hz sees the pose
        t = 0.98 + 0.005 * k
        hub.on_sample(Sample("a", t, 10.0 + min(t, 1.0)))
    hub.on_sample(Sample("b", 0.98, 2.0))
    hub.on_sample(Sample("b", 1.08, 2.0))
    sample = next_sample(hub, np.eye(2), history, after=0.98, now=1.09, opened=0.98)
    assert sample is not None and sample.t == pytest.approx(1.08)
    assert sample.still and sample.begin == pytest.approx(1.0 + SETTLE)
    np.testing.assert_allclose(sample.s, [11.0, 2.0])  # a's mean after the stop only
    # a window that ends less than SETTLE after the stop is a moving one
    early_hub = _hub()
    for k in range(8):
        early_hub.on_sample(Sample("a", 0.98 + 0.005 * k, 11.0))
    early_hub.on_sample(Sample("b", 0.98, 2.0))
    early_hub.on_sample(Sample("b", 1.0 + SETTLE / 2, 2.0))
    early = next_sample(early_hub, np.eye(2), history, after=0.98, now=1.09, opened=0.98)
    assert early is not None and early.t == pytest.approx(1.0 + SETTLE / 2)
    assert not early.still


def test_the_hold_s_own_data_confirm_only_with_enough_values_of_every_signal():
    # the confirming measurement of a met hold is every signal's mean over the hold's
    # span, as sync's settled measurement is: at least two values of each (MIN_VALUES)
    hub = _hub()
    for k in range(30):
        hub.on_sample(Sample("a", 1.0 + 0.01 * k, 4.0 + (-1) ** k * 0.1))
    hub.on_sample(Sample("b", 1.05, 3.0))
    hub.on_sample(Sample("b", 1.15, 3.2))
    s = hold_signals(hub, np.eye(2), begin=1.0, end=1.2)
    assert s is not None
    np.testing.assert_allclose(s, [4.0, 3.1], atol=0.01)
    assert hold_signals(hub, np.eye(2), begin=1.06, end=1.2) is None  # one b value only
    failed = hold_signals(hub, np.eye(2), begin=1.06, end=1.2, failed={"b"})
    assert failed is not None and np.isnan(failed[1])  # a failed signal is not waited for


# -- configuration ----------------------------------------------------------------------


def test_the_mode_defaults_to_async_over_rsi_and_sync_over_3964r_and_sync_is_chosen_in_the_yaml(
    tmp_path,
):
    config = load_config(_config_file(tmp_path))
    assert config.control.mode is None and control_mode(config) == "async"
    chosen = config.control.model_copy(update={"mode": "sync"})
    assert control_mode(config.model_copy(update={"control": chosen})) == "sync"
    serial = config.robot.model_copy(update={"link": "3964r"})
    assert control_mode(config.model_copy(update={"robot": serial})) == "sync"


def test_vsd_simulate_help_names_the_default_mode_the_daemon_uses(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "when it has none: async over RSI, sync over 3964R" in text


def test_async_over_3964r_is_refused_at_configuration_time(tmp_path):
    path = _config_file(tmp_path)
    text = path.read_text()
    text = text.replace(
        "robot:\n  link: rsi\n", "robot:\n  link: 3964r\n  serial: {port: /dev/x}\n"
    )
    text = text.replace("control:\n  gain:", "control:\n  mode: async\n  gain:")
    path.write_text(text)
    with pytest.raises(ConfigError) as refused:
        load_config(path)
    problems = [p for p in refused.value.problems if "control.mode" in p]
    assert len(problems) == 1 and "3964R is stop and go" in problems[0], refused.value.problems


# -- the simulated cell --------------------------------------------------------------------


@pytest.mark.realtime
def test_vsd_simulate_json_reports_the_controller_and_each_cycles_offset(tmp_path, capsys):
    args = ["simulate", "--control-mode", "sync", "--cycles", "1", "--seed", "4"]
    assert main([*args, "--storage", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    control = out["control"]
    assert control["mode"] == "sync" and control["dofs"] == ["X", "Y", "Z"]
    assert set(control["tolerance"]) == {"X", "Y", "Z"} and control["hold"] >= 0
    assert control["rate_per_s"]["X"] == pytest.approx(0.02 / 0.004)  # the YAML's, per second
    for cycle in out["cycles"]:
        assert len(cycle["offset"]) == 3 and max(abs(o) for o in cycle["offset"]) > 0
        assert cycle["converged"] and max(abs(e) for e in cycle["final_error"]) < 0.01, cycle


def test_vsd_simulate_async_over_rsi_tcp_converges(tmp_path):
    sim = Simulation(cycles=1, seed=6, link="rsi-tcp", storage=tmp_path, control_mode="async")
    out = asyncio.run(run(sim, _quiet))
    assert out["control"]["mode"] == "async" and out["link"]["kind"] == "rsi-tcp"
    cycle = out["cycles"][0]
    assert cycle["converged"] and max(abs(e) for e in cycle["final_error"]) < 0.01, cycle


def test_vsd_simulate_refuses_async_over_3964r(tmp_path, capsys):
    args = ["simulate", "--link", "3964r", "--control-mode", "async", "--storage", str(tmp_path)]
    assert main(args) != 0
    assert "3964R is stop and go" in capsys.readouterr().err


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_a_robot_link_lost_mid_job_fails_it_in_either_mode(trained, tmp_path, mode):
    async def scenario(hardware, daemon, program):
        await _place(hardware, [0.8, 0.3, -0.6])
        job = asyncio.create_task(program.correct())
        await _controlling(daemon)
        await hardware.acall("pause_robot", 60)  # 0.24 s of silence: past the daemon's grace
        result = await job
        return result, [t.target for t in daemon.states.history]

    sim = _from(trained, tmp_path)
    sim.control_mode = mode
    sim.overrides = {"control": {"link_timeout": 0.1}}
    result, states = asyncio.run(run(sim, _quiet, scenario))
    assert not result["ok"] and "link was lost" in result["reason"]
    assert FAULT in states


# -- the report's figure of an async run (Fig. 7.4) ------------------------------------------


def _async_run(executed=True) -> dict:
    steps = []
    for k in range(5):
        step = {"t": 0.1 * k, "ds": [0.5 / (k + 1), None], "error": [0.4 / (k + 1)]}
        step["total"] = [0.4 - 0.3 / (k + 1)]
        if executed:
            step["executed"] = [0.4 - 0.4 / (k + 1)]
        steps.append(step)
    return {"mode": "async", "dofs": ["X"], "signals": ["dx", "hole_x"], "steps": steps}


def test_the_report_draws_an_async_run_with_its_actuation_and_target(tmp_path):
    from vsd.report import figures
    from vsd.report.inputs import ReportInputError, read_control_run

    path = tmp_path / "control-async.json"
    path.write_text(json.dumps(_async_run()))
    run_record = read_control_run(path)
    fig = figures.control_figure(run_record)
    top = fig.axes[0]
    labels = [line.get_label() for line in top.get_lines()]
    assert {"Δr X", "executed X", "target X"} <= set(labels)
    assert "(async)" in top.get_title()
    executed = next(line for line in top.get_lines() if line.get_label() == "executed X")
    np.testing.assert_allclose(
        executed.get_ydata(), [s["executed"][0] for s in _async_run()["steps"]]
    )
    broken = _async_run()
    broken["steps"][2]["executed"] = ["x"]
    path.write_text(json.dumps(broken))
    with pytest.raises(ReportInputError, match="step 3: 'executed'"):
        read_control_run(path)
    sync = dict(_async_run(executed=False), mode="sync")  # sync: the correction per step
    fig = figures.control_figure(sync)
    assert "correction X" in [line.get_label() for line in fig.axes[0].get_lines()]
