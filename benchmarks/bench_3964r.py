"""3964R benchmark: ``python -m benchmarks.bench_3964r [--blocks N] [--baud B]``.

1. Through the daemon's own path: ``Link3964`` (asyncio, pyserial, its reader thread and
   writer) on one end of a pty, a partner 3964R engine (high priority, as a KUKA controller)
   in a process of its own on the other. Each block of 40 bytes is sent with
   ``Link3964.send`` and timed until the partner's acknowledgement completed it. A pty has
   no baud rate, so that time is what our software adds to a block; it is compared with the
   block's own wire time at the configured line (``--baud``, ``--parity``, default 9600 8E1
   as the shipped KRL settings): STX, the partner's DLE, the payload with its DLEs doubled,
   DLE ETX BCC and the closing DLE — 46 characters for these 40 bytes. Also the CPU time of
   this process per block (Link3964, pyserial, asyncio; the partner's is not counted).
2. The engine alone (sans-IO, bytes handed over in memory): CPU time per block for both
   sides together, against the same wire time.
Three runs each; printed min and median. Target: well below the wire time, so that the
line, not vsd, sets the pace. Figures are printed, not asserted.
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing
import os
import select
import statistics
import time
import tty

import numpy as np

from drivers.serial3964.engine import DLE, Engine3964, Received, Settings
from drivers.serial3964.link import Link3964, PortSettings

PAYLOAD = b"CORR 1234.5678 -350.0000 900.1234 0.10 2"  # 40 bytes, no DLE in it


def wire_characters(payload: bytes) -> int:
    """Characters on the line for one block: STX, DLE, data (DLE doubled), DLE ETX BCC, DLE."""
    return 1 + 1 + len(payload) + payload.count(DLE) + 3 + 1


def character_time(baud: int, parity: str, stopbits: int = 1, bytesize: int = 8) -> float:
    """Seconds per character: start bit, data bits, parity bit (unless N), stop bits."""
    return (1 + bytesize + (parity != "N") + stopbits) / baud


def _partner(master: int, stop) -> None:
    """The robot's end: a high-priority engine that takes every block it receives."""
    engine = Engine3964(Settings(priority="high"))
    while not stop.is_set():
        deadline = engine.next_deadline()
        wait = 0.05 if deadline is None else max(0.0, min(0.05, deadline - time.monotonic()))
        readable, _, _ = select.select([master], [], [], wait)
        now = time.monotonic()
        events = engine.receive(os.read(master, 4096), now) if readable else []
        events += engine.poll(now)
        if any(isinstance(e, Received) for e in events):
            engine.taken(engine.pending)
        out = engine.data_to_send()
        if out:
            os.write(master, out)
    os.close(master)


async def _send_blocks(path: str, blocks: int, baud: int, parity: str):
    link = Link3964(PortSettings(path, baudrate=baud, parity=parity), Settings(priority="low"))
    times = []
    async with link:
        await link.send(PAYLOAD)  # warm-up: the first block opens the way
        cpu = time.process_time()
        for _ in range(blocks):
            start = time.perf_counter()
            await link.send(PAYLOAD)
            times.append(time.perf_counter() - start)
        cpu = time.process_time() - cpu
    return np.array(times), cpu / blocks


def through_link(blocks: int, baud: int, parity: str) -> tuple[np.ndarray, float]:
    """Block times (s) and CPU s per block of this process, through Link3964 over a pty."""
    master, slave = os.openpty()
    tty.setraw(master)
    path = os.ttyname(slave)
    ctx = multiprocessing.get_context("fork")  # the partner inherits the master end
    stop = ctx.Event()
    partner = ctx.Process(target=_partner, args=(master, stop), daemon=True)
    partner.start()
    os.close(master)
    try:
        return asyncio.run(_send_blocks(path, blocks, baud, parity))
    finally:
        stop.set()
        partner.join(5)
        os.close(slave)


def in_memory(blocks: int) -> float:
    """CPU s per block, both engines, bytes handed over in memory."""
    a, b = Engine3964(Settings(priority="low")), Engine3964(Settings(priority="high"))
    start = time.process_time()
    for k in range(blocks):
        now = k * 0.01
        a.send(PAYLOAD, now)
        b.receive(a.data_to_send(), now)  # STX
        a.receive(b.data_to_send(), now)  # DLE
        b.receive(a.data_to_send(), now)  # the block
        b.taken()
        a.receive(b.data_to_send(), now)  # DLE
    return (time.process_time() - start) / blocks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--blocks", type=int, default=2000)
    parser.add_argument("--baud", type=int, default=9600)
    parser.add_argument("--parity", default="E", choices="NEO")
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    characters = wire_characters(PAYLOAD)
    wire = characters * character_time(args.baud, args.parity)
    line = f"{args.baud} 8{args.parity}1"
    medians, p99s, cpus, engines = [], [], [], []
    for _ in range(args.runs):
        times, cpu = through_link(args.blocks, args.baud, args.parity)
        medians.append(float(np.median(times)))
        p99s.append(float(np.percentile(times, 99)))
        cpus.append(cpu)
        engines.append(in_memory(args.blocks))
    print(
        f"3964R: {args.runs} runs of {args.blocks} blocks of {len(PAYLOAD)} bytes; a block is "
        f"{characters} characters on the wire, {wire * 1e3:.2f} ms at {line}"
    )
    print(f"{'what':44} {'min ms':>8} {'median ms':>9}  median/wire")
    rows = (
        ("Link3964 over a pty: block time p50", medians),
        ("Link3964 over a pty: block time p99", p99s),
        ("Link3964 over a pty: CPU per block", cpus),
        ("engines alone, in memory: CPU per block", engines),
    )
    for what, values in rows:
        median = statistics.median(values)
        print(f"{what:44} {min(values) * 1e3:8.3f} {median * 1e3:9.3f}  {median / wire:.3f}")
    print(
        "  (a pty moves bytes at once: the block time is vsd's own share; on the line it "
        "comes on top of the wire time)"
    )


if __name__ == "__main__":
    main()
