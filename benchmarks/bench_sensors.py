"""Sensor benchmark: ``python -m benchmarks.bench_sensors [--seconds S]``.

Four optoNCDT sensors at 1.5 kHz (ptys) and one Gocator at 1,000 profiles/s × 1,280 points
(loopback TCP), the simulators in a process of their own, all five drivers in this one,
every profile evaluated for its edge and its base-line angle. Printed: samples lost
(target zero: what the simulators sent and the drivers did not deliver; the simulators
stop sending first and the drivers drain before they stop, so nothing in flight counts),
this process' CPU time per second of data, and the evaluation latency per profile (target
under 0.3 ms). Figures are printed, not asserted.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import multiprocessing
import time

import numpy as np

from drivers.gocator.driver import GocatorDriver
from drivers.optoncdt.driver import OptoNcdtDriver
from vsd.evaluation.profile import base_line_angle, edge_position

LASERS, PROFILE_RATE, POINTS = 4, 1000.0, 1280


def _edge(t: float):
    x = np.linspace(-32, 32, 1400)
    return x, np.where(x < 2.0 * math.sin(2 * math.pi * t), 85.0, 65.0) + 0.01 * x


def _simulators(conn) -> None:
    from simulators.gocator import GocatorSimulator
    from simulators.optoncdt import OptoNcdtSimulator

    async def main():
        lasers = [OptoNcdtSimulator(lambda t, k=k: 65.0 + k + math.sin(t)) for k in range(LASERS)]
        for laser in lasers:
            laser.__enter__()
        gocator = await GocatorSimulator(_edge, rate=PROFILE_RATE, width=POINTS).start()
        conn.send(([s.port for s in lasers], gocator.control_port, gocator.data_port))
        await asyncio.get_running_loop().run_in_executor(None, conn.recv)  # "stop sending"
        for laser in lasers:
            laser.streaming = False
        gocator.running = False
        await asyncio.sleep(0.05)  # a batch being written when told
        conn.send(([s.values_sent for s in lasers], gocator.sent))
        await asyncio.get_running_loop().run_in_executor(None, conn.recv)  # "done"
        await gocator.close()
        for laser in lasers:
            laser.__exit__(None, None, None)

    asyncio.run(main())


async def _drivers(ports, control, data, seconds: float, conn):
    lasers = [
        OptoNcdtDriver(f"d{k}", port, rate=1500, start_of_range=40.0)
        for k, port in enumerate(ports)
    ]
    gocator = GocatorDriver(
        "g", "127.0.0.1", control_port=control, data_port=data, rate=PROFILE_RATE
    )
    latencies: list[float] = []

    def evaluate(sample):
        start = time.perf_counter()
        x, z = sample.value
        edge_position(x, z)
        base_line_angle(x, z)
        latencies.append(time.perf_counter() - start)

    gocator.subscribe(evaluate)
    tasks = [asyncio.create_task(d.run()) for d in (*lasers, gocator)]
    await asyncio.sleep(seconds)
    loop = asyncio.get_running_loop()
    conn.send("stop")
    sent = await loop.run_in_executor(None, conn.recv)
    await asyncio.sleep(0.5)  # what is in flight arrives
    for task in tasks:
        task.cancel()
    for task in tasks:
        with contextlib.suppress(asyncio.CancelledError):
            await task
    conn.send("done")
    return lasers, gocator, np.array(latencies), sent


def main() -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    ctx = multiprocessing.get_context("spawn")
    here, there = ctx.Pipe()
    simulators = ctx.Process(target=_simulators, args=(there,))
    simulators.start()
    ports, control, data = here.recv()
    cpu, wall = time.process_time(), time.perf_counter()
    lasers, gocator, latencies, (sent, frames) = asyncio.run(
        _drivers(ports, control, data, args.seconds, here)
    )
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    simulators.join()
    print(
        f"sensors: {LASERS} optoNCDT at 1.5 kHz + Gocator at {PROFILE_RATE:.0f} profiles/s × "
        f"{POINTS} points, {args.seconds:.0f} s, drivers in one process"
    )
    for laser, count in zip(lasers, sent, strict=True):
        c = laser.counters
        print(
            f"  {laser.name}: {c.samples} samples ({c.samples / args.seconds:.0f}/s), "
            f"lost {count - c.samples} of {count} sent (target 0), framing errors "
            f"{c.framing_errors}, reconnects {c.reconnects}"
        )
    g = gocator.counters
    print(
        f"  gocator: {g.samples} profiles ({g.samples / args.seconds:.0f}/s), lost "
        f"{frames - g.samples} of {frames} sent (frame-index gaps {g.lost}), reconnects "
        f"{g.reconnects}"
    )
    print(f"  CPU of this process: {cpu / wall * 1e3:.0f} ms per second of data")
    p50, p99 = np.percentile(latencies, [50, 99]) * 1e3
    print(
        f"  edge + angle per profile: mean {latencies.mean() * 1e3:.3f} ms, p50 {p50:.3f}, "
        f"p99 {p99:.3f} ms (target < 0.3 ms)"
    )


if __name__ == "__main__":
    main()
