"""``vsd sensor-test``: stream each sensor with the daemon's own drivers and evaluations,
show rate, values, evaluation results and errors live, and check them against what the
cell YAML expects: the configured rate, few device errors, evaluations that succeed, and
the values inside each signal's ``expect: [low, high]``. A camera's newest frame can be
saved as a PNG to look at.
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
import time
import zlib
from pathlib import Path

import numpy as np

from drivers.sensor import driver_class
from vsd.config import CellConfig, SensorConfig, SignalConfig
from vsd.daemon.signals import SignalHub

MIN_RATE_SHARE = 0.9  # of the configured rate
MAX_MISSING_SHARE = 0.05  # samples with a device error, evaluations without a value


def png_bytes(image: np.ndarray) -> bytes:
    """A greyscale PNG of a Mono8 (8-bit) or Mono16 (16-bit) frame."""
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"a PNG needs a 2-D uint8 or uint16 image, not {img.dtype} {img.shape}")
    depth = 8 if img.dtype == np.uint8 else 16
    rows = img.astype(">u2") if depth == 16 else img
    raw = b"".join(b"\x00" + row.tobytes() for row in rows)  # filter type 0 per row

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    header = struct.pack(">IIBBBBB", img.shape[1], img.shape[0], depth, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw, 6))
        + chunk(b"IEND", b"")
    )


def _describe(value) -> str:
    if isinstance(value, np.ndarray) and value.ndim == 2:
        return f"frame {value.shape[1]}×{value.shape[0]}, mean grey {value.mean():.0f}"
    if isinstance(value, tuple) and len(value) == 2:
        x = np.asarray(value[0], float)
        valid = np.count_nonzero(np.isfinite(np.asarray(value[1], float)))
        return f"profile {len(x)} points ({valid} valid), x {np.nanmin(x):.1f}…{np.nanmax(x):.1f}"
    with contextlib.suppress(TypeError, ValueError):
        return f"{float(value):.4f} mm"
    return type(value).__name__


class SensorWatch:
    """What one sensor delivered during the test."""

    def __init__(self, driver):
        self.driver = driver
        self.first: float | None = None
        self.last: float | None = None
        self.frame = None
        driver.subscribe(self.on_sample)

    def on_sample(self, sample) -> None:
        self.first = sample.received if self.first is None else self.first
        self.last = sample.received
        if isinstance(sample.value, np.ndarray) and sample.value.ndim == 2:
            self.frame = sample.value

    def rate(self) -> float | None:
        samples = self.driver.counters.samples
        if samples < 2 or self.last is None or self.last <= self.first:
            return None
        return (samples - 1) / (self.last - self.first)


def sensor_report(
    name: str, spec: SensorConfig, watch: SensorWatch, health: str | None = None
) -> dict:
    driver, counters = watch.driver, watch.driver.counters
    rate = watch.rate()
    problems = []
    where = getattr(spec, "url", None) or getattr(spec, "host", None)
    if counters.samples == 0:
        reason = counters.last_error or "nothing arrived"
        problems.append(f"{name}: no data from {where} ({reason})")
    else:
        expected = spec.rate
        if rate is not None and rate < MIN_RATE_SHARE * expected:
            problems.append(
                f"{name}: {rate:.0f} samples/s, but the configuration says {expected:g}: "
                "check the device's rate setting and the link (baud rate, network)"
            )
        if counters.missing > MAX_MISSING_SHARE * counters.samples:
            worst = max(counters.errors, key=counters.errors.get)
            problems.append(
                f"{name}: {counters.missing} of {counters.samples} samples carry a device error, "
                f"mostly {worst!r}: is the object inside the measuring range?"
            )
        if counters.lost > 0.01 * counters.samples:
            problems.append(f"{name}: {counters.lost} frames lost on the way{_why_lost(driver)}")
        if counters.framing_errors:
            problems.append(
                f"{name}: {counters.framing_errors} framing errors (line noise or wrong settings)"
            )
    # what works now but will not at full load (the engineer fixes it on the PC)
    warnings = []
    for warning in ("buffer_warning", "latch_warning"):  # a camera's
        text = getattr(driver, warning, lambda: None)()
        if text:
            warnings.append(f"{name}: {text}")
    last = driver.last_sample
    return {
        "kind": spec.kind,
        # as the test ended (read later, a stopped driver's silence would be "stale")
        "health": health or str(driver.health),
        "samples": counters.samples,
        "rate_hz": rate,
        "configured_rate_hz": spec.rate,
        "missing": counters.missing,
        "errors": dict(counters.errors),
        "framing_errors": counters.framing_errors,
        "lost": counters.lost,
        "stream": getattr(driver, "stream_counts", dict)(),  # a camera's frame accounting
        "timestamps": getattr(driver, "timestamp_report", dict)(),  # a camera's clock tie
        "reconnects": counters.reconnects,
        "last_error": counters.last_error,
        "last_value": _describe(last.value) if last is not None and last.error is None else None,
        "problems": problems,
        "warnings": warnings,
    }


def _why_lost(driver) -> str:
    """A camera's breakdown of its lost frames, e.g. " (12 incomplete, 3 skipped)"."""
    counts = getattr(driver, "stream_counts", dict)()
    parts = [f"{counts[k]} {k}" for k in ("incomplete", "skipped", "leaderless", "refused")]
    parts = [p for p in parts if not p.startswith("0 ")]
    return f" ({', '.join(parts)})" if parts else ""


def signal_report(name: str, spec: SignalConfig, values: np.ndarray) -> dict:
    finite = values[np.isfinite(values)]
    problems = []
    if len(values) == 0:
        problems.append(f"{name}: no evaluation ran (its sensor {spec.sensor} sent nothing)")
    elif len(finite) < (1 - MAX_MISSING_SHARE) * len(values):
        problems.append(
            f"{name}: {spec.evaluation} found a value in only {len(finite)} of "
            f"{len(values)} samples"
        )
    expect = spec.expect
    if expect is not None and len(finite):
        outside = np.count_nonzero((finite < expect[0]) | (finite > expect[1]))
        if outside:
            problems.append(
                f"{name}: {outside} of {len(finite)} values outside the expected "
                f"[{expect[0]:g}, {expect[1]:g}] (seen {finite.min():.4f}…{finite.max():.4f})"
            )
    stats = (
        {
            "mean": float(finite.mean()),
            "min": float(finite.min()),
            "max": float(finite.max()),
            "std": float(finite.std()),
        }
        if len(finite)
        else {"mean": None, "min": None, "max": None, "std": None}
    )
    return {
        "sensor": spec.sensor,
        "evaluation": spec.evaluation,
        "evaluations": len(values),
        "valid": len(finite),
        "expect": list(expect) if expect else None,
        **stats,
        "problems": problems,
    }


async def run_sensor_test(
    config: CellConfig, only: str | None, duration: float, show, save_frames: Path | None = None
) -> dict:
    sensors = {n: s for n, s in config.sensors.items() if only in (None, n)}
    if not sensors:
        raise KeyError(
            f"no sensor {only!r} in the configuration; it has {', '.join(config.sensors)}"
        )
    signals = {n: s for n, s in config.signals.items() if s.sensor in sensors}
    hub = SignalHub(signals)
    watches = {}
    for name, spec in sensors.items():
        driver = driver_class(spec.kind)(name, **spec.settings())
        hub.attach(driver)
        watches[name] = SensorWatch(driver)
    began = time.monotonic()
    tasks = [asyncio.create_task(w.driver.run()) for w in watches.values()]
    ended: dict[str, str] = {}
    try:
        next_line = began + 1.0
        while (now := time.monotonic()) < began + duration:
            await asyncio.sleep(min(0.1, began + duration - now))
            if time.monotonic() >= next_line:
                next_line += 1.0
                show(f"-- {time.monotonic() - began:.0f} s")
                for name, watch in watches.items():
                    show(_live_line(name, watch, hub, signals))
        # the readers first take what arrived while this process waited for a core
        for _ in range(3):
            await asyncio.sleep(0)
        ended = {name: str(watch.driver.health) for name, watch in watches.items()}
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    saved = []
    if save_frames is not None:
        save_frames.mkdir(parents=True, exist_ok=True)
        for name, watch in watches.items():
            if watch.frame is not None:
                path = save_frames / f"{name}.png"
                path.write_bytes(png_bytes(watch.frame))
                saved.append(str(path))
    sensor_reports = {n: sensor_report(n, sensors[n], w, ended.get(n)) for n, w in watches.items()}
    signal_reports = {
        n: signal_report(n, spec, _values_since(hub, n, began)) for n, spec in signals.items()
    }
    problems = [
        p for r in (*sensor_reports.values(), *signal_reports.values()) for p in r["problems"]
    ]
    warnings = [w for r in sensor_reports.values() for w in r["warnings"]]
    ok = not problems
    head = f"{len(sensors)} sensors, {len(signals)} signals"
    summary = f"{head}: all as configured" if ok else f"{head}: {len(problems)} problem(s)"
    return {
        "ready": ok,
        "summary": summary,
        "duration_s": round(time.monotonic() - began, 3),
        "sensors": sensor_reports,
        "signals": signal_reports,
        "frames": saved,
        "problems": problems,
        "warnings": warnings,
    }


def _values_since(hub: SignalHub, name: str, start: float) -> np.ndarray:
    times, values = hub.rings[name].ordered()  # the ring's newest values, oldest first
    return values[times > start]


def _live_line(name: str, watch: SensorWatch, hub: SignalHub, signals: dict) -> str:
    driver, rate = watch.driver, watch.rate()
    last = driver.last_sample
    value = "-" if last is None else (last.error or _describe(last.value))
    results = "  ".join(
        f"{s} {hub.rings[s].latest()[1]:.4f}" for s, spec in signals.items() if spec.sensor == name
    )
    shown = f"{rate:.0f}/s" if rate else "-"
    return (
        f"{name:<10} {driver.health:<10} {shown:>8}  errors {driver.counters.missing:<4} "
        f"{value}  {results}"
    )
