"""Our GigE Vision driver against an independent camera: Aravis' ``arv-fake-gv-camera-0.8``
(CI installs it; skipped cleanly without it). Frames must equal the fake camera's own test
pattern in Mono8 and Mono16 at two sizes, and with the camera dropping 3 packets in 1000
every frame that does not arrive complete must be counted."""

from __future__ import annotations

import asyncio
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drivers.gige.camera import GigECamera
from tests.aravis_peer import fake_camera, needs_fake, stream_until
from vsd.commissioning.sensor_test import _why_lost
from vsd.daemon.status import SensorStatus
from vsd.ops.metrics import sensor_families

REPO = Path(__file__).resolve().parent.parent


def _stream(enough: int, **kw) -> tuple[GigECamera, list]:
    """The driver against the fake camera until ``enough`` frames came."""

    async def run():
        camera = GigECamera("fake", "127.0.0.1", rate=25, backoff=(0.1, 0.5), **kw)
        return camera, await stream_until(camera, lambda frames: len(frames) >= enough)

    return asyncio.run(run())


def _pattern(block_id: int, height: int, width: int, pixel_format: str) -> np.ndarray:
    """The fake camera's diagonal ramp (gain 0, exposure 10 ms: scale 1): modulo 255 at
    8 bits, in steps of 256 modulo 65535 at 16 bits."""
    v, u = np.mgrid[0:height, 0:width]
    if pixel_format == "Mono16":
        return (256 * (u + v + block_id)) % 65535
    return (u + v + block_id) % 255


@needs_fake
@pytest.mark.parametrize("pixel_format", ["Mono8", "Mono16"])
@pytest.mark.parametrize("size", [(512, 512), (320, 200)])
def test_frames_from_aravis_fake_camera_equal_its_pattern(pixel_format, size):
    width, height = size
    with fake_camera("VSDARV"):
        camera, frames = _stream(5, pixel_format=pixel_format, width=width, height=height)
    assert len(frames) >= 5, camera.counters.last_error
    assert camera.expect.width == width and camera.expect.height == height
    for frame in frames:
        assert frame.value.shape == (height, width)
        expected = _pattern(frame.counter, height, width, pixel_format)
        assert np.array_equal(frame.value, expected), f"frame {frame.counter}"
    mean = float(np.mean(frames[-1].value))
    assert mean > (30000 if pixel_format == "Mono16" else 100)  # not byte-swapped
    # (a frame the kernel dropped packets of on a busy machine is lost, and counted)
    assert camera.counters.lost == camera.stream.lost
    # its XML has no timestamp latch: nothing is latched, its frames stamped by arrival
    assert camera.latch is None and "no timestamp latch" in camera.latch_note
    assert camera.clock.observed == 0


@needs_fake
def test_every_frame_the_fake_camera_drops_packets_of_is_counted_lost():
    with fake_camera("VSDARV", "-r", "3"):  # 3 stream packets in 1000 never sent (nor resent)
        camera, frames = _stream(20, packet_size=1500)
    ids = [f.counter for f in frames]
    assert len(ids) >= 20, camera.counters.last_error
    span = ids[-1] - ids[0] + 1  # the fake camera starts far from the 65535 wrap
    missing = span - len(ids)
    assert missing > 0  # 512×512 in 1500-byte packets: over 40 % of frames lose a packet
    # every block id the camera's counter went through is accounted for exactly once:
    # complete, lost, or cut off when the driver stopped (on its way, or waiting for an
    # older block's timeout); so each frame missing between the delivered ones is counted
    counts = camera.stream_counts()
    assert counts["frames"] + counts["lost"] + counts["cut"] == counts["blocks"]
    assert counts["frames"] == len(ids) and missing <= camera.counters.lost + counts["cut"]
    assert counts["lost"] == camera.counters.lost
    assert counts["incomplete"] + counts["leaderless"] + counts["skipped"] == counts["lost"]
    assert counts["incomplete"] > 0 and counts["resend_requests"] == 0  # it cannot resend
    # what vsd sensor-test and the metrics show
    assert f"{counts['incomplete']} incomplete" in _why_lost(camera)
    families = {f.name: f for f in sensor_families([SensorStatus.of(camera)])}
    (lost,) = [s.value for s in families["vsd_sensor_lost"].samples]
    stream = {s.labels["kind"]: s.value for s in families["vsd_sensor_stream"].samples}
    assert lost == counts["lost"] and stream["incomplete"] == counts["incomplete"]


def _unshare() -> list[str] | None:
    """The command that runs a process in a network namespace with only loopback: as root
    (CI) ``unshare -n``; elsewhere inside a user namespace of its own, where the kernel
    allows one; None where neither works (a container without CAP_SYS_ADMIN, say)."""
    unshare = shutil.which("unshare")
    for flags in (["-n"], ["-r", "-n"]):
        if (
            unshare
            and subprocess.run([unshare, *flags, "true"], capture_output=True).returncode == 0
        ):
            return [unshare, *flags]
    return None


ARV_TOOL, CAMERA_TEST = shutil.which("arv-tool-0.8"), shutil.which("arv-camera-test-0.8")


@pytest.mark.skipif(
    ARV_TOOL is None or CAMERA_TEST is None,
    reason="Aravis' tools are not installed (apt-get install aravis-tools aravis-tools-cli)",
)
def test_aravis_discovers_reads_and_streams_from_our_simulator_in_a_loopback_namespace():
    unshare = _unshare()
    if unshare is None:
        pytest.skip("needs unshare -n (root, as in CI) for a namespace with only loopback")
    result = subprocess.run(
        [*unshare, sys.executable, "-m", "tests.gige_netns"],
        capture_output=True,
        text=True,
        timeout=90,
        cwd=REPO,
    )
    assert result.returncode == 0, result.stderr
    seen = json.loads(result.stdout)
    assert seen["broadcast_bound"]
    # plain broadcast discovery, ours and Aravis' (arv-tool without -a lists what answers
    # DISCOVERY on 255.255.255.255:3956)
    assert seen["ours"] == [["127.0.0.1", "VSD-NETNS", "vsd simulated camera"]]
    assert "VSD-NETNS (127.0.0.1)" in seen["arv_list"]
    control = seen["arv_control"]
    assert "Width = 160" in control and "PayloadSize = 38400" in control  # 160×240 Mono8
    assert "PixelFormat = Mono8" in control and "GevSCPSPacketSize = " in control
    # Aravis executes our timestamp latch and reads the value by both names: one value
    # (the bootstrap's two words by a formula, SFNC's one 8-byte register), latched once
    latch = seen["arv_latch"]
    assert "GevTimestampControlLatch executed" in latch and seen["latches"] == 1, latch
    values = re.findall(r"(?:GevTimestampValue|TimestampLatchValue) = (\d+)", latch)
    assert len(values) == 2 and values[0] == values[1] and int(values[0]) > 0, latch
    test = seen["camera_test"]
    completed = int(re.search(r"n_completed_buffers\s*=\s*(\d+)", test)[1])
    assert completed >= 10, test
    for counter in ("n_failures", "n_missing_frames", "n_size_mismatch_errors"):
        assert re.search(rf"{counter}\s*=\s*0\b", test), test
