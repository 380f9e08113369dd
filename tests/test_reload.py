"""A reload between jobs is a new CellConfig: the sensors, the signals and the robot link
change in place (the old driver or link stops, the new one starts, no job begins
meanwhile); a new link that cannot start rolls back to the running one; a model the new
signals, control signals or DOFs do not fit is no longer used. Over real transports: the
RSI link on loopback UDP, the 3964R link on a pty."""

from __future__ import annotations

import asyncio
import contextlib
import socket

import numpy as np
import pytest
from structlog.testing import capture_logs

from drivers.serial3964 import telegrams as tg
from simulators.krl_robot import KrlRobotSimulator
from tests.cell_files import cell_text, free_port
from tests.test_link_supervision import _answers
from tests.test_model_fit import _store_model
from vsd.config import load_config
from vsd.control.joint_play import JointPlayModel
from vsd.daemon.arm import link_mark
from vsd.daemon.cell import CellDaemon
from vsd.daemon.states import IDLE, READY, WORKING, TransitionRefusedError


def _quiet(_text: str) -> None:
    pass


def _serial(text: str, port: str) -> str:
    """The same cell over 3964R on ``port``."""
    start, end = text.index("robot:\n"), text.index("\nsensors:")
    return text[:start] + f"robot:\n  link: 3964r\n  serial: {{port: '{port}'}}\n" + text[end + 1 :]


async def _answered(port: int, ipoc: int, timeout: float = 2.0) -> bool:
    """Does the RSI link on ``port`` answer one robot telegram (from a fresh socket)?"""

    def ask() -> bool:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as robot:
            return _answers(robot, port, ipoc, timeout)

    return await asyncio.to_thread(ask)


def test_a_sensor_change_replaces_its_driver_and_a_signal_change_its_hub(tmp_path):
    text = cell_text(tmp_path)
    first, second, third, bad = (tmp_path / f"{n}.yaml" for n in ("a", "b", "c", "d"))
    first.write_text(text)
    old = "dz1: {kind: optoncdt, url: " + f"{tmp_path}/no-such-tty, start_of_range: 40, rate: 750}}"
    assert old in text
    second.write_text(text.replace(old, old.replace("rate: 750", "rate: 375")))
    bad.write_text(text.replace(old, old.replace("rate: 750", "rate: 500")))  # not an ILD1402's
    third.write_text(
        second.read_text().replace(
            "dz1: {sensor: dz1, evaluation: distance}", "dz1: {sensor: dz2, evaluation: distance}"
        )
    )

    async def go():
        async with CellDaemon(load_config(first), say=_quiet, rsi_port=0) as daemon:
            before = {d.name: d for d in daemon.drivers}
            failed = await daemon.reload(load_config(bad))  # the driver refuses: the old stay
            assert failed.startswith("refused: the new sensors cannot be set up"), failed
            assert daemon.drivers == list(before.values())
            tasks = [t for t in daemon._tasks if t.get_name() == "sensor dz1"]
            assert len(tasks) == 1 and not tasks[0].done()
            applied = await daemon.reload(load_config(second))
            await asyncio.sleep(0.05)
            after = {d.name: d for d in daemon.drivers}
            running = [t for t in daemon._tasks if t.get_name() == "sensor dz1"]
            assert all(t.done() for t in tasks) and len(running) == 1 and not running[0].done()
            hub = daemon.hub
            signals = await daemon.reload(load_config(third))
            assert daemon.hub is not hub and daemon.runner.hub is daemon.hub
            assert daemon.hub._by_sensor["dz2"][0][0] == "dz1"  # dz1 is read from dz2 now
            return before, after, applied, signals, daemon.config

    before, after, applied, signals, config = asyncio.run(go())
    assert applied == "applied" and config.sensors["dz1"].rate == 375
    assert after["dz1"] is not before["dz1"] and after["dz1"].rate == 375
    assert set(after) == set(before)
    assert signals == "applied" and config.signals["dz1"].sensor == "dz2"


def test_a_change_of_the_sample_delays_alone_is_applied(tmp_path):
    text = cell_text(tmp_path)
    first, second = tmp_path / "a.yaml", tmp_path / "b.yaml"
    first.write_text(text)
    old = "dz2: {sensor: dz2, evaluation: distance}"
    assert old in text
    second.write_text(text.replace(old, old.replace("}", ", delay: 0.03}")))

    async def go():
        async with CellDaemon(load_config(first), say=_quiet, rsi_port=0) as daemon:
            hub = daemon.hub
            outcome = await daemon.reload(load_config(second))
            assert daemon.hub is hub  # the same rings: only the delays change
            return outcome, dict(daemon.hub.delays), daemon.config

    outcome, delays, config = asyncio.run(go())
    assert outcome.startswith("applied") and delays["dz2"] == 0.03 and delays["dz1"] == 0.0
    assert config.signals["dz2"].delay == 0.03


def test_a_new_rsi_port_closes_the_old_link_and_no_job_begins_meanwhile(tmp_path):
    old_port, new_port = free_port(), free_port()
    first, second = tmp_path / "a.yaml", tmp_path / "b.yaml"
    first.write_text(cell_text(tmp_path, rsi_port=old_port))
    second.write_text(cell_text(tmp_path, rsi_port=new_port))
    states: list[str] = []

    async def go():
        async with CellDaemon(load_config(first), say=_quiet) as daemon:
            daemon.listeners.append(lambda t: states.append(t.target))
            assert await _answered(old_port, 10)
            reload = asyncio.create_task(daemon.reload(load_config(second)))
            await asyncio.sleep(0)  # the reload has begun: the old link is closing
            with pytest.raises(TransitionRefusedError, match="a reload is under way"):
                daemon.request("train")
            outcome = await reload
            during = list(states)
            new, old = await _answered(new_port, 11), await _answered(old_port, 12, 0.3)
            daemon.request("train").cancel()  # after the reload, jobs begin again
            return outcome, during, new, old, daemon

    outcome, during, new, old, daemon = asyncio.run(go())
    assert outcome == "applied" and new and not old
    assert daemon.config.robot.rsi.port == new_port and daemon.reloads["applied"] == 1
    assert during == [] and states[0] in WORKING  # no job during the reload, one after it


def test_a_cell_goes_from_rsi_to_3964r_and_back(tmp_path):
    rsi_port = free_port()
    text = cell_text(tmp_path, rsi_port=rsi_port)
    rsi, serial = tmp_path / "rsi.yaml", tmp_path / "serial.yaml"
    rsi.write_text(text)
    robot = KrlRobotSimulator()  # the KRL program's side of a pty; this test speaks for it
    serial.write_text(_serial(text, robot.port))

    async def go():
        async with CellDaemon(load_config(rsi), say=_quiet) as daemon:
            to_serial = await daemon.reload(load_config(serial))
            kind, up = daemon.link_kind, daemon.status.link.up
            hello = await asyncio.to_thread(robot._exchange, tg.hello())  # over the pty
            to_rsi = await daemon.reload(load_config(rsi))
            back = await _answered(rsi_port, 20)
            return to_serial, kind, up, hello, to_rsi, back, daemon

    try:
        to_serial, kind, up, hello, to_rsi, back, daemon = asyncio.run(go())
    finally:
        robot.stop()
    assert to_serial == "applied" and kind == "3964r" and up
    assert hello.verb == "READY"
    assert to_rsi == "applied" and back and daemon.link_kind == "rsi-udp"
    assert daemon.reloads["applied"] == 2


@pytest.mark.parametrize("how", ["no serial port", "rsi port taken"])
def test_a_new_link_that_cannot_start_rolls_back_to_the_old_one(tmp_path, how):
    port = free_port()
    text = cell_text(tmp_path, rsi_port=port)
    first, second = tmp_path / "a.yaml", tmp_path / "b.yaml"
    first.write_text(text)
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    if how == "no serial port":
        second.write_text(_serial(text, str(tmp_path / "no-tty")))
    else:
        second.write_text(text.replace(f"port: {port}", f"port: {taken.getsockname()[1]}"))

    async def go():
        async with CellDaemon(load_config(first), say=_quiet) as daemon:
            before = daemon.config
            with capture_logs() as logs:
                outcome = await daemon.reload(load_config(second))
            return outcome, logs, before, await _answered(port, 30), daemon

    try:
        outcome, logs, before, answered, daemon = asyncio.run(go())
    finally:
        taken.close()
    assert outcome.startswith("refused: the new robot link cannot start"), outcome
    assert outcome.endswith("the old one runs again")
    assert daemon.config is before and answered and daemon.link_kind == "rsi-udp"
    assert daemon.reloads == {"rolled_back": 1}
    errors = [e for e in logs if e["log_level"] == "error"]
    assert len(errors) == 1 and "rolled back" in errors[0]["event"], logs
    assert daemon.status.reloads == {"rolled_back": 1}


SIGNAL = ("dz1: {sensor: dz1, evaluation: distance}", "dz1: {sensor: dz2, evaluation: distance}")
CONTROL = ("", "control_signals:\n  z: 0.5*dz1 + 0.5*dz2\n  dx: dx\n  dy: dy\n  edge_x: edge_x\n")
DOFS = ("  train: [X, Y, Z]\n  control: [X, Y, Z]", "  train: [X, Y]\n  control: [X, Y]")


@pytest.mark.parametrize("edit", [SIGNAL, CONTROL, DOFS], ids=["signal", "control", "dofs"])
def test_a_reload_the_model_does_not_fit_stops_its_use_and_asks_for_training(tmp_path, edit):
    text = cell_text(tmp_path)
    first, second = tmp_path / "a.yaml", tmp_path / "b.yaml"
    first.write_text(text)
    assert edit[0] in text
    second.write_text(text.replace(*edit) if edit[0] else text + edit[1])
    version = _store_model(load_config(first))

    async def go():
        async with CellDaemon(load_config(first), say=_quiet, rsi_port=0) as daemon:
            assert daemon.model.version == version and daemon.states.state == READY
            outcome = await daemon.reload(load_config(second))
            with pytest.raises(TransitionRefusedError, match="no model"):
                daemon.request("correct")
            return outcome, daemon

    outcome, daemon = asyncio.run(go())
    assert outcome.startswith("applied; the model is not used") and "train the cell" in outcome
    assert daemon.model is None and daemon.states.state == IDLE
    assert not daemon.states.has_model
    assert daemon.status.model is None and "changed since it was trained" in str(
        daemon.status.model_problem
    )


def test_the_envelope_restarts_the_rsi_link_that_enforces_it_and_the_gain_does_not(tmp_path):
    port = free_port()
    text = cell_text(tmp_path, rsi_port=port)
    envelope = "envelope: {X: 5, Y: 5, Z: 5, A: 0.5, B: 0.5, C: 0.5}"
    assert envelope in text and "gain: 0.7" in text
    first, gain, narrow = (tmp_path / f"{n}.yaml" for n in ("a", "b", "c"))
    first.write_text(text)
    gain.write_text(text.replace("gain: 0.7", "gain: 0.5"))
    narrow.write_text(gain.read_text().replace(envelope, envelope.replace("X: 5", "X: 2")))

    async def go():
        async with CellDaemon(load_config(first), say=_quiet) as daemon:
            link = daemon.link
            assert await daemon.reload(load_config(gain)) == "applied"
            same = daemon.link is link
            assert await daemon.reload(load_config(narrow)) == "applied"
            return same, daemon.link is not link, await _answered(port, 40), daemon

    same, restarted, answered, daemon = asyncio.run(go())
    assert same and restarted and answered
    assert daemon.robot.config.endpoint.envelope[0] == 2.0  # what the link process enforces


def _tracked(daemon: CellDaemon) -> None:
    """The arm tracker a converged correction job leaves (a joint play on X Y Z)."""
    play = JointPlayModel(("X", "Y", "Z"), ("A1", "A2", "A3"), np.eye(3), np.full(3, 0.003))
    runner = daemon.runner
    assert runner.arm.for_job(play, play.dofs, runner.position.name, link_mark(runner.link))


def test_a_reload_that_swaps_the_robot_link_forgets_the_arm_tracker(tmp_path):
    """A swapped-in link counts its restarts and lost links from zero again: the tracker's
    key would match, though the robot behind the new link may be another one."""
    text = cell_text(tmp_path)
    first, gain, moved = (tmp_path / f"{n}.yaml" for n in ("a", "b", "c"))
    first.write_text(text)
    gain.write_text(text.replace("gain: 0.7", "gain: 0.5"))
    moved.write_text(cell_text(tmp_path).replace("gain: 0.7", "gain: 0.5"))  # another port

    async def go():
        async with CellDaemon(load_config(first), say=_quiet) as daemon:
            _tracked(daemon)
            assert await daemon.reload(load_config(gain)) == "applied"
            kept = daemon.runner.arm.tracker is not None
            assert await daemon.reload(load_config(moved)) == "applied"
            return kept, daemon.runner.arm.tracker

    kept, after = asyncio.run(go())
    assert kept and after is None


def test_the_drivers_are_paced_idle_while_no_job_runs_and_new_drivers_too(tmp_path):
    """The daemon's loop tells the drivers whether a job runs (they read less often while
    the cell waits); drivers a reload put in are told at the next look."""
    first = tmp_path / "a.yaml"
    first.write_text(cell_text(tmp_path))
    daemon = CellDaemon(load_config(first), say=lambda _t: None, rsi_port=0)
    told: list = []
    for driver in daemon.drivers:
        driver.pace = told.append  # what each driver is told
    paced = daemon._pace(None)
    assert told == [False] * len(daemon.drivers)
    assert daemon._pace(paced) == paced and len(told) == len(daemon.drivers)  # no change
    daemon.runner.states.state = "training"  # a job runs
    paced = daemon._pace(paced)
    assert told[len(daemon.drivers) :] == [True] * len(daemon.drivers)
    daemon.drivers = list(daemon.drivers)  # a reload's new list
    told.clear()
    daemon._pace(paced)
    assert told == [True] * len(daemon.drivers)


def test_the_job_loop_looks_less_often_while_the_cell_waits_and_a_job_is_paced_at_once(
    tmp_path, monkeypatch
):
    """While the cell waits the loop pauses idly between looks (until the next IDLE_LOOK
    tick or the link's word), while a job runs every POLL (10 ms); a job that starts tells
    the drivers at its transition, not at the loop's next look (the loop's pauses recorded,
    no real time)."""
    path = tmp_path / "a.yaml"
    path.write_text(cell_text(tmp_path))
    daemon = CellDaemon(load_config(path), say=lambda _t: None, rsi_port=0)
    told: list = []
    for driver in daemon.drivers:
        driver.pace = told.append
    looks: list = []
    daemon.link.poll = lambda runner: looks.append(runner.states.state)
    pauses: list = []

    async def pause(working: bool) -> None:
        pauses.append(working)
        if len(pauses) == 3:  # a job starts meanwhile: its transition says so
            daemon.runner.states.state = "training"
            daemon.runner.changed()
            assert told[-len(daemon.drivers) :] == [True] * len(daemon.drivers)
        if len(pauses) == 5:
            raise asyncio.CancelledError

    monkeypatch.setattr(daemon, "_pause", pause)
    with pytest.raises(asyncio.CancelledError):
        asyncio.run(daemon._serve())
    assert pauses == [True, False, False, True, True]  # working until first told otherwise
    assert told[: len(daemon.drivers)] == [False] * len(daemon.drivers)
    assert len(looks) == 4 and looks[2:] == ["training"] * 2 and "training" not in looks[:2]


def test_the_idle_loop_looks_as_soon_as_the_link_says_the_robot_asked(tmp_path, monkeypatch):
    """While the cell waits, the loop's look comes when the link says the robot's request
    changed (RSI: the link process's wake-up), not at the next tick; a word that comes
    while the loop is looking makes it look once more at once (issue 23: a job's start
    was seen up to 50 ms late). The ticks are put an hour apart: every look here is the
    link's doing."""
    from vsd.daemon import cell

    monkeypatch.setattr(cell, "IDLE_LOOK", 3600.0)
    path = tmp_path / "a.yaml"
    path.write_text(cell_text(tmp_path))
    daemon = CellDaemon(load_config(path), say=lambda _t: None, rsi_port=0)
    for driver in daemon.drivers:
        driver.pace = lambda working: None
    looks: list = []

    def poll(runner) -> None:
        looks.append(asyncio.get_running_loop().time())
        if len(looks) == 1:  # the robot asks again while this look runs
            daemon._robot_asked()

    daemon.link.poll = poll

    async def scenario() -> None:
        daemon._paced = (False, id(daemon.drivers))  # the cell waits
        loop = asyncio.create_task(daemon._serve())
        try:
            for _ in range(100):  # the loop now pauses until the tick, an hour away
                await asyncio.sleep(0)
            assert looks == []
            daemon._robot_asked()  # the link process's wake-up came
            await asyncio.wait_for(_until_looks(looks, 2), 10.0)  # guard, not a timing
            for _ in range(100):
                await asyncio.sleep(0)
            assert len(looks) == 2  # woken once, once more for the word during a look
        finally:
            loop.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await loop

    asyncio.run(scenario())


async def _until_looks(looks: list, count: int) -> None:
    while len(looks) < count:
        await asyncio.sleep(0)
