"""GigE Vision benchmark: ``python -m benchmarks.bench_gige [--seconds S]``.

Frames per second and payload throughput from our camera simulator (its own process) to the
driver over loopback: 1280×1024 Mono8, 9000-byte packets, with 0 % and 1 % packet loss
(resend on). Target: ≥ 1 Gbit/s with every frame complete, at most one core. The camera
simulator's own send rate caps the figure (it sends ``--rate`` frames/s and no more), so the
receive path's headroom is measured too: the CPU time the assembler (packet placement,
ordering, accounting, decoding) needs per frame, fed the same datagrams without the network.
Then the hole evaluation time per frame (target under 2 ms). Figures are printed, not
asserted.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import multiprocessing
import struct
import time

import numpy as np

from drivers.gige.camera import GigECamera
from vsd.evaluation.image import hole_centre

WIDTH, HEIGHT, PACKET = 1280, 1024, 9000


def _image() -> np.ndarray:
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH]
    return np.where((u - 640.3) ** 2 + (v - 511.7) ** 2 < 90**2, 20, 200).astype(np.uint8)


def _camera(conn, rate: float, loss: float, seconds: float) -> None:
    from simulators.gige_camera import Faults, GigECameraSimulator

    image = _image()

    async def main():
        sim = await GigECameraSimulator(
            lambda t: image, width=WIDTH, height=HEIGHT, rate=rate, faults=Faults(loss=loss, seed=1)
        ).start()
        conn.send(sim.address[1])
        await asyncio.sleep(seconds)
        conn.send((sim.frames_sent, sim.packets_resent))
        await sim.close()

    asyncio.run(main())


async def _receive(port: int, seconds: float):
    camera = GigECamera(
        "cam", "127.0.0.1", port=port, rate=100, packet_size=PACKET, frame_timeout=0.5
    )
    frames = []
    camera.subscribe(lambda s: frames.append(s.value.nbytes))
    task = asyncio.create_task(camera.run())
    await asyncio.sleep(1.0)  # connection, XML, control
    start_frames, cpu, wall = len(frames), time.process_time(), time.perf_counter()
    await asyncio.sleep(seconds)
    received = len(frames) - start_frames
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
    return camera, received, sum(frames[start_frames:]), cpu, wall


def _assembler_cost(frames: int = 200) -> float:
    """CPU seconds per frame of ``FrameAssembler`` alone on 1280×1024 Mono8 frames."""
    from drivers.gige import gvsp

    packets = gvsp.frame_packets(1, _image(), 0, PACKET)
    stream = [  # the same frame under successive block ids
        p[:2] + struct.pack(">H", k % gvsp.RING + 1) + p[4:] for k in range(frames) for p in packets
    ]
    assembler = gvsp.FrameAssembler(
        PACKET, expect=gvsp.Expect(gvsp.MONO8, WIDTH, HEIGHT), max_payload=WIDTH * HEIGHT
    )
    start = time.process_time()
    for datagram in stream:
        assembler.feed(datagram, 0.0)
    cost = time.process_time() - start
    assert assembler.frames == frames and assembler.lost == 0
    return cost / frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--rate", type=float, default=120.0, help="frames/s the camera sends")
    args = parser.parse_args()
    ctx = multiprocessing.get_context("spawn")
    print(
        f"GigE Vision: {WIDTH}×{HEIGHT} Mono8, {PACKET}-byte packets, camera at "
        f"{args.rate:.0f} fps, {args.seconds:.0f} s"
    )
    for loss in (0.0, 0.01):
        receive, send = ctx.Pipe()
        camera_process = ctx.Process(
            target=_camera, args=(send, args.rate, loss, args.seconds + 3.0)
        )
        camera_process.start()
        port = receive.recv()
        camera, frames, payload, cpu, wall = asyncio.run(_receive(port, args.seconds))
        sent, _ = receive.recv()
        camera_process.join()
        print(
            f"  loss {loss:4.0%}: {frames / wall:6.1f} frames/s complete, "
            f"{payload * 8 / wall / 1e9:5.2f} Gbit/s payload (camera sent {sent} in all), "
            f"lost {camera.stream.lost} (incomplete {camera.incomplete}), "
            f"resend requests {camera.resend_requests}, CPU {cpu / wall:4.0%} of a core"
        )
    per_frame = _assembler_cost()
    print(
        f"  assembler alone: {per_frame * 1e3:.2f} ms CPU per frame, i.e. "
        f"{1 / per_frame:.0f} frames/s = {WIDTH * HEIGHT * 8 / per_frame / 1e9:.1f} Gbit/s "
        "per core before the socket reads"
    )
    image = _image()
    start = time.perf_counter()
    for _ in range(50):
        hole_centre(image, "x")
    print(
        f"  hole centre per {WIDTH}×{HEIGHT} frame: "
        f"{(time.perf_counter() - start) / 50 * 1e3:.2f} ms (target < 2 ms)"
    )


if __name__ == "__main__":
    main()
