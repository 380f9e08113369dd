"""``vsd run``: the daemon's foreground entry point refuses a bad configuration before it
starts anything, and stops cleanly on SIGTERM (the link process goes with it)."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time

import serial

from tests.cell_files import cell_file, cell_text, free_port


def test_a_bad_configuration_is_refused_with_every_problem(tmp_path):
    bad = tmp_path / "cell.yaml"
    bad.write_text("cell: {name: x}\nrobot: {link: rsi}\nsensors: {}\nsignals: {}\n")
    done = subprocess.run(
        [sys.executable, "-m", "vsd.cli.main", "run", str(bad)], capture_output=True, text=True
    )
    assert done.returncode == 1
    assert f"{bad}:" in done.stderr and "dofs: is required" in done.stderr


@contextlib.contextmanager
def _running_daemon(path):
    """``vsd run`` in a subprocess, once its robot link is up; killed if a test fails."""
    daemon = subprocess.Popen(
        [sys.executable, "-m", "vsd.cli.main", "run", str(path), "--log-level", "warning"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 20
        lines = []
        while not any("robot link rsi-udp on port" in line for line in lines):
            assert time.monotonic() < deadline and daemon.poll() is None, lines
            lines.append(daemon.stdout.readline())
        yield daemon
    finally:
        if daemon.poll() is None:
            daemon.kill()
        daemon.wait()
        daemon.stdout.close()


def test_the_daemon_runs_until_sigterm_and_stops_cleanly(tmp_path):
    port = free_port()
    path = cell_file(tmp_path, rsi_port=port)
    with _running_daemon(path) as daemon:
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:  # the port is the daemon's: a second bind fails
            probe.bind(("127.0.0.1", port))
            raise AssertionError("the RSI port is not bound")
        except OSError:
            pass
        finally:
            probe.close()
        daemon.send_signal(signal.SIGTERM)
        assert daemon.wait(15) == 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))  # free again: the link process is gone


def test_a_daemon_killed_outright_takes_its_link_process_with_it(tmp_path):
    """SIGKILL leaves no cleanup to the daemon: the link process notices its parent is
    gone and ends, so no orphan keeps answering the robot."""
    port = free_port()
    path = cell_file(tmp_path, rsi_port=port)
    with _running_daemon(path) as daemon:
        daemon.kill()
        daemon.wait()
    deadline = time.monotonic() + 5
    while True:  # the port comes free once the orphaned link process has ended
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind(("127.0.0.1", port))
            break
        except OSError:
            assert time.monotonic() < deadline, "the link process outlived its daemon"
            time.sleep(0.05)


def test_a_taken_rsi_port_ends_the_daemon_with_the_reason(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        path = cell_file(tmp_path, rsi_port=port)
        done = subprocess.run(
            [sys.executable, "-m", "vsd.cli.main", "run", str(path), "--log-level", "warning"],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert done.returncode == 1
    assert "the robot link cannot start" in done.stderr and f":{port}" in done.stderr


def test_a_3964r_port_held_by_another_reader_ends_the_daemon_with_one_clear_line(tmp_path):
    master, slave = os.openpty()
    port = os.ttyname(slave)
    text = cell_text(tmp_path)
    serial_robot = f"robot:\n  link: 3964r\n  serial: {{port: '{port}'}}\n"
    path = tmp_path / "cell.yaml"
    path.write_text(text[: text.index("robot:\n")] + serial_robot + text[text.index("sensors:") :])
    try:
        with serial.Serial(port, exclusive=True):  # another program holds the robot's line
            done = subprocess.run(
                [sys.executable, "-m", "vsd.cli.main", "run", str(path), "--log-level", "warning"],
                capture_output=True,
                text=True,
                timeout=60,
            )
    finally:
        os.close(master)
        os.close(slave)
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    said = [line for line in done.stderr.splitlines() if "robot link" in line]
    assert said == [
        f"vsd run: the robot link cannot start: serial port {port} is in use by another reader"
    ], done.stderr
