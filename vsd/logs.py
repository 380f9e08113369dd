"""Log setup with structlog.

Under systemd (``JOURNAL_STREAM`` set, or ``--log-format json``) one JSON object per line
on stdout, which journald keeps with its fields; on a terminal readable key=value lines on
stderr. The standard library's loggers (asyncio, pyserial …) go through the same
processors. Context bound with ``bind_context(cell=…, job=…)`` (structlog's contextvars)
follows the asyncio task it was bound in. A message that repeats every cycle (a bad
telegram, a sensor error code) is let through once per ``RepeatLimiter.period`` with the
number suppressed meanwhile, so the journal is not flooded at 250 lines a second; every
warning and error is limited that way by its text, the standard library's too. ``Throttle``
is the same limit for anyone else who must not repeat itself.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import sys
import time

import structlog

LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING}
SECRET_KEYS = ("password", "secret", "token", "key")


def _drop_secrets(_logger, _method, event: dict) -> dict:
    for key in list(event):
        if any(word in key.lower() for word in SECRET_KEYS):
            event[key] = "***"
    return event


class Throttle:
    """At most one pass per key and ``period`` seconds, for whoever must not repeat itself
    every cycle (a log line, a reply to a flooding peer). A pass says how many were held
    back since the last one; memory is bounded by ``max_keys`` (the oldest are forgotten)."""

    def __init__(self, period: float = 10.0, clock=time.monotonic, max_keys: int = 1024):
        self.period, self.clock, self.max_keys = period, clock, max_keys
        self._last: dict = {}
        self._held: dict = {}

    def passes(self, key) -> int | None:
        """None: hold this one back; otherwise the number held back before it."""
        now = self.clock()
        last = self._last.get(key)
        if last is not None and now - last < self.period:
            self._held[key] = self._held.get(key, 0) + 1
            return None
        self._last.pop(key, None)  # re-inserted: the newest, the last to be forgotten
        self._last[key] = now
        while len(self._last) > self.max_keys:
            oldest = next(iter(self._last))
            del self._last[oldest]
            self._held.pop(oldest, None)
        return self._held.pop(key, 0)

    def keys(self) -> int:
        return len(self._last)


# every warning and error is limited by what it says, with or without a repeat_key
_LIMITED_LEVELS = ("warning", "warn", "error", "exception", "critical", "fatal")
_NUMBER = re.compile(r"(?<![A-Za-z_])[-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")
_NOT_SUBJECT = frozenset({"event", "timestamp", "level", "logger", "exc_info", "repeated"})


def _gist(text: str, limit: int = 120) -> str:
    """A message without its numbers: "no telegram for 12.3 ms" repeats whatever the
    figure, while "sensor dz1" and "sensor dz2" stay apart."""
    return _NUMBER.sub("#", text[:limit])


def _subject(event: dict) -> tuple:
    """What a message is about: its short text fields (sensor=, child=, path=, error=)."""
    return tuple(
        (k, _gist(v))
        for k, v in sorted(event.items())
        if k not in _NOT_SUBJECT and isinstance(v, str)
    )


class RepeatLimiter:
    """A structlog processor: the same (event, key) at most once per ``period`` seconds;
    the next one that passes carries ``repeated=N``. Warnings and errors without a
    ``repeat_key`` are limited the same way by their text and their subject (the short
    text fields), numbers aside."""

    def __init__(self, period: float = 10.0, clock=time.monotonic):
        self.throttle = Throttle(period, clock)

    @property
    def period(self) -> float:
        return self.throttle.period

    def __call__(self, _logger, method, event: dict) -> dict:
        if "_record" in event:
            return event  # a standard library record: _StdlibRepeats decided already
        key = event.pop("repeat_key", None)
        if key is None and method not in _LIMITED_LEVELS:
            return event
        about = key if key is not None else _subject(event)
        repeated = self.throttle.passes(
            (_gist(str(event.get("event"))), event.get("logger"), about)
        )
        if repeated is None:
            raise structlog.DropEvent
        if repeated:
            event["repeated"] = repeated
        return event


class _StdlibRepeats(logging.Filter):
    """The same limit for the standard library's loggers (asyncio's accept errors came
    once a second with a traceback each): by logger, level and message."""

    def __init__(self, throttle: Throttle):
        super().__init__()
        self.throttle = throttle

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.WARNING:
            return True
        repeated = self.throttle.passes((record.name, record.levelno, _gist(record.getMessage())))
        if repeated is None:
            return False
        if repeated:
            record.repeated = repeated
        return True


def configure(level: str = "info", fmt: str = "auto", stream=None, clock=time.monotonic) -> None:
    """``fmt``: "json", "console", or "auto" (JSON under systemd, console otherwise);
    ``clock`` times the repeat limits."""
    if fmt == "auto":
        fmt = "json" if os.environ.get("JOURNAL_STREAM") else "console"
    shared = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
        RepeatLimiter(clock=clock),  # first: it takes repeat_key, which _drop_secrets masks
        _drop_secrets,
    ]
    renderer = (
        structlog.processors.JSONRenderer()
        if fmt == "json"
        else structlog.dev.ConsoleRenderer(colors=False)
    )

    def current():
        # looked up at every line, not once: whoever replaced sys.stdout/stderr since
        # (a test's capture that is closed by now) must not break logging
        return stream or (sys.stdout if fmt == "json" else sys.stderr)

    structlog.configure(
        processors=[*shared, structlog.processors.format_exc_info, renderer],
        wrapper_class=structlog.make_filtering_bound_logger(LEVELS[level]),
        logger_factory=lambda *_args: _SafePrintLogger(current()),
        cache_logger_on_first_use=False,
    )
    # the standard library's loggers through the same processors and renderer
    handler = _CurrentStreamHandler(current)
    handler.addFilter(_StdlibRepeats(Throttle(clock=clock)))
    handler.setFormatter(
        structlog.stdlib.ProcessorFormatter(
            foreign_pre_chain=[
                structlog.stdlib.add_logger_name,
                structlog.stdlib.ExtraAdder(allow=["repeated"]),
                *shared,
            ],
            processors=[structlog.stdlib.ProcessorFormatter.remove_processors_meta, renderer],
        )
    )
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(LEVELS[level])


class _SafePrintLogger(structlog.PrintLogger):
    """A log line that cannot be written (a closed or full stream) is dropped: logging
    never takes the daemon down."""

    def msg(self, message: str) -> None:
        with contextlib.suppress(OSError, ValueError):
            super().msg(message)

    log = debug = info = warn = warning = error = critical = exception = fatal = failure = err = msg


class _CurrentStreamHandler(logging.StreamHandler):
    """A StreamHandler that writes to whatever stream ``current()`` names right now."""

    def __init__(self, current):
        super().__init__(current())
        self._current = current

    def emit(self, record) -> None:
        self.stream = self._current()
        super().emit(record)


def bind_context(**values) -> None:
    """Context for every log line of the current task (and the tasks it starts)."""
    structlog.contextvars.bind_contextvars(**values)
