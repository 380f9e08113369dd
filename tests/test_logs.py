"""Logging: JSON lines under systemd with the bound context, the standard library's
loggers through the same processors, no secrets, and per-cycle repetition limited."""

from __future__ import annotations

import contextlib
import io
import json
import logging

import pytest
import structlog

from vsd.logs import RepeatLimiter, Throttle, bind_context, configure


def test_json_lines_carry_the_context_and_the_stdlib_goes_the_same_way():
    out = io.StringIO()
    configure("info", "json", stream=out)
    try:
        bind_context(cell="door-left-3")
        structlog.get_logger("vsd").info("transition", target="ready", api_token="abc")
        logging.getLogger("asyncio").warning("a slow callback")
        structlog.get_logger("vsd").debug("not shown at info")
    finally:
        structlog.contextvars.clear_contextvars()
        structlog.reset_defaults()
        logging.getLogger().handlers.clear()
    first, second = (json.loads(line) for line in out.getvalue().splitlines())
    assert first["event"] == "transition" and first["cell"] == "door-left-3"
    assert first["level"] == "info" and first["api_token"] == "***" and "timestamp" in first
    assert second["event"] == "a slow callback" and second["logger"] == "asyncio"
    assert second["level"] == "warning" and second["cell"] == "door-left-3"


def _flood(limiter, now: list, method: str, event: dict, *, count: int, every: float) -> list:
    """``count`` copies of ``event`` ``every`` seconds apart on the manual clock ``now``:
    the ones the limiter let through."""
    passed = []
    for step in range(count):
        now[0] = step * every
        with contextlib.suppress(structlog.DropEvent):
            passed.append(limiter(None, method, dict(event)))
    return passed


def test_a_repeating_message_passes_once_per_period_with_the_count_suppressed():
    now = [0.0]
    limiter = RepeatLimiter(period=10.0, clock=lambda: now[0])
    event = {"event": "bad telegram", "repeat_key": "rsi"}
    passed = _flood(limiter, now, "warning", event, count=250, every=0.004)  # 1 s at 4 ms
    now[0] = 10.5
    passed.append(limiter(None, "warning", dict(event)))
    assert len(passed) == 2 and passed[1]["repeated"] == 249
    # other keys and plain messages are not held back
    assert limiter(None, "info", {"event": "bad telegram", "repeat_key": "other"})
    assert limiter(None, "info", {"event": "transition"}) == {"event": "transition"}


def test_a_closed_log_stream_never_breaks_the_caller():
    out = io.StringIO()
    configure("info", "json", stream=out)
    out.close()
    try:
        structlog.get_logger("vsd").warning("nobody can read this")  # must not raise
        logging.getLogger("asyncio").error("nor this")
    finally:
        structlog.reset_defaults()
        logging.getLogger().handlers.clear()


def test_every_repeated_warning_or_error_is_limited_even_without_a_key():
    now = [0.0]
    limiter = RepeatLimiter(period=10.0, clock=lambda: now[0])
    event = {"event": "accept failed", "logger": "vsd"}
    passed = _flood(limiter, now, "error", event, count=1000, every=0.01)
    now[0] = 10.0
    passed.append(limiter(None, "error", {"event": "accept failed", "logger": "vsd"}))
    assert len(passed) == 2 and passed[1]["repeated"] == 999
    # another message is not held back by the first one, and info lines never are
    assert limiter(None, "warning", {"event": "something else"})
    assert limiter(None, "info", {"event": "accept failed", "logger": "vsd"})


def test_the_limiter_remembers_a_bounded_number_of_messages():
    limiter = Throttle(period=10.0, clock=lambda: 0.0, max_keys=100)
    for k in range(10_000):
        assert limiter.passes(("flood", k)) == 0
    assert limiter.keys() <= 100
    assert limiter.passes(("flood", 9_999)) is None  # the recent ones are still held back


def test_a_flood_from_the_standard_library_is_limited_with_a_summary():
    out = io.StringIO()
    now = [0.0]
    configure("info", "json", stream=out, clock=lambda: now[0])
    try:
        for step in range(500):
            now[0] = step * 0.02
            try:
                raise OSError(24, "Too many open files")
            except OSError:
                logging.getLogger("asyncio").exception("socket.accept() out of system resource")
        now[0] = 10.0
        logging.getLogger("asyncio").error("socket.accept() out of system resource")
        for _ in range(3):
            structlog.get_logger("vsd").error("cannot write the trace", path="/x")
    finally:
        structlog.reset_defaults()
        logging.getLogger().handlers.clear()
    lines = [json.loads(line) for line in out.getvalue().splitlines()]
    accepts = [e for e in lines if e["event"].startswith("socket.accept()")]
    assert len(accepts) == 2
    assert accepts[1]["repeated"] == 499
    assert len([e for e in lines if e["event"] == "cannot write the trace"]) == 1


def test_the_same_warning_about_another_subject_or_with_other_figures():
    limiter = RepeatLimiter(period=10.0, clock=lambda: 0.0)
    first = {"event": "sensor not streaming", "sensor": "dz1", "silent_s": 0.51}
    assert limiter(None, "warning", dict(first))
    assert limiter(None, "warning", {**first, "sensor": "dz2"})  # another sensor: shown
    for figures in ({"silent_s": 0.73}, {"timestamp": "2026-12-15T19:00:01Z"}):
        with pytest.raises(structlog.DropEvent):  # the same sensor, other figures: held back
            limiter(None, "warning", {**first, **figures})


def test_standard_library_messages_are_told_apart_by_their_subject_not_their_figures():
    out = io.StringIO()
    configure("info", "json", stream=out, clock=lambda: 0.0)
    try:
        drivers = logging.getLogger("vsd.drivers")
        for sensor in ("dz1", "dz2", "dz1", "dz2"):
            drivers.warning("sensor %s: connection failed", sensor)
        for silence in (12.5, 13.1, 17.0):
            logging.getLogger("asyncio").warning("no telegram for %.1f ms", silence)
    finally:
        structlog.reset_defaults()
        logging.getLogger().handlers.clear()
    events = [json.loads(line)["event"] for line in out.getvalue().splitlines()]
    assert events == [
        "sensor dz1: connection failed",
        "sensor dz2: connection failed",
        "no telegram for 12.5 ms",
    ]


def test_a_repeat_key_keeps_its_subjects_apart_through_the_configured_chain():
    """The secrets filter ran first and masked ``repeat_key`` (its name holds "key") to
    "***": one sensor's warning then held back every other sensor's for the period."""
    out, now = io.StringIO(), [0.0]
    configure("info", "json", stream=out, clock=lambda: now[0])
    try:
        log = structlog.get_logger("vsd")
        for sensor in ("dz1", "dz2", "dz1"):
            log.warning("sensor stale", sensor=sensor, repeat_key=sensor)
        log.info("job progress", secret_key="abc", repeat_key="job")
    finally:
        structlog.reset_defaults()
        logging.getLogger().handlers.clear()
    lines = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [line.get("sensor") for line in lines[:2]] == ["dz1", "dz2"] and len(lines) == 3
    assert lines[2]["secret_key"] == "***" and "repeat_key" not in lines[2]
