"""The cell daemon end to end on the simulated cell: the hardware in its own process (the
robot over RSI UDP, RSI TCP or 3964R, five optoNCDT lasers on ptys, a Gocator on TCP, a
GigE camera over the part's hole on loopback UDP),
the daemon on the cell YAML, trained, identified, and production cycles that end within a
hundredth of a millimetre of the moved part (the true error, from the simulator).

Training takes ~15 s, so the fault scenarios start from a model trained once (the daemon
loads the last good model at start, as after a restart)."""

from __future__ import annotations

import asyncio
import json
import shutil
import time

import numpy as np
import pytest
import yaml

from simulators.simulated_cell import CONFIG, Simulation, run
from tests.cell_files import vsd_ctl
from tests.realtime import FloorBeside, WakeFloor
from vsd.cli.main import main
from vsd.config import load_config
from vsd.daemon import rsi_jobs
from vsd.daemon.cell import CellDaemon
from vsd.daemon.states import FAULT, READY, TransitionRefusedError
from vsd.daemon.training import ROW_EVERY
from vsd.model_store import ModelStore


def _quiet(_text: str) -> None:
    pass


def _training_motion_s() -> float:
    """The shortest time the training's moves can take: each leg's length at its speed."""
    training = yaml.safe_load(CONFIG.read_text())["training"]
    legs = [a for a in training["range"].values() for a in (a, 2 * a, a)]
    return sum(legs) / training["speeds"][0]


@pytest.mark.realtime
def test_vsd_simulate_over_rsi_udp_converges_and_reports_per_contract(tmp_path, capsys):
    args = ["simulate", "--cycles", "2", "--seed", "3", "--storage", str(tmp_path), "--json"]
    # a minimal echo meanwhile, at the link's priority (real-time where permitted)
    with FloorBeside("udp", 0.004) as meter:
        assert main(args) == 0
    out = json.loads(capsys.readouterr().out)  # stdout is the JSON object alone
    # the moves take their time whatever the machine does; a trace row at most every
    # ROW_EVERY of the robot's clock, and more than the standstill samples
    training = out["training"]
    assert training["duration_s"] > _training_motion_s()
    nominal = yaml.safe_load(CONFIG.read_text())["training"]["nominal_samples"]
    assert nominal < training["samples"] <= training["duration_s"] / ROW_EVERY
    ident = out["identification"]
    assert ident["dofs"] == ["X", "Y", "Z"] and min(ident["cod"]) > 0.98
    # the camera's hole centre is trained and controlled with like the lasers
    assert len(ident["signals"]) == 8 and {"hole_x", "hole_y"} <= set(ident["signals"])
    assert ident["condition"] < 10
    assert len(out["cycles"]) == 2
    for cycle in out["cycles"]:
        assert cycle["converged"] and cycle["reason"] == "converged"
        assert max(abs(e) for e in cycle["final_error"]) < 0.01  # the thesis' result (7.2)
        assert len(cycle["offset"]) == 3 and cycle["steps"] >= 1
    link = out["link"]
    assert link["kind"] == "rsi-udp" and link["telegrams"] > 1000
    # inside the cycle, on top of what a minimal echo costs this machine meanwhile
    floor = meter.floor
    assert link["reply_latency_p99_s"] < floor.latency_bar(0.99, 0.004), floor
    assert link["late_episodes"] <= floor.late_episode_bar(link["telegrams"]), floor
    assert link["late_episodes"] <= link["late"] and link["robot_missed_cycles"] >= 0
    # every job (training + 2 corrections) ended with the daemon's Stop: the exported KR C4
    # program's RSI_MOVECORR returns there
    assert link["jobs"] == 3 and link["jobs_ended_by_stop"] == 3
    # the simulated controller was set up from the files export-robot-config wrote
    assert link["robot_config"] == str(tmp_path / "robot-files" / "vsd_simulated.xml")
    # the trace is stored before identification, the model is kept, versioned
    assert len(list((tmp_path / "traces").glob("training-*.csv"))) == 1
    assert ModelStore(tmp_path / "models").load().version == 1
    # every correction job is recorded; the report draws one (Fig. 7.4)
    runs = sorted((tmp_path / "controls").glob("control-*.json"))
    assert len(runs) == 2
    run = json.loads(runs[0].read_text())
    # one record per decision: each move, the converged one, and each converged decision the
    # confirming measurement did not confirm (control went on without a move)
    first = out["cycles"][0]
    assert run["dofs"] == ["X", "Y", "Z"]
    assert len(run["steps"]) == first["steps"] + 1 + first["verify_failed"]
    (trace,) = (tmp_path / "traces").glob("training-*.csv")
    report = ["report", str(trace), "--control", str(runs[0]), "--out", str(tmp_path / "r")]
    assert main(report) == 0
    assert "Control run control-" in (tmp_path / "r" / "report.html").read_text()


def test_vsd_simulate_over_rsi_tcp_converges(tmp_path):
    out = asyncio.run(run(Simulation(cycles=1, seed=5, link="rsi-tcp", storage=tmp_path), _quiet))
    assert out["link"]["kind"] == "rsi-tcp" and out["link"]["telegrams"] > 1000
    assert out["link"]["jobs_ended_by_stop"] == 0  # a KR C2 has no RSI_MOVECORR to end
    cycle = out["cycles"][0]
    assert cycle["converged"] and max(abs(e) for e in cycle["final_error"]) < 0.01, cycle


def test_vsd_simulate_over_3964r_trains_stop_and_go_and_converges(tmp_path, capsys):
    args = ["simulate", "--link", "3964r", "--cycles", "2", "--storage", str(tmp_path), "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["link"]["kind"] == "3964r" and out["link"]["telegrams"] > 40
    assert out["training"]["samples"] == 30 + 3 * 9  # nominal, then 9 stops per DOF
    for cycle in out["cycles"]:
        assert cycle["converged"] and max(abs(e) for e in cycle["final_error"]) < 0.01, cycle


# -- faults, from a model trained once ------------------------------------------------------


def _from(trained, tmp_path):
    storage = tmp_path / "cell"
    shutil.copytree(trained, storage)
    return Simulation(cycles=0, seed=1, storage=storage, retrain=False)


async def _place(hardware, offset) -> None:
    await hardware.acall("place", [*offset, 0, 0, 0], {})


async def _controlling(daemon) -> None:
    deadline = time.monotonic() + 5
    while daemon.states.state != "controlling":
        assert time.monotonic() < deadline, "the correction job did not start"
        await asyncio.sleep(0.005)


def test_a_sensor_killed_mid_control_is_dropped_when_the_rest_still_sees_every_dof(
    trained, tmp_path
):
    async def scenario(hardware, daemon, program):
        await _place(hardware, [0.6, -0.4, 0.5])
        job = asyncio.create_task(program.correct())
        await _controlling(daemon)
        await hardware.acall("silence", "dz1", 1e9)  # Z, B, C are still seen by dz2, dz3
        result = await job
        return result, np.array(await hardware.acall("truth"))[:3]

    result, truth = asyncio.run(run(_from(trained, tmp_path), _quiet, scenario))
    assert result["converged"] and "dz1" in result["failed_signals"]
    assert np.abs(truth).max() < 0.01


def test_the_camera_signals_see_x_and_y_in_the_trained_model(trained):
    model = ModelStore(trained / "models").load()
    names = list(model.signals)
    J = np.asarray(model.J)  # n×m: per signal, how much it contributes to each DOF
    X, Y = model.dofs.index("X"), model.dofs.index("Y")
    # the hole moves one for one with the part in X and Y (0.575 mm per pixel, thesis 3.1.3)
    for signal, dof in (("hole_x", X), ("hole_y", Y)):
        row = J[names.index(signal)]
        assert abs(row[dof]) > 0.05, (signal, row)


def test_the_camera_failing_mid_control_is_dropped_and_j_is_re_derived(trained, tmp_path):
    async def scenario(hardware, daemon, program):
        await _place(hardware, [0.7, -0.6, 0.4])
        job = asyncio.create_task(program.correct())
        await _controlling(daemon)
        sent = (await hardware.acall("streams"))["camera"]
        await hardware.acall("silence", "camera", 1e9)  # its cable pulled
        result = await job
        return result, np.array(await hardware.acall("truth"))[:3], sent

    result, truth, sent = asyncio.run(run(_from(trained, tmp_path), _quiet, scenario))
    assert sent > 0  # the camera streamed to the daemon until then
    assert result["converged"], result
    assert {"hole_x", "hole_y"} <= set(result["failed_signals"])
    assert np.abs(truth).max() < 0.01


def test_a_sensor_killed_mid_control_fails_the_job_safely_when_a_dof_goes_blind(trained, tmp_path):
    async def scenario(hardware, daemon, program):
        await _place(hardware, [0.6, -0.8, 0.5])
        job = asyncio.create_task(program.correct())
        await _controlling(daemon)
        # the only sensors that see Y: the side wall's laser and the camera over the hole
        await hardware.acall("silence", "dy", 1e9)
        await hardware.acall("silence", "camera", 1e9)
        result = await job
        state = daemon.states.state
        held = daemon.robot.state().total
        await asyncio.sleep(0.5)
        return result, state, held, daemon.robot.state().total

    result, state, held, later = asyncio.run(run(_from(trained, tmp_path), _quiet, scenario))
    # the other signals see Y only through noise: unobservable, or hopelessly conditioned
    assert not result["ok"] and "dy, hole_x, hole_y failed" in result["reason"]
    assert "no working signal sees Y" in result["reason"] or "Y is barely seen" in result["reason"]
    assert state == FAULT  # and it stays there: dy is gone for good
    np.testing.assert_allclose(later, held)  # the robot is told nothing new: no motion
    # the failed job's steps are stored as a converged one's are (why it failed, where)
    runs = [json.loads(p.read_text()) for p in (tmp_path / "cell" / "controls").glob("*.json")]
    failed = [r for r in runs if not r["converged"]]
    assert len(failed) == 1 and "dy, hole_x, hole_y failed" in failed[0]["reason"], runs
    # (its decisions so far: none when the signals were gone at the first measurement)
    assert failed[0]["dofs"] == ["X", "Y", "Z"] and isinstance(failed[0]["steps"], list)


def test_a_robot_link_lost_mid_job_fails_it_holds_still_and_recovers(trained, tmp_path):
    async def scenario(hardware, daemon, program):
        await _place(hardware, [0.8, 0.3, -0.6])
        job = asyncio.create_task(program.correct())
        await _controlling(daemon)
        await hardware.acall("pause_robot", 60)  # 0.24 s of silence: past the daemon's grace
        result = await job
        states = [t.target for t in daemon.states.history]
        deadline = time.monotonic() + 5
        while daemon.states.state != READY:
            assert time.monotonic() < deadline, "no recovery"
            await asyncio.sleep(0.01)
        again = await program.correct()
        return result, states, again, np.array(await hardware.acall("truth"))[:3]

    sim = _from(trained, tmp_path)
    sim.overrides = {"control": {"link_timeout": 0.1}}
    result, states, again, truth = asyncio.run(run(sim, _quiet, scenario))
    assert not result["ok"] and "link was lost" in result["reason"]
    assert FAULT in states
    assert again["converged"] and np.abs(truth).max() < 0.01


def test_the_robot_asking_for_a_job_in_the_wrong_state_is_refused(trained, tmp_path):
    async def scenario(hardware, daemon, program):
        daemon.model = None  # as if the cell had never been trained …
        daemon.states.has_model = False
        refused = await program.correct()  # … the robot asks for a correction
        status = (await hardware.acall("robot_status"))["status"]
        with pytest.raises(TransitionRefusedError, match="no model"):
            daemon.request("correct")
        return refused, status, daemon.states.state

    refused, status, state = asyncio.run(run(_from(trained, tmp_path), _quiet, scenario))
    assert not refused["ok"] and refused["reason"] == "refused"
    assert not status & rsi_jobs.BUSY and state == READY


def test_a_second_job_while_one_runs_is_refused(tmp_path):
    config = load_config(_config_file(tmp_path))

    async def go():
        daemon = CellDaemon(config, say=_quiet, rsi_port=0)
        daemon.states.handle("train", "a training runs")  # the cell is busy training
        with pytest.raises(TransitionRefusedError, match="not possible while nominal"):
            daemon.request("train")

    asyncio.run(go())


def _config_file(tmp_path):
    from simulators.simulated_cell import CONFIG

    text = CONFIG.read_text().replace("./vsd-simulated", str(tmp_path))
    path = tmp_path / "cell.yaml"
    path.write_text(text)
    return path


def test_a_part_that_differs_from_the_trained_one_ends_the_job_with_the_form_deviation(
    trained, tmp_path
):
    async def scenario(hardware, daemon, program):
        # the part is 0.8 mm too short: its end wall, seen only by dx, has moved
        await hardware.acall("place", [0.2, 0.1, 0.0, 0, 0, 0], {"end": -0.8})
        return await program.correct(), daemon.states.state

    result, state = asyncio.run(run(_from(trained, tmp_path), _quiet, scenario))
    assert not result["ok"] and result["reason"].startswith("form deviation:")
    # the cause depends on X's linear range, which the training finds anew each time
    # (-1.16 … +1.0, -0.04 … +1.12, -0.26 … +0.52 mm seen): inside it the part differs,
    # outside it the model cannot judge; which cause for which range: test_form_deviation
    causes = ("the part differs from the trained one", "outside the linear range it was trained")
    assert any(cause in result["reason"] for cause in causes) and state == READY


def test_vsd_ctl_runs_a_correction_job_through_the_operator_socket(trained, tmp_path):
    from vsd.ops.control_socket import ControlServer

    sock = tmp_path / "vsd.sock"

    async def ctl(*args):
        code, out, _ = await vsd_ctl(sock, *args)
        return code, out

    async def scenario(hardware, daemon, program):
        server = await ControlServer(daemon, sock).start()
        try:
            await _place(hardware, [0.5, -0.5, 0.3])
            status = await ctl("status", "--json")
            corrected = await ctl("correct")
            models = await ctl("models")
            return status, corrected, models, np.array(await hardware.acall("truth"))[:3]
        finally:
            await server.close()

    status, corrected, models, truth = asyncio.run(run(_from(trained, tmp_path), _quiet, scenario))
    assert status[0] == 0 and json.loads(status[1])["state"] == READY
    code, text = corrected
    assert code == 0 and "correct started" in text and "state ready → controlling" in text
    assert "correct: ok — converged" in text and np.abs(truth).max() < 0.01
    assert models[0] == 0 and "* " in models[1]  # the current model is marked


@pytest.mark.realtime
def test_the_sample_delay_is_measured_and_after_alignment_is_close_to_zero(tmp_path):
    """Every sensor sends data 40 ms old. Training pairs each pose with the signals at its
    instant minus the configured delay: with none configured, the hysteresis analysis of
    a three-speed trace measures the 40 ms; with 40 ms configured, it measures about 0."""
    import yaml

    from simulators.cell_hardware import HardwareSettings
    from simulators.simulated_cell import CONFIG
    from vsd.hysteresis import determine
    from vsd.trace_csv import read_trace

    template = yaml.safe_load(CONFIG.read_text())
    measured, lateness = [], []
    for configured in (0.0, 0.04):
        signals = {
            name: {**spec, "delay": configured} for name, spec in template["signals"].items()
        }
        overrides = {
            "dofs": {"train": ["X"], "control": ["X"]},
            # long enough legs that every speed keeps constant-speed samples on a busy machine
            "training": {"range": {"X": 2.5}, "speeds": [1.5], "dual_speed": [1.0, 2.5]},
            "signals": signals,
        }
        storage = tmp_path / f"delay-{configured}"
        sim = Simulation(
            cycles=0,
            seed=2,
            storage=storage,
            hardware=HardwareSettings(seed=2, delay=0.04),
            overrides=overrides,
        )
        with WakeFloor() as wake:  # how late this process's reader threads wake meanwhile
            asyncio.run(run(sim, _quiet))
        lateness += wake.lateness
        (trace_file,) = (storage / "traces").glob("training-*.csv")
        analysis = determine([read_trace(trace_file)])
        assert analysis.sample_delay is not None, analysis.notes
        measured.append(analysis.sample_delay)
    before, after = measured
    # (the analysis reports a signal that lags the robot with a negative Δt)
    # The alignment moves the measured lag by the configured 40 ms, whatever the machine's
    # load adds to both runs alike (on top of the threads' typical wake-up lateness).
    late = float(np.quantile(lateness, 0.9))
    assert after - before == pytest.approx(0.04, abs=0.012 + late), (before, after, late)
    # Samples are stamped when the device had them ready (docs/sample-time.md): the least
    # delayed reads tie the lasers' and the Gocator's axes to ours, so a busy machine can
    # still only add lag (when no read of a window was prompt), never remove it; the camera,
    # whose frames leave 60-150 ms after their exposure at load 10-16, is tied by its
    # timestamp latch instead (within half a GVCP round trip, either way) — so the measured
    # lag is about the true one or more, and after the alignment at most what load adds.
    assert before < -0.04 + 0.012, before
    assert after < 0.012, (before, after)


# -- six DOFs: rotated and shifted parts ----------------------------------------------------


def test_the_six_dof_scenario_corrects_rotated_and_shifted_parts(tmp_path, capsys):
    args = ["simulate", "--scenario", "six-dof", "--cycles", "2", "--seed", "0"]
    assert main([*args, "--storage", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    ident = out["identification"]
    assert ident["dofs"] == ["X", "Y", "Z", "A", "B", "C"]
    # every DOF observable: the model was accepted (min_cod) and is well conditioned
    assert min(ident["cod"]) >= 0.95 and ident["condition"] < 20
    for cycle in out["cycles"]:
        offset, error = np.array(cycle["offset"]), np.array(cycle["final_error"])
        assert len(offset) == 6 and np.abs(offset[3:]).max() > 0.05  # the part was turned
        assert cycle["converged"], cycle
        # the true error in the part's frame: ±0.01 mm and ±0.01°
        assert np.abs(error[:3]).max() < 0.01 and np.abs(error[3:]).max() < 0.01, error
