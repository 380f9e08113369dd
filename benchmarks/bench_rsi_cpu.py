"""CPU of the RSI link process per cycle: ``python -m benchmarks.bench_rsi_cpu [--cycles N]``.

The robot stand-in (``simulators.rsi_robot``, its own process, 4 ms, UDP) talks in turn to
1. a minimal competent echo: a plain UDP socket loop that finds the IPOC with a regex and
   answers a fixed zero-correction reply (the floor: what any link must spend);
2. our link process (``RsiLink``) idle: linked, zero corrections;
3. our link process controlling: the daemon sets a new target every cycle.
Measured: the CPU time of the answering process (all its threads, the kernel's per-process
CPU clock) over ``N`` replies after a warm-up, per reply and as a share of one core. Three
rounds, interleaved; printed min and median per row and each round's ratio to the echo.
Target (issue 23): our link idle ≤ 2× the echo.

Figures are printed, not asserted: this machine is shared and timing is noisy.
"""

from __future__ import annotations

import os

# as the daemon does: no BLAS thread pools in processes that never multiply matrices
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import ctypes  # noqa: E402
import math  # noqa: E402
import multiprocessing  # noqa: E402
import re  # noqa: E402
import socket  # noqa: E402
import statistics  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

from drivers.kuka_rsi.endpoint import EndpointConfig  # noqa: E402
from drivers.kuka_rsi.process import RsiLink  # noqa: E402
from drivers.kuka_rsi.server import LinkConfig, take_priority  # noqa: E402

CYCLE = 0.004
WARM_UP = 100  # replies before the measurement starts
PRIORITY = 50  # the link's default SCHED_FIFO priority; the echo gets the same
IPOC = re.compile(rb"<IPOC>(\d+)</IPOC>")
REPLY = (
    b'<Sen Type="ImFree"><RKorr X="0.0000" Y="0.0000" Z="0.0000" A="0.0000" '
    b'B="0.0000" C="0.0000" /><IPOC>'
)
_libc = ctypes.CDLL(None, use_errno=True)


def process_cpu(pid: int) -> float:
    """CPU seconds another process has used so far, all its threads (its CPU clock: ns
    resolution, where /proc's ticks are 10 ms)."""
    clock = ctypes.c_int()
    if _libc.clock_getcpuclockid(pid, ctypes.byref(clock)) != 0:
        raise OSError(ctypes.get_errno(), f"no CPU clock for process {pid}")
    return time.clock_gettime(clock.value)


def _robot(port: int, cycles: int, out) -> None:
    from simulators.physics.robot import RobotConfig, SimulatedRobot
    from simulators.rsi_robot import RobotLinkConfig, SimulatedRsiRobot

    # just below the answering process: its own lateness must not become ours
    robot = SimulatedRsiRobot(
        RobotLinkConfig(port=port, cycle=CYCLE, timeout=10**9, realtime_priority=PRIORITY - 1),
        SimulatedRobot(RobotConfig(cycle=CYCLE)),
    )
    robot.run_cycles(cycles)
    out.send((robot.cycles, robot.late_replies))


def _echo(conn, replies, stop) -> None:
    """The floor: receive, find the IPOC, send a canned reply; count it; nothing else."""
    take_priority(LinkConfig(realtime_priority=PRIORITY))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.5)  # only to notice the end of the run
    conn.send(sock.getsockname()[1])
    find = IPOC.search
    while not stop.is_set():
        try:
            data, peer = sock.recvfrom(65536)
        except TimeoutError:
            continue
        found = find(data)
        if found is not None:
            sock.sendto(REPLY + found[1] + b"</IPOC></Sen>", peer)
            replies.value += 1
    sock.close()


def _measure(pid: int, count, cycles: int, robot) -> tuple[float, float]:
    """(CPU µs per reply, share of a core) over ``cycles`` replies after the warm-up."""
    while count() < WARM_UP and robot.is_alive():
        time.sleep(0.01)
    cpu0, n0, wall0 = process_cpu(pid), count(), time.monotonic()
    while count() < n0 + cycles and robot.is_alive():
        time.sleep(0.002)
    cpu1, n1, wall1 = process_cpu(pid), count(), time.monotonic()
    if n1 <= n0:
        return math.nan, math.nan
    return (cpu1 - cpu0) / (n1 - n0) * 1e6, (cpu1 - cpu0) / (wall1 - wall0)


def _start_robot(ctx, port: int, cycles: int):
    receive, send = ctx.Pipe(duplex=False)
    robot = ctx.Process(target=_robot, args=(port, WARM_UP + cycles + 200, send))
    robot.start()
    return robot, receive


def run_echo(ctx, cycles: int) -> tuple[float, float]:
    replies, stop = ctx.RawValue("q", 0), ctx.Event()
    parent, child = ctx.Pipe()
    echo = ctx.Process(target=_echo, args=(child, replies, stop))
    echo.start()
    port = parent.recv()
    robot, done = _start_robot(ctx, port, cycles)
    try:
        return _measure(echo.pid, lambda: replies.value, cycles, robot)
    finally:
        done.recv()
        robot.join()
        stop.set()
        echo.join(5)


def run_link(ctx, cycles: int, controlling: bool) -> tuple[float, float]:
    config = LinkConfig(
        host="127.0.0.1",
        port=0,
        realtime_priority=PRIORITY,
        endpoint=EndpointConfig(cycle=CYCLE),
    )
    with RsiLink(config) as link:
        stop = threading.Event()

        def control() -> None:  # the daemon's controller: a new target every cycle
            start = time.monotonic()
            while not stop.is_set():
                phase = (time.monotonic() - start) * 2 * math.pi / 2.0
                link.set_target([2 * math.sin(phase), math.cos(phase), 0.5, 0.05, 0, 0])
                time.sleep(CYCLE)

        controller = threading.Thread(target=control, daemon=True)
        if controlling:
            controller.start()
        robot, done = _start_robot(ctx, link.port, cycles)
        try:
            return _measure(
                link._process.pid, lambda: link.state().counters["replies"], cycles, robot
            )
        finally:
            done.recv()
            robot.join()
            stop.set()
            if controlling:
                controller.join()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cycles", type=int, default=2500, help="measured replies per run")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    ctx = multiprocessing.get_context("spawn")
    rows = {"echo": [], "ours idle": [], "ours controlling": []}
    print(
        f"RSI link CPU: {args.cycles} replies per run at {CYCLE * 1e3:.0f} ms (UDP, loopback), "
        f"{args.rounds} rounds; the robot stand-in in its own process"
    )
    for round_ in range(args.rounds):
        rows["echo"].append(run_echo(ctx, args.cycles))
        rows["ours idle"].append(run_link(ctx, args.cycles, controlling=False))
        rows["ours controlling"].append(run_link(ctx, args.cycles, controlling=True))
        echo = rows["echo"][-1][0]
        print(
            f"  round {round_ + 1}: echo {echo:6.1f} µs, idle {rows['ours idle'][-1][0]:6.1f} µs "
            f"({rows['ours idle'][-1][0] / echo:.2f}×), controlling "
            f"{rows['ours controlling'][-1][0]:6.1f} µs "
            f"({rows['ours controlling'][-1][0] / echo:.2f}×)"
        )
    echo_median = statistics.median(r[0] for r in rows["echo"])
    print(
        f"{'who':17} {'CPU/cycle min µs':>16} {'median µs':>10} {'% core median':>13}  "
        "median/echo (goal ≤ 2 idle)"
    )
    for who, results in rows.items():
        per_cycle = [r[0] for r in results]
        share = statistics.median(r[1] for r in results) * 100
        median = statistics.median(per_cycle)
        print(
            f"{who:17} {min(per_cycle):16.1f} {median:10.1f} {share:13.2f}  "
            f"{median / echo_median:.2f}"
        )


if __name__ == "__main__":
    main()
