"""Lock-free exchange between the daemon and the real-time link process: blocks of
float64 in shared memory, each written by one side only and guarded by a sequence counter
(a seqlock: odd while a write is in progress) and a check word. Neither side ever waits
for the other; a reader that catches a write in progress, or a write not yet wholly visible
to its core, simply reads again."""

from __future__ import annotations

import struct
import zlib
from array import array
from collections.abc import Sequence
from multiprocessing import shared_memory
from typing import Any

import numpy as np

# reads caught in a write before ``SeqlockBlock.read`` gives the last whole one (a read
# takes about 3 µs; a healthy write is over within one)
READ_TRIES = 1000


class SeqlockBlock:
    """Writes and ``values``/``sequence`` go through a memoryview of the same memory: plain
    Python floats, no numpy scalar per element (the link loop does this every 4 ms).

    The block is [sequence, payload…, check]. The check is a CRC-32 of the final sequence
    and the payload, so a reader does not depend on the order in which another core sees
    the writer's stores: Python has no memory barriers, and on a weakly ordered CPU (ARM)
    the sequence's last store can become visible before the payload's. A read whose check
    does not match is treated like one caught during a write."""

    def __init__(self, array: np.ndarray):
        self._array = array  # [sequence, payload…, check]
        self._view: Any = array.data  # the same doubles (typeshed types a view's items int)
        self._bytes = self._view.cast("B")
        self.size = len(array) - 2
        self._last = _zeros(self.size)  # the newest payload ``read`` took whole

    def write(self, values: Sequence[float]) -> None:
        view = self._view
        sequence = view[0] + view[0] % 2  # even: a writer before may have died halfway
        view[0] = sequence + 1
        payload = array("d", values)
        if len(payload) < self.size:  # the rest stays as it was
            payload.extend(view[1 + len(payload) : 1 + self.size].tolist())
        view[1 : 1 + self.size] = payload
        view[1 + self.size] = _check(sequence + 2, payload)
        view[0] = sequence + 2

    def clear(self) -> None:
        """Zeros, at sequence 0, with their check: what a reader sees before any write."""
        zeros = _zeros(self.size)
        self._view[0 : 1 + self.size] = array("d", [0.0, *zeros])
        self._view[1 + self.size] = _check(0.0, zeros)

    def read(self, tries: int = READ_TRIES) -> np.ndarray:
        """The payload, whole; after ``tries`` reads caught in a write, the last one read
        whole (zeros before any): a writer that died halfway (the link process killed
        between two stores) leaves its block odd for good, and spinning on it would stop
        the daemon's loop. The stale state that returns is one the daemon already handles:
        its last telegram ages until the link counts as lost."""
        for _ in range(tries):
            taken = self._take()
            if taken is not None:
                self._last = taken[1]
                return np.frombuffer(taken[1], np.float64)
        return np.frombuffer(array("d", self._last), np.float64)

    def snapshot(self) -> tuple[float, list[float]] | None:
        """The payload as Python floats with the sequence it was read at, or None while a
        write is in progress (or not yet wholly visible): a real-time reader must not spin
        on a writer that its own scheduler (or the writer's GIL) has paused halfway; it
        looks again next time."""
        taken = self._take()
        return None if taken is None else (taken[0], taken[1].tolist())

    def _take(self) -> tuple[float, array[float]] | None:
        view = self._view
        before = view[0]
        if before % 2 != 0:
            return None
        payload = array("d")
        payload.frombytes(self._bytes[8 : 8 * (1 + self.size)])  # one copy, then checked
        check = view[1 + self.size]
        if view[0] != before or check != _check(before, payload):
            return None
        return before, payload

    @property
    def sequence(self) -> float:
        """Changes with every write: a reader that saw it unchanged has nothing new."""
        return float(self._view[0])

    @property
    def payload(self) -> np.ndarray:
        """The payload itself, for a single writer streaming values without the seqlock
        (the latency ring: readers take a count first, then the slots below it)."""
        return self._array[1 : 1 + self.size]


def _zeros(size: int) -> array[float]:
    return array("d", [0.0] * size)


def _check(sequence: float, payload: array[float]) -> float:
    """CRC-32 of the sequence a write ends at and its payload, as an exact double."""
    return float(zlib.crc32(payload, zlib.crc32(struct.pack("d", sequence))))


class SharedArea:
    """Named shared memory holding the blocks of a layout {name: length}."""

    def __init__(self, layout: dict[str, int], name: str | None = None):
        self.layout = layout
        total = sum(n + 2 for n in layout.values())  # sequence and check
        if name is None:
            self._shm = shared_memory.SharedMemory(create=True, size=8 * total)
            self.owner = True
        else:
            self._shm = shared_memory.SharedMemory(name=name)
            self.owner = False
        self.name = self._shm.name
        data = np.ndarray((total,), np.float64, buffer=self._shm.buf)
        self.blocks: dict[str, SeqlockBlock] = {}
        offset = 0
        for key, length in layout.items():
            self.blocks[key] = SeqlockBlock(data[offset : offset + length + 2])
            offset += length + 2
            if self.owner:
                self.blocks[key].clear()
        self._data = data

    def __getitem__(self, key: str) -> SeqlockBlock:
        return self.blocks[key]

    def raw(self, key: str) -> np.ndarray:
        """The block's payload for a single writer streaming values (the latency ring)."""
        return self.blocks[key].payload

    def close(self) -> None:
        for block in self.blocks.values():
            block._bytes.release()
            block._view.release()
        self.blocks.clear()
        del self._data
        self._shm.close()
        if self.owner:
            self._shm.unlink()
