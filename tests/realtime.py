"""Floors for the few tests that must measure the wall clock (marked ``realtime``).

A busy machine makes every process late now and then; a fixed bar (``late <= 2``, ``p99 <
4 ms``) then fails a link that is as good as the machine allows. So these tests measure,
beside themselves and under the same conditions, what a minimal RSI peer achieves — a
process that echoes each telegram's IPOC with zero corrections and does nothing else, at
the link's scheduling priority — and judge the link against that floor.

Run as a module it is that echo peer: ``python -m tests.realtime udp|tcp`` prints its port,
answers until its stdin closes, then prints its figures as JSON.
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
    own_missed_cycles: int  # the stand-in's own misses meanwhile (it woke late, stalled)
    latency: np.ndarray  # the echo's receive-to-send times (s)

    def late_bar(self, cycles: int) -> float:
        """Late replies a link as good as the echo may have in ``cycles`` telegrams: the
        echo's rate, with room for chance (three times it, plus one per sample of ours)."""
        return 3 * (self.late_replies + 1) * max(cycles, 1) / max(self.cycles, 1)

    def latency_bar(self, quantile: float, cycle: float) -> float:
        """A reply latency inside the cycle, on top of what the machine costs the echo."""
        return cycle + float(np.quantile(self.latency, quantile)) if len(self.latency) else cycle


def measure_floor(transport: str = "udp", cycle: float = 0.004, seconds: float = 0.6) -> Floor:
    """Our robot stand-in against the minimal echo for ``seconds``."""
    from simulators.physics.robot import RobotConfig, SimulatedRobot
    from simulators.rsi_robot import RobotLinkConfig, SimulatedRsiRobot

    echo = subprocess.Popen(
        [sys.executable, "-m", "tests.realtime", transport],
        cwd=REPO,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        port = int(echo.stdout.readline())
        config = RobotLinkConfig(port=port, transport=transport, cycle=cycle)
        robot = SimulatedRsiRobot(config, SimulatedRobot(RobotConfig(cycle=cycle)))
        with robot:
            time.sleep(seconds)
        echo.stdin.close()
        figures = json.loads(echo.stdout.readline())
    finally:
        if echo.poll() is None:
            echo.kill()
        echo.wait(5)
        echo.stdout.close()
    return Floor(
        robot.telegrams_sent,
        robot.late_replies,
        robot.own_missed_cycles,
        np.asarray(figures["latency"], dtype=float),
    )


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


def main(transport: str) -> None:
    # the link's priority (drivers/kuka_rsi takes SCHED_FIFO 50 where permitted)
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    done = threading.Event()
    watcher = threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True)
    watcher.start()
    latencies = _serve(transport, done)
    print(json.dumps({"latency": latencies}), flush=True)


if __name__ == "__main__":
    main(sys.argv[1])
