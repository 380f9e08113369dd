"""Software trigger: a frame exposed on request (TriggerSoftware), from our simulator and
from Aravis' fake camera; between requests the driver triggers at its configured rate."""

from __future__ import annotations

import asyncio
import contextlib

import numpy as np
import pytest

from drivers.gige.camera import GigECamera
from drivers.sensor import DriverError
from simulators.gige_camera import REG, GigECameraSimulator
from tests.aravis_peer import fake_camera, needs_fake


async def _triggered(
    camera: GigECamera, count: int, probe=lambda: None, lossy: bool = False
) -> tuple[list, int]:
    """``count`` triggered samples, each with what ``probe`` says right after it came, and
    how many triggers gave no frame (only ``lossy``: a camera that cannot resend loses a
    frame whose packet the kernel dropped on a busy machine; up to ``count`` of them)."""
    task = asyncio.create_task(camera.run())
    try:
        loop = asyncio.get_running_loop()
        end = loop.time() + 30.0  # a deadline for a busy machine
        while camera.counters.samples == 0 and loop.time() < end:
            await asyncio.sleep(0.02)
        out, failed = [], 0
        while len(out) < count:
            try:
                out.append((await camera.trigger(), probe()))
            except DriverError:
                if not lossy or failed >= count:
                    raise
                failed += 1
        return out, failed
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def test_a_triggered_frame_is_exposed_after_the_request():
    async def scenario():
        sim = GigECameraSimulator(width=32, height=16, rate=200)
        # every frame shows how many triggers the camera had when it exposed it
        sim.source = lambda t: np.full((16, 32), sim.triggers % 256, np.uint8)
        await sim.start()
        camera = GigECamera("cam", "127.0.0.1", port=sim.address[1], rate=4, trigger="software")
        try:
            samples, _ = await _triggered(camera, 3, lambda: sim.triggers)
            results = [(int(sample.value[0, 0]), triggers) for sample, triggers in samples]
            return results, sim.registers[REG["TriggerMode"]], sim.frames_sent, sim.triggers
        finally:
            await sim.close()

    results, mode, sent, triggers = asyncio.run(scenario())
    assert mode == 1 and sent == triggers  # a frame per trigger, no free run at 200 fps
    for exposed_at, triggers_when_returned in results:
        assert exposed_at == triggers_when_returned  # the frame of this very trigger


def test_trigger_needs_software_mode():
    camera = GigECamera("cam", "127.0.0.1")
    with pytest.raises(DriverError, match="trigger: software"):
        asyncio.run(camera.trigger())
    with pytest.raises(ValueError, match="trigger 'hardware'"):
        GigECamera("cam", "127.0.0.1", trigger="hardware")


@needs_fake
def test_software_trigger_on_aravis_fake_camera():
    async def scenario():
        camera = GigECamera("fake", "127.0.0.1", rate=2, trigger="software")
        return camera, *await _triggered(camera, 3, lossy=True)

    with fake_camera("TRIGGER"):
        camera, samples, failed = asyncio.run(scenario())
    ids = [s.counter for s, _ in samples]
    assert ids == sorted(ids) and len(set(ids)) == 3
    # a trigger without its frame is a frame lost, and counted (the driver's own triggers
    # between measurements may lose some too)
    assert camera.counters.lost >= failed
