"""Floors for the few tests that must measure the wall clock (marked ``realtime``).

A busy machine makes every process late now and then; a fixed bar (``late <= 2``, ``p99 <
4 ms``) then fails a link that is as good as the machine allows. So these tests measure,
beside themselves and under the same conditions, what a minimal RSI peer achieves — a
process that echoes each telegram's IPOC with zero corrections and does nothing else, at
the link's scheduling priority — and judge the link against that floor.

Run as a module it is that echo peer (``python -m tests.realtime echo udp|tcp [rt|plain]``:
prints its port, answers until its stdin closes, then prints its figures as JSON) or our
robot stand-in against it (``… robot udp|tcp PORT CYCLE``).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import select
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
IPOC = re.compile(rb"<IPOC>(\d+)</IPOC>")
REPLY = b'<Sen Type="ImFree"><RKorr X="0" Y="0" Z="0" A="0" B="0" C="0" /><IPOC>%s</IPOC></Sen>'


@dataclass(frozen=True)
class Floor:
    """What the minimal echo achieved against our robot stand-in."""

    cycles: int  # telegrams the stand-in sent it
    late_replies: int  # the stand-in's count of replies that were not in time
    late_episodes: int  # runs of them in a row: each one stall of the echo
    own_missed_cycles: int  # the stand-in's own misses meanwhile (it woke late, stalled)
    latency: np.ndarray  # the echo's receive-to-send times (s)

    def late_episode_bar(self, cycles: int) -> float:
        """Runs of late replies a link as good as the echo may have in ``cycles`` telegrams:
        the echo's rate, with room for chance (three times it, plus one). Runs, not
        replies: a process that does not get the CPU for 100 ms (a virtual machine's host
        busy elsewhere) misses 25 cycles at 4 ms, whatever it is."""
        # never less than for the echo's own count: a run shorter than the echo's sample
        # says no more about the rate than the sample did (3 in 91 cycles after 0 in 151)
        return 3 * (self.late_episodes + 1) * max(cycles / max(self.cycles, 1), 1.0)

    def latency_bar(self, quantile: float, cycle: float) -> float:
        """A reply latency inside the cycle, on top of what the machine costs the echo."""
        return cycle + float(np.quantile(self.latency, quantile)) if len(self.latency) else cycle


class FloorBeside:
    """The floor measured while a block runs (``with FloorBeside(...) as meter:``, then
    ``meter.floor``): the same conditions as the link's, at the same time. The echo and its
    robot stand-in run in processes of their own, so they do not disturb the test."""

    def __init__(self, transport: str = "udp", cycle: float = 0.004, realtime: bool = True):
        self.transport, self.cycle, self.realtime = transport, cycle, realtime
        self.floor: Floor | None = None
        self._children: list[subprocess.Popen] = []

    def _start(self, *args: str) -> subprocess.Popen:
        child = subprocess.Popen(
            [sys.executable, "-m", "tests.realtime", *args],
            cwd=REPO,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        self._children.append(child)
        return child

    def __enter__(self) -> FloorBeside:
        try:
            echo = self._start("echo", self.transport, "rt" if self.realtime else "plain")
            port = echo.stdout.readline().strip()
            robot = self._start("robot", self.transport, port, str(self.cycle))
            robot.stdout.readline()  # it runs
        except BaseException:
            self._end()
            raise
        return self

    def __exit__(self, *exc) -> None:
        try:
            echo, robot = self._children
            figures = {}
            for child in (robot, echo):  # the robot first: the echo then has all replies
                child.stdin.close()
                figures.update(json.loads(child.stdout.readline()))
        finally:
            self._end()
        self.floor = Floor(
            figures["telegrams_sent"],
            figures["late_replies"],
            figures["late_episodes"],
            figures["own_missed_cycles"],
            np.asarray(figures["latency"], dtype=float),
        )

    def _end(self) -> None:
        for child in self._children:
            if child.poll() is None:
                child.stdin.close()
                try:
                    child.wait(10)
                except subprocess.TimeoutExpired:
                    child.kill()
            child.wait(5)
            child.stdout.close()


class WakeFloor:
    """How late a thread of this process wakes from a short sleep while a block runs
    (``with WakeFloor() as wake:``, then ``wake.worst``): what a reader thread's time stamps
    may be off by on this machine, at this moment."""

    def __init__(self, period: float = 0.001):
        self.period, self.lateness = period, [0.0]
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, name="wake-floor", daemon=True)

    def _run(self) -> None:
        while not self._done.is_set():
            before = time.monotonic()
            time.sleep(self.period)
            self.lateness.append(max(0.0, time.monotonic() - before - self.period))

    def __enter__(self) -> WakeFloor:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._done.set()
        self._thread.join(5)

    @property
    def worst(self) -> float:
        return max(self.lateness)


# the echo peer -----------------------------------------------------------------------------
def _answer(data: bytes) -> bytes | None:
    match = IPOC.search(data)
    return REPLY % match.group(1) if match else None


def _serve(transport: str, done: threading.Event) -> list[float]:
    kind = socket.SOCK_DGRAM if transport == "udp" else socket.SOCK_STREAM
    sock = socket.socket(socket.AF_INET, kind)
    sock.bind(("127.0.0.1", 0))
    latencies: list[float] = []
    if transport == "tcp":
        sock.listen(1)
    print(sock.getsockname()[1], flush=True)
    conn, buffer = None, b""
    while not done.is_set():
        readable, _, _ = select.select([sock if conn is None else conn], [], [], 0.05)
        if not readable:
            continue
        if transport == "udp":
            data, peer = sock.recvfrom(65536)
            received = time.monotonic()
            reply = _answer(data)
            if reply:
                sock.sendto(reply, peer)
                latencies.append(time.monotonic() - received)
        elif conn is None:
            conn, _ = sock.accept()
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        else:
            data = conn.recv(65536)
            received = time.monotonic()
            if not data:
                conn.close()
                conn, buffer = None, b""
                continue
            buffer += data
            while (end := buffer.find(b"</Rob>")) >= 0:
                reply, buffer = _answer(buffer[: end + 6]), buffer[end + 6 :]
                if reply:
                    conn.sendall(reply)
                    latencies.append(time.monotonic() - received)
    return latencies


def _robot(transport: str, port: str, cycle: str) -> dict:
    from simulators.physics.robot import RobotConfig, SimulatedRobot
    from simulators.rsi_robot import RobotLinkConfig, SimulatedRsiRobot

    config = RobotLinkConfig(port=int(port), transport=transport, cycle=float(cycle))
    with SimulatedRsiRobot(config, SimulatedRobot(RobotConfig(cycle=float(cycle)))) as robot:
        print("running", flush=True)
        sys.stdin.read()
    return {
        "telegrams_sent": robot.telegrams_sent,
        "late_replies": robot.late_replies,
        "late_episodes": robot.late_episodes,
        "own_missed_cycles": robot.own_missed_cycles,
    }


def _echo(transport: str, priority: str = "rt") -> dict:
    if priority == "rt":  # the link's (drivers/kuka_rsi takes SCHED_FIFO 50 where permitted)
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    done = threading.Event()
    watcher = threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True)
    watcher.start()
    return {"latency": _serve(transport, done)}


if __name__ == "__main__":
    role, *args = sys.argv[1:]
    print(json.dumps((_echo if role == "echo" else _robot)(*args)), flush=True)
