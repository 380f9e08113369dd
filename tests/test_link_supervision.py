"""The daemon supervises its RSI link process (issue 17): killed, it is counted, logged
once and restarted on the same port after a back-off no shorter than the robot's Timeout;
meanwhile the link counts as silent, so a running job fails with the reason."""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import signal
import socket
import time

import numpy as np
import pytest
from structlog.testing import capture_logs

from drivers.kuka_rsi.endpoint import EndpointConfig
from drivers.kuka_rsi.server import LinkConfig
from simulators.simulated_cell import Simulation, run
from tests.cell_files import cell_file, free_port
from tests.test_run import _running_daemon
from vsd.daemon.jobs import JobFailedError, Watch
from vsd.daemon.links.rsi import RsiRobotLink
from vsd.daemon.rsi_jobs import RsiRobot
from vsd.daemon.states import FAULT, READY
from vsd.daemon.supervise import Backoff
from vsd.ops.metrics import link_families


def test_the_backoff_doubles_up_to_its_longest_and_resets_after_a_healthy_run():
    backoff = Backoff(first=0.5, longest=3.0, healthy=30.0)
    backoff.started(0.0)
    assert [backoff.died(t) for t in (1.0, 2.0, 3.0, 4.0, 5.0)] == [0.5, 1.0, 2.0, 3.0, 3.0]
    backoff.started(10.0)
    assert backoff.died(20.0) == 3.0  # ran 10 s only: the same trouble
    backoff.started(30.0)
    assert backoff.died(61.0) == 0.5  # ran 31 s: a new trouble starts from the first delay
    with pytest.raises(ValueError):
        Backoff(first=0.0)


def _telegram(ipoc: int) -> bytes:
    return (
        f'<Rob TYPE="KUKA"><RIst X="1" Y="2" Z="3" A="0" B="0" C="0"/><Tech C11="0"/>'
        f"<IPOC>{ipoc}</IPOC></Rob>"
    ).encode()


def _answers(robot: socket.socket, port: int, ipoc: int, timeout: float = 1.0) -> bool:
    """One robot telegram to the link: does its reply come?"""
    robot.settimeout(timeout)
    robot.sendto(_telegram(ipoc), ("127.0.0.1", port))
    try:
        return f"<IPOC>{ipoc}</IPOC>".encode() in robot.recv(65536)
    except TimeoutError:
        return False


def _until(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, what
        time.sleep(0.02)


def test_a_killed_link_process_is_restarted_on_its_port_and_a_running_job_fails_meanwhile():
    endpoint = EndpointConfig(cycle=0.004, session_gap_cycles=100)
    config = LinkConfig(port=0, host="127.0.0.1", endpoint=endpoint, realtime_priority=None)
    robot = RsiRobot(config).start()
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the robot's one socket
    try:
        port = robot.port
        assert _answers(peer, port, 10)
        watch = Watch(robot, 60.0, "training", grace=0.1)
        first = robot.link._process.pid
        with capture_logs() as logs:
            started = time.monotonic()
            os.kill(first, signal.SIGKILL)
            _until(lambda: robot.down_reason, 5, "the death was not noticed")
            assert robot.silent_for() == float("inf") and not robot.linked
            with pytest.raises(JobFailedError, match="link process died") as failed:
                watch.check()
            assert failed.value.event == "link_lost"
            _until(lambda: robot.restarts == 1, 30, "the link process did not come back")
            back = time.monotonic() - started
        assert robot.link._process.pid != first and robot.port == port
        assert robot.down_reason == "" and robot.link.alive
        # never sooner than the robot's Timeout: by then it has broken RSI off
        assert back >= endpoint.session_gap_cycles * endpoint.cycle
        ipocs = iter(range(20, 10_000))
        _until(lambda: _answers(peer, port, next(ipocs), 0.2), 10, "the new link is silent")
        died = [e for e in logs if e["event"] == "robot link process died"]
        assert len(died) == 1 and died[0]["exit_code"] == -signal.SIGKILL
        # the new process's own counters (published just after its reply went out)
        _until(lambda: robot.state().counters["replies"] >= 1, 5, "no replies counted")
        metrics = {f.name: f for f in link_families(RsiRobotLink(robot).status())}
        assert metrics["vsd_rsi_link_restarts"].samples[0].value == 1
        assert metrics["vsd_rsi_socket_errors"].samples[0].value == 0
    finally:
        peer.close()
        robot.close()
    assert robot.restarts == 1 and not robot.watcher._thread


def _link_process(daemon_pid: int) -> int:
    """The daemon's RSI link process (a spawned child; the other is multiprocessing's
    resource tracker)."""
    for task in os.listdir(f"/proc/{daemon_pid}/task"):
        with open(f"/proc/{daemon_pid}/task/{task}/children") as f:
            for pid in f.read().split():
                with open(f"/proc/{pid}/cmdline", "rb") as cmd:
                    if b"spawn_main" in cmd.read():
                        return int(pid)
    raise AssertionError("no link process")


def test_a_link_process_killed_during_a_daemon_run_comes_back_and_answers(tmp_path):
    port = free_port()
    with _running_daemon(cell_file(tmp_path, rsi_port=port)) as daemon:
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            ipocs = iter(range(1, 100_000))
            _until(lambda: _answers(peer, port, next(ipocs), 0.2), 20, "the link is silent")
            first = _link_process(daemon.pid)
            os.kill(first, signal.SIGKILL)
            _until(lambda: _link_process_or_none(daemon.pid) not in (None, first), 30, "no restart")
            _until(lambda: _answers(peer, port, next(ipocs), 0.2), 20, "the new link is silent")
            assert daemon.poll() is None
        finally:
            peer.close()
        daemon.send_signal(signal.SIGTERM)
        output = daemon.communicate(timeout=30)[0]
    assert output.count("robot link process died") == 1, output
    assert "robot link process restarted" in output


def _link_process_or_none(daemon_pid: int) -> int | None:
    try:
        return _link_process(daemon_pid)
    except (AssertionError, OSError):
        return None


# -- the whole cell: the link process killed during a correction job ------------------------


def _quiet(_text: str) -> None:
    pass


async def _auntil(check, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not check():
        assert time.monotonic() < deadline, what
        await asyncio.sleep(0.02)


def test_a_link_process_killed_mid_job_fails_the_job_holds_the_cell_and_comes_back(
    trained, tmp_path
):
    storage = tmp_path / "cell"
    shutil.copytree(trained, storage)
    sim = Simulation(cycles=0, seed=1, storage=storage, retrain=False)

    async def scenario(hardware, daemon, program):
        await hardware.acall("place", [0.6, -0.4, 0.5, 0, 0, 0], {})
        done = len(daemon.results)
        job = asyncio.create_task(program.correct())
        await _auntil(lambda: daemon.states.state == "controlling", 30, "no job")
        os.kill(daemon.robot.link._process.pid, signal.SIGKILL)
        await _auntil(lambda: len(daemon.results) > done, 30, "the job did not fail")
        failed, state = daemon.results[done], daemon.states.state
        with contextlib.suppress(RuntimeError):  # the robot stopped RSI: no replies came
            await job
        await _auntil(lambda: daemon.robot.restarts == 1, 30, "the link did not come back")
        await program.start()  # the operator starts the robot program again: RSI_ON
        await _auntil(lambda: daemon.states.state == READY, 30, "the cell did not recover")
        again = await program.correct()
        truth = np.array(await hardware.acall("truth"))[:3]
        return failed, state, again, truth

    failed, state, again, truth = asyncio.run(run(sim, _quiet, scenario))
    assert not failed["ok"] and "RSI link process died" in failed["reason"], failed
    assert state == FAULT  # the safe state: no motion until the link and signals are back
    assert again["ok"] and again["converged"], again
    assert np.abs(truth).max() < 0.01


def _job_telegram(ipoc: int, job: int) -> bytes:
    return _telegram(ipoc).replace(b'C11="0"', f'C11="{job}"'.encode())


def test_a_job_request_wakes_the_daemons_loop_and_still_does_after_a_restart():
    """The link process's word that the robot's job input changed reaches the daemon's
    loop through RsiRobotLink (RobotLink.listen), and a restarted link process writes to
    the same wake-up pipe (issue 23: a job request taken as it comes, not polled for)."""
    endpoint = EndpointConfig(cycle=0.004, session_gap_cycles=25)
    config = LinkConfig(
        port=0, host="127.0.0.1", endpoint=endpoint, realtime_priority=None, job_input="Tech.C11"
    )
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    async def scenario() -> None:
        link = RsiRobotLink(RsiRobot(config))
        woken = asyncio.Event()
        link.listen(woken.set)
        await link.start()
        loop = asyncio.get_running_loop()
        try:
            port = link.robot.port

            def send(ipoc: int, job: int) -> bool:
                """One telegram with the job input: does its reply come?"""
                peer.settimeout(1.0)
                peer.sendto(_job_telegram(ipoc, job), ("127.0.0.1", port))
                return f"<IPOC>{ipoc}</IPOC>".encode() in peer.recv(65536)

            async def ask(ipoc: int, job: int) -> None:
                woken.clear()
                assert await loop.run_in_executor(None, send, ipoc, job)
                await asyncio.wait_for(woken.wait(), 10.0)  # a guard, not a timing

            await ask(10, 1)
            assert link.robot.request().job == "train"
            await ask(11, 0)
            assert link.robot.request().cleared
            os.kill(link.robot.link._process.pid, signal.SIGKILL)
            deadline = time.monotonic() + 30
            while link.restarts == 0:  # the supervisor starts a new process, same port
                assert time.monotonic() < deadline, "the link process was not restarted"
                await asyncio.sleep(0.05)
            await ask(12, 2)
            assert link.robot.request().job == "correct"
        finally:
            await link.close()

    try:
        asyncio.run(scenario())
    finally:
        peer.close()
