"""Ctrl-C and SIGTERM stop the long-running commands cleanly: one line, no traceback, every
child process ended, exit 130 for Ctrl-C and 0 for a service's SIGTERM.

A terminal's Ctrl-C sends SIGINT to the whole foreground process group, children
included; the tests do the same (``os.killpg`` on a command started in a session of its
own)."""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import subprocess
import sys
import threading
import time

import pytest

from tests.cell_files import cell_file, free_port

VSD = [sys.executable, "-m", "vsd.cli.main"]


class Command:
    """A vsd command in a session (process group) of its own, its output read by a thread."""

    def __init__(self, args: list[str]):
        self.process = subprocess.Popen(
            [*VSD, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self.group = self.process.pid  # the session leader's pid is the group's id
        self.lines: queue.Queue = queue.Queue()
        self.seen: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self.lines.put(line)

    def wait_for(self, text: str, timeout: float = 90.0) -> None:
        deadline = time.monotonic() + timeout
        while not any(text in line for line in self.seen):
            assert time.monotonic() < deadline, f"no {text!r} in {self.seen}"
            assert self.process.poll() is None, f"ended early: {self.seen}"
            with contextlib.suppress(queue.Empty):
                self.seen.append(self.lines.get(timeout=0.5))

    def drain(self) -> None:
        """Take what was printed so far (so that what comes later is the reaction)."""
        time.sleep(0.5)
        while not self.lines.empty():
            self.seen.append(self.lines.get_nowait())

    def finish(self, timeout: float = 60.0) -> tuple[int, list[str]]:
        code = self.process.wait(timeout)
        self.reader.join(10)
        after = []
        while not self.lines.empty():
            after.append(self.lines.get_nowait())
        return code, after

    def group_alive(self) -> bool:
        try:
            os.killpg(self.group, 0)
        except ProcessLookupError:
            return False
        return True

    def wait_group_gone(self, timeout: float = 15.0) -> None:
        deadline = time.monotonic() + timeout
        while self.group_alive():
            assert time.monotonic() < deadline, "a child process outlived the command"
            time.sleep(0.1)

    def kill(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.group, signal.SIGKILL)
        self.process.wait(10)
        self.process.stdout.close()


@contextlib.contextmanager
def command(args: list[str]):
    cmd = Command(args)
    try:
        yield cmd
    finally:
        if cmd.process.poll() is None or cmd.group_alive():
            cmd.kill()
        else:
            cmd.process.stdout.close()


def check_clean_stop(cmd: Command, code: int, after: list[str], expected: int, name: str):
    everything = "".join(cmd.seen + after)
    assert "Traceback" not in everything and "KeyboardInterrupt" not in everything, everything
    assert code == expected, everything
    assert [line.strip() for line in after if line.strip()] == [f"vsd {name}"], after
    cmd.wait_group_gone()


@pytest.mark.parametrize(
    ("signum", "to_group", "expected", "said"),
    [
        (signal.SIGINT, True, 130, "stopped (Ctrl-C)"),  # Ctrl-C: the link process gets it too
        (signal.SIGTERM, False, 0, "stopped (SIGTERM)"),
        (signal.SIGTERM, True, 0, "stopped (SIGTERM)"),  # systemd's stop: every process
    ],
)
def test_vsd_run_stops_cleanly(tmp_path, signum, to_group, expected, said):
    path = cell_file(tmp_path, rsi_port=free_port())
    with command(["run", str(path), "--log-level", "warning"]) as cmd:
        cmd.wait_for("operator socket")
        cmd.drain()
        if to_group:
            os.killpg(cmd.group, signum)
        else:
            cmd.process.send_signal(signum)
        code, after = cmd.finish()
        check_clean_stop(cmd, code, after, expected, f"run: {said}")


def test_ctrl_c_ends_the_hardware_bench_and_its_hardware_process(tmp_path):
    args = ["simulate", "--hardware-only", "--storage", str(tmp_path)]
    with command([*args, "--rsi-port", str(free_port())]) as cmd:
        cmd.wait_for("Ctrl-C ends it")
        cmd.drain()
        os.killpg(cmd.group, signal.SIGINT)
        code, after = cmd.finish()
        check_clean_stop(cmd, code, after, 130, "simulate: stopped (Ctrl-C)")


def test_ctrl_c_during_a_simulated_training(tmp_path):
    with command(["simulate", "--storage", str(tmp_path), "--cycles", "1"]) as cmd:
        cmd.wait_for("nominal:", timeout=120)
        cmd.drain()
        os.killpg(cmd.group, signal.SIGINT)
        code, after = cmd.finish()
        check_clean_stop(cmd, code, after, 130, "simulate: stopped (Ctrl-C)")


def test_ctrl_c_ends_a_link_test_with_one_line(tmp_path):
    path = cell_file(tmp_path, rsi_port=free_port())
    with command(["link-test", str(path), "--duration", "120"]) as cmd:
        cmd.wait_for("zero corrections only")
        cmd.drain()
        os.killpg(cmd.group, signal.SIGINT)
        code, after = cmd.finish()
        check_clean_stop(cmd, code, after, 130, "link-test: stopped (Ctrl-C)")
