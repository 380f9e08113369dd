"""An optoNCDT stand-in on a pty pair: answers the configuration commands and, once RS422
output is on, streams values in real time at the configured rate, from a distance source
(for example a sensor of the cell physics model). Faults on request: garbage bytes,
dropped bytes, error codes, silence.
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import select
import struct
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass

from drivers.optoncdt import protocol as p

BATCH = 0.02  # s of values written at once (a real sensor sends them one by one; fewer,
# larger batches keep the simulated cell's robot thread from waiting for the GIL)


@dataclass
class Faults:
    garbage: float = 0.0  # chance per batch of a burst of random bytes
    drop: float = 0.0  # chance per byte of being lost
    error_code: float = 0.0  # chance per value of being an error code instead
    silent_from: float | None = None  # stop sending values at this time (s since start) …
    silent_for: float = 0.0  # … for this long
    seed: int = 0


class OptoNcdtSimulator:
    def __init__(
        self,
        source: Callable[[float], float],
        *,
        model: str = "ild1402",
        measuring_range: float = 50.0,
        start_of_range: float = 40.0,
        faults: Faults | None = None,
        batch: Callable[[int], list] | None = None,
    ):
        # ``batch(due, rate)``: the newest ``due()`` distances at once, oldest first, 1/rate
        # apart, ``due`` called when the physics is ready to measure (one call per batch
        # instead of one per value: a physics model answers that far quicker)
        self.source, self.model, self.batch = source, model, batch
        self.measuring_range, self.start_of_range = measuring_range, start_of_range
        self.faults = faults or Faults()
        self.rng = random.Random(self.faults.seed)
        self.rate = 1500.0 if model == "ild1402" else 2000.0
        self.streaming = False
        self.values_sent = 0
        self.source_errors = 0
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rx = bytearray()
        self._start = 0.0
        self._sent_until = 0.0  # monotonic time up to which values were counted
        self._counted: int | None = None  # the count of the batch being taken

    def __enter__(self):
        self._start = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="optoncdt-sim", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    # the device ------------------------------------------------------------------------
    def _run(self) -> None:
        next_batch = time.monotonic()
        self._sent_until = next_batch
        while not self._stop.is_set():
            readable, _, _ = select.select(
                [self._master], [], [], max(0.0, next_batch - time.monotonic())
            )
            if readable:
                with contextlib.suppress(OSError):
                    self._rx += os.read(self._master, 4096)
                    self._commands()
            now = time.monotonic()
            if now >= next_batch:
                if self.streaming:
                    self._send_values(now)
                else:
                    self._sent_until = now
                next_batch = now + BATCH

    def _due(self) -> int:
        """How many values the sensor has measured since the last batch, counted now: at the
        moment the batch's values are taken, so that the n-th value sent is the one
        measured n/rate after the first (counted when this thread woke, but taken after
        it waited for the physics, the values would be up to that wait younger than their
        count says — 40 to 140 ms on a busy machine)."""
        count = int((time.monotonic() - self._sent_until) * self.rate)
        self._sent_until += count / self.rate
        self._counted = count
        return count

    def _send_values(self, now: float) -> None:
        f = self.faults
        t = now - self._start
        if f.silent_from is not None and f.silent_from <= t < f.silent_from + f.silent_for:
            self._due()  # measured, never sent
            return
        out = bytearray()
        if self.batch is not None:
            self._counted = None
            try:
                distances = list(self.batch(self._due, self.rate))
            except Exception:
                self.source_errors += 1
                count = self._counted if self._counted is not None else self._due()
                distances = [None] * count  # sent as "no object"
        else:
            count = self._due()
            t = time.monotonic() - self._start
            distances = [self.source(t - (count - 1 - k) / self.rate) for k in range(count)]
        for distance in distances:
            out += self._encode(self._value(distance))
            self.values_sent += 1
        if f.garbage and self.rng.random() < f.garbage:
            out += bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(1, 8)))
        if f.drop:
            out = bytearray(b for b in out if self.rng.random() >= f.drop)
        self._write(bytes(out))

    def _value(self, distance: float | None) -> int:
        if self.faults.error_code and self.rng.random() < self.faults.error_code:
            return 16370 if self.model == "ild1402" else 262076  # no object / no peak
        if distance is None or not math.isfinite(distance):
            return 16370 if self.model == "ild1402" else 262076
        relative = distance - self.start_of_range
        if self.model == "ild1402":
            value = p.ild1402_value(relative, self.measuring_range)
            return 16372 if value < 0 else 16374 if value > 16367 else value
        value = p.ild1320_value(relative, self.measuring_range)
        return 262077 if value < 0 else 262078 if value > 65520 else value

    def _encode(self, value: int) -> bytes:
        return p.ild1402_encode(value) if self.model == "ild1402" else p.ild1320_encode(value)

    def _write(self, data: bytes) -> None:
        with contextlib.suppress(OSError):
            os.write(self._master, data)

    # commands --------------------------------------------------------------------------
    def _commands(self) -> None:
        if self.model == "ild1402":
            while len(self._rx) >= 12:
                start = self._rx.find(p.HEADER_1402)
                if start < 0:
                    del self._rx[:-7]
                    return
                if len(self._rx) < start + 12:
                    return
                (word,) = struct.unpack(">I", self._rx[start + 8 : start + 12])
                words = (word & 0xFFFF) - 2
                end = start + 12 + 4 * words
                if len(self._rx) < end:
                    return
                data = struct.unpack(f">{words}I", self._rx[start + 12 : end])
                del self._rx[:end]
                self._ild1402(word >> 16, data)
        else:
            while (end := self._rx.find(b"\r\n")) >= 0:
                line = self._rx[:end].decode("latin-1").strip()
                del self._rx[: end + 2]
                self._ild1320(line)

    def _ild1402(self, code: int, data: tuple) -> None:
        names = {v: k for k, v in p.COMMANDS_1402.items()}
        name = names.get(code)
        if name is None:
            return  # unknown commands go unanswered
        payload = b""
        if name == "GET_INFO":
            payload = f"MR: {self.measuring_range:g}\r\nScanrate: {self.rate:g}".encode()
        elif name == "SET_SCANRATE" and data:
            rates = {v: k for k, v in p.SCANRATES_1402.items()}
            self.rate = float(rates.get(data[0], self.rate))
        elif name == "SET_OUTPUT_CHANNEL" and data:
            self.streaming = data[0] == 1
        elif name == "DAT_OUT_OFF":
            self.streaming = False
        self._write(p.ild1402_reply(name, payload))

    def _ild1320(self, line: str) -> None:
        verb, _, argument = line.partition(" ")
        if verb == "GETINFO":
            reply = (
                f"Name: ILD1320-{self.measuring_range:g}\r\nMeasuring range: "
                f"{self.measuring_range:g} mm\r\n"
            )
        elif verb == "MEASRATE":
            try:
                self.rate = float(argument) * 1000
                reply = ""
            except ValueError:
                reply = "E32 Wrong parameter type\r\n"
        elif verb == "OUTPUT":
            self.streaming = argument.strip() == "RS422"
            reply = ""
        else:
            reply = f"E04 Unknown command {verb}\r\n"
        self._write(reply.encode("latin-1") + p.PROMPT)
