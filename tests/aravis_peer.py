"""Aravis' fake GigE Vision camera (``arv-fake-gv-camera-0.8``, CI installs aravis-tools) as
an independent peer: started, then waited for until it answers DISCOVERY with its own
serial (a fixed sleep is too short on a busy machine, and another camera on the port must
not be taken for it), stopped. And a driver streamed until it has what a test needs, not
for a fixed time."""

from __future__ import annotations

import asyncio
import contextlib
import shutil
import subprocess
import time
from collections.abc import Callable, Iterator

import pytest

from drivers.gige.camera import GigECamera, discover
from drivers.sensor import Sample

FAKE = shutil.which("arv-fake-gv-camera-0.8")
needs_fake = pytest.mark.skipif(
    FAKE is None, reason="Aravis' fake camera is not installed (apt-get install aravis-tools)"
)
READY_WITHIN = 30.0  # s: a deadline for a busy machine, not an expected duration
STREAM_WITHIN = 60.0


@contextlib.contextmanager
def fake_camera(serial: str, *args: str, interface: str = "127.0.0.1") -> Iterator[None]:
    process = subprocess.Popen(
        [FAKE, "-i", interface, "-s", serial, *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        _wait_until_it_answers(process, serial, interface)
        yield
    finally:
        process.terminate()
        process.wait(5)


def _wait_until_it_answers(process: subprocess.Popen, serial: str, interface: str) -> None:
    deadline = time.monotonic() + READY_WITHIN
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"arv-fake-gv-camera-0.8 exited with {process.returncode}")
        found = asyncio.run(discover(interface, timeout=0.2))
        if any(camera.serial == serial for camera in found):
            return
    raise TimeoutError(f"the fake camera {serial} did not answer DISCOVERY in {READY_WITHIN} s")


async def stream_until(
    camera: GigECamera, enough: Callable[[list[Sample]], bool], within: float = STREAM_WITHIN
) -> list[Sample]:
    """Run the driver until ``enough(frames)`` (or ``within`` seconds, or the driver task
    ends), then stop it: the frames it published."""
    frames: list[Sample] = []
    camera.subscribe(frames.append)
    task = asyncio.create_task(camera.run())
    loop = asyncio.get_running_loop()
    deadline = loop.time() + within
    while not enough(frames) and loop.time() < deadline and not task.done():
        await asyncio.sleep(0.02)
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
    return frames
