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
import re
import resource
import shutil
import statistics
import struct
import subprocess
import time

import numpy as np

from benchmarks.table import Row, render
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


# against Aravis' own receiver ------------------------------------------------------------
FAKE, CAMERA_TEST = "arv-fake-gv-camera-0.8", "arv-camera-test-0.8"
ARAVIS_PACKET = 8192  # what Aravis' receiver streams at from its fake camera over loopback


def _fake_camera(serial: str) -> subprocess.Popen:
    """Aravis' fake camera on loopback, once it answers DISCOVERY with its serial."""
    from drivers.gige.camera import discover

    process = subprocess.Popen(
        [FAKE, "-i", "127.0.0.1", "-s", serial],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"{FAKE} exited with {process.returncode}")
        if any(c.serial == serial for c in asyncio.run(discover("127.0.0.1", timeout=0.2))):
            return process
    process.terminate()
    raise TimeoutError(f"{FAKE} did not answer DISCOVERY")


def _aravis(serial: str, rate: float, seconds: float) -> tuple[float, float]:
    """(CPU seconds per second, complete frames per second) of Aravis' receiver."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = time.monotonic()
    out = subprocess.run(
        [CAMERA_TEST, "-n", f"Aravis-Fake-{serial}", "-f", f"{rate:g}", "-w", str(WIDTH)]
        + ["-h", str(HEIGHT), "--no-packet-socket", "-a", "-i", str(ARAVIS_PACKET)]
        + [f"--duration={seconds:g}"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    wall = time.monotonic() - wall
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    frames = int(re.search(r"n_completed_buffers\s*=\s*(\d+)", out).group(1))
    return cpu / wall, frames / seconds


async def _ours_from_fake(rate: float, seconds: float) -> tuple[float, float]:
    """(CPU seconds per second of this process, complete frames per second) of our driver
    streaming from the fake camera set to ``rate``."""
    camera = GigECamera(
        "cam",
        "127.0.0.1",
        rate=rate,
        packet_size=ARAVIS_PACKET,
        frame_timeout=0.5,
        width=WIDTH,
        height=HEIGHT,
        pixel_format="Mono8",
    )
    frames: list = []
    camera.subscribe(frames.append)
    task = asyncio.create_task(camera.run())
    for _ in range(100):  # connected and streaming (a busy machine takes its time)
        await asyncio.sleep(0.1)
        if frames:
            break
    await camera.set_feature("AcquisitionFrameRate", rate)
    await asyncio.sleep(1.0)
    start, cpu, wall = len(frames), time.process_time(), time.monotonic()
    await asyncio.sleep(seconds)
    cpu, wall, count = time.process_time() - cpu, time.monotonic() - wall, len(frames) - start
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
    return cpu / wall, count / wall


def aravis_rows(rate: float = 25.0, seconds: float = 6.0, rounds: int = 3) -> list[Row]:
    """Our receive CPU against Aravis' (arv-camera-test) from Aravis' fake camera at the same
    rate, interleaved; then ours alone at 2× and 4× that rate (the fake camera's own frame
    rate caps what it sends: the frames per second reached are printed)."""
    if shutil.which(FAKE) is None or shutil.which(CAMERA_TEST) is None:
        print(f"  {FAKE} / {CAMERA_TEST} not installed (apt-get install aravis-tools)")
        return []
    ours, theirs, headroom = [], [], {}
    camera = _fake_camera("VSDBENCH")
    try:
        for _ in range(rounds):
            cpu, fps = _aravis("VSDBENCH", rate, seconds)
            theirs.append(cpu)
            print(f"  Aravis at {rate:g} fps: {fps:.1f} frames/s, CPU {cpu:.1%} of a core")
            cpu, fps = asyncio.run(_ours_from_fake(rate, seconds))
            ours.append(cpu)
            print(f"  ours   at {rate:g} fps: {fps:.1f} frames/s, CPU {cpu:.1%} of a core")
        for factor in (2, 4):
            cpu, fps = asyncio.run(_ours_from_fake(rate * factor, seconds))
            headroom[factor] = (cpu, fps)
            print(f"  ours   at {rate * factor:g} fps asked: {fps:.1f} frames/s, CPU {cpu:.1%}")
    finally:
        camera.terminate()
        camera.wait(10)
    rows = [
        Row(
            f"GigE receive CPU, {WIDTH}×{HEIGHT} Mono8 at {rate:g} fps from Aravis' fake camera "
            "(baseline arv-camera-test)",
            "≤ 2×",
            min(ours) * 100,
            min(theirs) * 100,
            "% of a core",
            statistics.median(ours) * 100,
            statistics.median(theirs) * 100,
        )
    ]
    for factor, (cpu, fps) in headroom.items():
        rows.append(
            Row(
                f"GigE receive CPU, ours at {factor}× ({fps:.0f} frames/s reached)",
                "headroom",
                cpu * 100,
                None,
                "% of a core",
            )
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--rate", type=float, default=120.0, help="frames/s the camera sends")
    parser.add_argument(
        "--aravis-rate", type=float, default=25.0, help="frames/s of Aravis' fake camera"
    )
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
    print("against Aravis' own receiver (arv-camera-test-0.8), from Aravis' fake camera:")
    print(render(aravis_rows(args.aravis_rate)))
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
