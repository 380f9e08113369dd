"""What the fuzz targets share: a record format for targets that drive a sequence of calls
(so that a reproducer can be written by hand), and a memory check that does not depend on
an object's private names."""

from __future__ import annotations

import struct
import tracemalloc
from collections import deque
from collections.abc import Callable, Iterator

_CONTAINERS = (list, tuple, dict, set, frozenset, deque)


def records(data: bytes) -> Iterator[tuple[int, bytes]]:
    """``data`` as (op, payload) records: one op byte, a little-endian u16 length, the
    payload (cut short at the end of ``data``)."""
    at = 0
    while at < len(data):
        op = data[at]
        (size,) = struct.unpack_from("<H", data.ljust(at + 3, b"\0"), at + 1)
        yield op, data[at + 3 : at + 3 + size]
        at += 3 + size


def record(op: int, payload: bytes = b"") -> bytes:
    """One record of ``records`` (for writing reproducers); long payloads are split."""
    out = b""
    for start in range(0, max(len(payload), 1), 0xFFFF):
        chunk = payload[start : start + 0xFFFF]
        out += struct.pack("<BH", op, len(chunk)) + chunk
    return out


def held_bytes(obj, depth: int = 2) -> int:
    """Bytes (and items) an object holds in its containers, a few levels down: a bound on
    this is a bound on what a peer can make it keep, whatever its attributes are named."""
    total = 0
    for value in getattr(obj, "__dict__", {}).values():
        if isinstance(value, bytes | bytearray | memoryview | str):
            total += len(value)
        elif isinstance(value, _CONTAINERS) or hasattr(value, "nbytes"):
            total += getattr(value, "nbytes", 0) or len(value)
            if depth and isinstance(value, _CONTAINERS) and not isinstance(value, dict):
                total += sum(held_bytes(v, depth - 1) for v in list(value)[:64])
            if depth and isinstance(value, dict):
                total += sum(held_bytes(v, depth - 1) for v in list(value.values())[:64])
        elif hasattr(value, "__dict__") and depth:
            total += held_bytes(value, depth - 1)
    return total


def peak_bytes(call: Callable[[], None]) -> int:
    """The most memory ``call()`` held at once beyond what was held before (tracemalloc
    sees numpy's buffers too)."""
    tracing = not tracemalloc.is_tracing()
    if tracing:
        tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        call()
        return tracemalloc.get_traced_memory()[1] - base
    finally:
        if tracing:
            tracemalloc.stop()
