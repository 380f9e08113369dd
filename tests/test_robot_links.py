"""One robot-link interface: the daemon finds its link through the registry by the cell
file's ``robot.link`` and holds one ``RobotLink``; above the seam nothing asks which kind
it holds. Operators see the link's restarts, down reason and foreign senders in the
published ``CellStatus``, which metrics and the operator socket read."""

from __future__ import annotations

import ast
import asyncio
import dataclasses
import json
import os
from pathlib import Path

import pytest
from prometheus_client.exposition import generate_latest

from tests.cell_files import cell_text
from vsd.cli.ctl import _show
from vsd.config import load_config
from vsd.daemon.cell import CellDaemon
from vsd.daemon.links import LINKS, LinkStartError, RobotLink, link_class
from vsd.daemon.links.rsi import RsiRobotLink
from vsd.daemon.links.serial import SerialRobotLink
from vsd.daemon.runner import JobResult
from vsd.daemon.status import CellStatus
from vsd.ops.control_socket import status
from vsd.ops.metrics import Metrics

REPO = Path(__file__).resolve().parents[1]
SERIAL = "robot:\n  link: 3964r\n  serial: {port: 'socket://127.0.0.1:9', qvz: 0.05}\n"


def _serial_cell(tmp_path) -> Path:
    text = cell_text(tmp_path)
    start = text.index("robot:\n")
    end = text.index("\nsensors:")
    path = tmp_path / "cell.yaml"
    path.write_text(text[:start] + SERIAL + text[end + 1 :])
    return path


def test_the_registry_names_each_link_kind():
    assert set(LINKS) == {"rsi", "3964r"}
    assert link_class("rsi") is RsiRobotLink and link_class("3964r") is SerialRobotLink
    assert all(issubclass(link_class(kind), RobotLink) for kind in LINKS)
    with pytest.raises(ValueError, match="unknown robot link 'profibus'"):
        link_class("profibus")


def test_the_daemon_holds_one_link_of_the_kind_the_cell_file_names(tmp_path):
    rsi = tmp_path / "rsi"
    rsi.mkdir()
    (rsi / "cell.yaml").write_text(cell_text(rsi))
    daemon = CellDaemon(load_config(rsi / "cell.yaml"), say=lambda _t: None, rsi_port=0)
    assert isinstance(daemon.link, RsiRobotLink) and daemon.link.motion is daemon.robot
    serial = CellDaemon(load_config(_serial_cell(tmp_path)), say=lambda _t: None)
    assert isinstance(serial.link, SerialRobotLink) and serial.link.motion is None
    assert serial.status.link.kind == "3964r" and not serial.status.link.up


def test_nothing_above_the_seam_asks_which_link_it_holds():
    """No branching on the link kind in the daemon, ops or the daemon's CLI: only the
    registry (vsd/daemon/links) and the link modules themselves know the kinds."""
    kinds = {"rsi", "3964r", "rsi-udp", "rsi-tcp"}
    typed = {"RsiLinkConfig", "SerialLinkConfig", "RsiRobot", "Link3964", "SerialJobs"}
    own = {"links", "rsi_jobs.py", "serial_jobs.py", "supervise.py"}
    files = [
        p
        for folder in ("vsd/daemon", "vsd/ops")
        for p in (REPO / folder).rglob("*.py")
        if not own & set(p.relative_to(REPO / folder).parts)
    ] + [REPO / "vsd/cli/run.py", REPO / "vsd/cli/ctl.py"]
    found = []
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Compare):
                names = [n for n in ast.walk(node) if isinstance(n, ast.Constant)]
                if any(n.value in kinds for n in names):
                    found.append(f"{path.relative_to(REPO)}:{node.lineno}: compares with a kind")
            if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "isinstance":
                names = {getattr(n, "id", getattr(n, "attr", "")) for n in ast.walk(node.args[1])}
                if names & typed:
                    found.append(f"{path.relative_to(REPO)}:{node.lineno}: isinstance of a kind")
            if isinstance(node, ast.ImportFrom) and node.module in (
                "vsd.daemon.rsi_jobs",
                "vsd.daemon.serial_jobs",
                "drivers.serial3964.link",
                "drivers.kuka_rsi.process",
            ):
                found.append(f"{path.relative_to(REPO)}:{node.lineno}: imports {node.module}")
    # what differs between the kinds is the link's to say, or the configuration's
    # (vsd.config.control_mode: whether the link streams targets)
    assert not found, found


def test_the_status_snapshot_is_frozen_and_says_what_operators_must_see(tmp_path, capsys):
    path = tmp_path / "cell.yaml"
    path.write_text(cell_text(tmp_path))

    async def scenario():
        daemon = CellDaemon(load_config(path), say=lambda _t: None, rsi_port=0, metrics=Metrics)
        async with daemon:
            before = daemon.status
            assert isinstance(before, CellStatus)
            with pytest.raises(dataclasses.FrozenInstanceError):
                before.state = "fault"  # type: ignore[misc]
            os.kill(daemon.robot.link._process.pid, 9)  # the link process dies
            for _ in range(500):
                await asyncio.sleep(0.01)
                if daemon.status.link.down_reason:
                    break
            down = daemon.status  # published by the daemon's loop, not read by us
            assert before.link.down_reason == "" and "died" in down.link.down_reason
            scraped = generate_latest(daemon.metrics.registry).decode()
            for _ in range(3000):
                await asyncio.sleep(0.01)
                if daemon.status.link.restarts == 1:
                    break
            return down, daemon.status, scraped

    down, back, scraped = asyncio.run(scenario())
    assert back.link.restarts == 1 and back.link.kind == "rsi-udp"
    assert "vsd_robot_link_foreign_total 0.0" in scraped
    assert "vsd_robot_link_up 0.0" in scraped
    answer = {"ok": True, **status(down)}
    assert answer["link_down_reason"] == down.link.down_reason and answer["link_foreign"] == 0
    json.dumps(answer)  # the socket's answer is JSON as it is
    _show("status", answer)
    out = capsys.readouterr().out
    assert f"link down: {down.link.down_reason}" in out


def test_a_job_ends_with_a_typed_result(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text(cell_text(tmp_path))

    async def scenario():
        daemon = CellDaemon(load_config(path), say=lambda _t: None, rsi_port=0)
        async with daemon:
            task = daemon.request("train")  # no robot: the training cannot begin
            return await asyncio.wait_for(task, 60), daemon.results, daemon.status

    result, results, published = asyncio.run(scenario())
    assert isinstance(result, JobResult) and results == [result]
    assert (result.job, result.ok, result.converged) == ("train", False, False)
    assert result.reason and result.duration_s is not None and result.duration_s >= 0
    assert published.last_job == result and published.jobs[("train", "failed")] == 1
    as_json = json.loads(json.dumps(result.as_dict()))
    assert as_json["job"] == "train" and as_json["ok"] is False
    assert result["reason"] == result.reason  # read as a mapping, as the socket sends it


def test_a_3964r_port_that_cannot_open_is_one_clear_refusal(tmp_path):
    path = _serial_cell(tmp_path)
    path.write_text(path.read_text().replace("socket://127.0.0.1:9", str(tmp_path / "no-tty")))

    async def scenario():
        daemon = CellDaemon(load_config(path), say=lambda _t: None)
        with pytest.raises(LinkStartError, match="no-tty"):
            async with daemon:
                pass
        return daemon

    daemon = asyncio.run(scenario())
    assert not daemon.link.linked and all(t.done() for t in daemon._tasks)


class _JobInputs:
    """An RSI link process's shared state as the job loop sees it: the robot's job and
    position inputs, with a count of the reads (issue 23: the loop looks 100 times a
    second, and a whole LinkState is dear)."""

    def __init__(self, job: float, position: float):
        self.inputs, self.reads, self.status = (job, position), 0, None

    def job_request(self) -> tuple[float, float]:
        self.reads += 1
        return self.inputs

    def state(self):
        raise AssertionError("the job loop's look reads the whole state")

    def set_status(self, bits, message) -> None:
        self.status = (bits, message)


def test_the_rsi_job_loop_reads_the_robots_job_inputs_once_per_look():
    from types import SimpleNamespace

    from vsd.daemon import rsi_jobs

    robot = object.__new__(rsi_jobs.RsiRobot)
    robot._status, robot._session = None, None
    robot.link = _JobInputs(job=2.0, position=3.0)  # "correct" at position 3
    link = RsiRobotLink.__new__(RsiRobotLink)
    link.robot, link._latched = robot, 0
    asked: list = []
    runner = SimpleNamespace(
        busy=False,
        states=SimpleNamespace(has_model=True, state="ready"),
        request=lambda job, position: asked.append((job, position)),
        say=print,
    )
    link.poll(runner)
    assert asked == [("correct", 3)] and robot.link.reads == 1
    assert robot.link.status[0] == rsi_jobs.READY | rsi_jobs.BUSY
    # a finished job stays latched until the robot clears its job input: one read a look
    link.finished(True)
    runner.busy = False
    link.poll(runner)
    assert asked == [("correct", 3)] and robot.link.reads == 2  # latched: not taken again
    assert robot.link.status[0] == rsi_jobs.READY | rsi_jobs.DONE
    robot.link.inputs = (0.0, float("nan"))
    link.poll(runner)
    assert robot.link.reads == 3 and robot.link.status[0] == rsi_jobs.READY
