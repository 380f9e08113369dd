"""vsd sensor-test against the simulated hardware (optoNCDT on ptys, Gocator on loopback)
and the GigE camera simulator."""

from __future__ import annotations

import asyncio
import json
import struct
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

from drivers.gige.camera import RECEIVE_BUFFER
from simulators.cell_hardware import SimulatedHardware
from simulators.gige_camera import GigECameraSimulator
from simulators.simulated_cell import CONFIG, cell_config
from vsd.cli.main import main
from vsd.commissioning.sensor_test import png_bytes, run_sensor_test
from vsd.config import load_config


@pytest.fixture(scope="module")
def hardware():
    with SimulatedHardware() as hw:
        yield hw


def _run(path, *args, capsys) -> tuple[int, dict]:
    code = main(["sensor-test", str(path), *args, "--duration", "2.5", "--json"])
    return code, json.loads(capsys.readouterr().out)


def test_the_simulated_sensors_stream_as_configured_and_expectations_are_checked(
    hardware, tmp_path, capsys
):
    signals = load_config(CONFIG).signals
    overrides = {
        "signals": {
            "dz1": {"sensor": "dz1", "evaluation": "distance", "expect": [60, 70]},
            "dz2": {"sensor": "dz2", "evaluation": "distance", "expect": [10, 20]},
        }
    }
    assert {"dz1", "dz2"} <= set(signals)
    cell_config(CONFIG, hardware.ports, tmp_path, "rsi-udp", overrides=overrides)
    sent, started = hardware.call("streams"), time.monotonic()
    code, result = _run(tmp_path / "cell.yaml", capsys=capsys)
    after, took = hardware.call("streams"), time.monotonic() - started
    assert code == 1 and not result["ready"]
    # every sensor streams at its configured rate, with its evaluations — where the
    # simulated sensor kept its rate meanwhile; one that a busy machine slowed is named
    slowed = []
    for name, sensor in result["sensors"].items():
        kept = (after[name] - sent[name]) / took >= 0.95 * sensor["configured_rate_hz"]
        assert sensor["health"] == "streaming", name
        if kept:
            assert not sensor["problems"], name
            assert sensor["rate_hz"] == pytest.approx(sensor["configured_rate_hz"], rel=0.1)
        else:
            assert all(" samples/s, but the configuration says " in p for p in sensor["problems"])
            slowed += sensor["problems"]
    for name, signal in result["signals"].items():
        assert signal["valid"] > 0.95 * signal["evaluations"] > 0, name
    assert 60 < result["signals"]["dz1"]["mean"] < 70 and not result["signals"]["dz1"]["problems"]
    # dz2 sees about 65 mm but is expected within [10, 20]: the one problem, named
    problems = [p for p in result["problems"] if p not in slowed]
    assert len(problems) == 1
    assert problems[0].startswith("dz2: ") and "outside the expected [10, 20]" in problems[0]


def test_a_silent_sensor_is_named_with_its_port(hardware, tmp_path, capsys):
    cell_config(CONFIG, hardware.ports, tmp_path, "rsi-udp")
    hardware.call("silence", "dx", 30.0)
    try:
        code, result = _run(tmp_path / "cell.yaml", "dx", capsys=capsys)
    finally:
        hardware.call("silence", "dx", 0.0)
    assert code == 1 and list(result["sensors"]) == ["dx"] and list(result["signals"]) == ["dx"]
    port = hardware.ports["lasers"]["dx"]
    assert any(p.startswith(f"dx: no data from {port}") for p in result["problems"])
    assert main(["sensor-test", str(tmp_path / "cell.yaml"), "nosuch"]) == 2


def _decode_png(data: bytes) -> np.ndarray:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    chunks, at = {}, 8
    while at < len(data):
        (length,) = struct.unpack(">I", data[at : at + 4])
        kind, body = data[at + 4 : at + 8], data[at + 8 : at + 8 + length]
        assert struct.unpack(">I", data[at + 8 + length : at + 12 + length])[0] == zlib.crc32(
            kind + body
        )
        chunks[kind] = chunks.get(kind, b"") + body
        at += 12 + length
    width, height, depth = struct.unpack(">IIB", chunks[b"IHDR"][:9])
    raw = zlib.decompress(chunks[b"IDAT"])
    stride = width * depth // 8 + 1
    rows = [raw[r * stride + 1 : (r + 1) * stride] for r in range(height)]
    assert all(raw[r * stride] == 0 for r in range(height))
    dtype = np.uint8 if depth == 8 else np.dtype(">u2")
    return np.frombuffer(b"".join(rows), dtype).reshape(height, width)


def _hole_image(width=160, height=120, cx=97.0, cy=51.0, radius=9.0) -> np.ndarray:
    yy, xx = np.mgrid[0:height, 0:width]
    image = np.full((height, width), 200, np.uint8)
    image[(xx - cx) ** 2 + (yy - cy) ** 2 <= radius**2] = 20
    return image


def test_a_camera_frame_is_saved_and_its_hole_evaluated(tmp_path):
    image = _hole_image()

    async def scenario():
        sim = await GigECameraSimulator(lambda t: image, width=160, height=120, rate=20).start()
        try:
            path = tmp_path / "camera.yaml"
            path.write_text(
                "cell: {name: cam}\nrobot: {link: rsi, rsi: {robot_address: 127.0.0.1}}\n"
                f"sensors: {{cam: {{kind: gige, host: 127.0.0.1, port: {sim.address[1]}, "
                "rate: 20}}\n"
                "signals:\n"
                "  hx: {sensor: cam, evaluation: hole_x, scale: 0.1, expect: [1.0, 2.0]}\n"
                "  hy: {sensor: cam, evaluation: hole_y, scale: 0.1}\n"
                "dofs: {train: [X]}\n"
            )
            result = await run_sensor_test(load_config(path), None, 2.0, lambda _: None, tmp_path)
            # the rate the camera kept while it sent (connecting takes part of the 2 s)
            return result, sim.rate_kept()
        finally:
            await sim.close()

    result, kept = asyncio.run(scenario())
    # ready, unless a busy machine slowed the simulated camera and that is what it says
    slowed = kept < 0.95 * 20
    assert result["ready"] or (slowed and all("samples/s" in p for p in result["problems"]))
    # a stream buffer capped by net.core.rmem_max works here but not at line rate: a warning
    capped = int(Path("/proc/sys/net/core/rmem_max").read_text()) < RECEIVE_BUFFER
    assert bool(result["warnings"]) == capped
    # its frames are tied to our clock by its timestamp latch, the bound its round trips give
    stamps = result["sensors"]["cam"]["timestamps"]
    assert stamps["latch"] == "TimestampLatch" and stamps["note"] == "" and stamps["latched"] >= 3
    assert stamps["bound_s"] is not None and 0 <= stamps["bound_s"] <= 0.02 + 0.001
    assert all("net.core.rmem_max" in w for w in result["warnings"])
    assert result["sensors"]["cam"]["rate_hz"] == pytest.approx(kept if slowed else 20, rel=0.15)
    # the hole's centre from the image centre, 0.1 mm per pixel
    assert result["signals"]["hx"]["mean"] == pytest.approx((97.0 - 79.5) * 0.1, abs=0.01)
    assert result["signals"]["hy"]["mean"] == pytest.approx((51.0 - 59.5) * 0.1, abs=0.01)
    assert result["frames"] == [str(tmp_path / "cam.png")]
    assert np.array_equal(_decode_png((tmp_path / "cam.png").read_bytes()), image)


def test_png_writer_keeps_sixteen_bit_frames_exactly():
    image = (np.arange(12 * 7, dtype=np.uint16) * 771).reshape(7, 12)
    assert np.array_equal(_decode_png(png_bytes(image)), image)
    with pytest.raises(ValueError, match="2-D uint8 or uint16"):
        png_bytes(np.zeros((3, 3), float))


def test_a_signal_must_fit_its_sensor_kind(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(
        "cell: {name: x}\nrobot: {link: rsi, rsi: {robot_address: 127.0.0.1}}\n"
        "sensors: {laser: {kind: optoncdt, url: /dev/null}}\n"
        "signals: {h: {sensor: laser, evaluation: hole_x}, d: {sensor: laser, "
        "evaluation: distance, expect: [3, 1]}}\ndofs: {train: [X]}\n"
    )
    with pytest.raises(Exception) as caught:
        load_config(path)
    text = str(caught.value)
    assert "signals.h.evaluation" in text and "does not fit a optoncdt sensor" in text
    assert "signals.d.expect" in text and "low < high" in text


def test_the_health_is_the_sensors_as_the_test_ended_not_after_its_drivers_stopped(
    hardware, tmp_path, monkeypatch
):
    """A driver that takes its time to stop (a device closed over the network, or a busy
    machine) leaves its sensor silent by the time the report is written: not "stale"."""
    import vsd.commissioning.sensor_test as sensor_test

    real = sensor_test.driver_class

    def slow_to_stop(kind):
        class Slow(real(kind)):
            async def run(self):
                try:
                    await super().run()
                finally:
                    time.sleep(0.3)  # longer than a 750 Hz laser's stale_after (0.1 s)

        return Slow

    monkeypatch.setattr(sensor_test, "driver_class", slow_to_stop)
    config = cell_config(CONFIG, hardware.ports, tmp_path, "rsi-udp")
    result = asyncio.run(run_sensor_test(config, "dz1", 1.0, lambda line: None))
    assert result["sensors"]["dz1"]["samples"] > 0
    assert result["sensors"]["dz1"]["health"] == "streaming", result["sensors"]["dz1"]
