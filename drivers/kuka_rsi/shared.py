"""Lock-free exchange between the daemon and the real-time link process: blocks of
float64 in shared memory, each written by one side only and guarded by a sequence counter
(a seqlock: odd while a write is in progress). Neither side ever waits for the other; a
reader that catches a write in progress simply reads again."""

from __future__ import annotations

from array import array
from collections.abc import Sequence
from multiprocessing import shared_memory
from typing import Any

import numpy as np


class SeqlockBlock:
    """Writes and ``values``/``sequence`` go through a memoryview of the same memory: plain
    Python floats, no numpy scalar per element (the link loop does this every 4 ms)."""

    def __init__(self, array: np.ndarray):
        self._array = array  # [sequence, payload…]
        self._view: Any = array.data  # the same doubles (typeshed types a view's items int)
        self.size = len(array) - 1

    def write(self, values: Sequence[float]) -> None:
        view = self._view
        sequence = view[0]
        view[0] = sequence + 1
        view[1 : 1 + len(values)] = array("d", values)
        view[0] = sequence + 2

    def read(self) -> np.ndarray:
        while True:
            before = self._array[0]
            if before % 2 == 0:
                payload = self._array[1:].copy()
                if self._array[0] == before:
                    return payload

    def snapshot(self) -> tuple[float, list[float]] | None:
        """The payload as Python floats with the sequence it was read at, or None while a
        write is in progress: a real-time reader must not spin on a writer that its own
        scheduler (or the writer's GIL) has paused halfway; it looks again next time."""
        view = self._view
        before = view[0]
        if before % 2 == 0:
            payload = view[1:].tolist()
            if view[0] == before:
                return before, payload
        return None

    @property
    def sequence(self) -> float:
        """Changes with every write: a reader that saw it unchanged has nothing new."""
        return float(self._view[0])

    @property
    def payload(self) -> np.ndarray:
        """The payload itself, for a single writer streaming values without the seqlock
        (the latency ring: readers take a count first, then the slots below it)."""
        return self._array[1:]


class SharedArea:
    """Named shared memory holding the blocks of a layout {name: length}."""

    def __init__(self, layout: dict[str, int], name: str | None = None):
        self.layout = layout
        total = sum(n + 1 for n in layout.values())
        if name is None:
            self._shm = shared_memory.SharedMemory(create=True, size=8 * total)
            self.owner = True
        else:
            self._shm = shared_memory.SharedMemory(name=name)
            self.owner = False
        self.name = self._shm.name
        data = np.ndarray((total,), np.float64, buffer=self._shm.buf)
        if self.owner:
            data[:] = 0.0
        self.blocks: dict[str, SeqlockBlock] = {}
        offset = 0
        for key, length in layout.items():
            self.blocks[key] = SeqlockBlock(data[offset : offset + length + 1])
            offset += length + 1
        self._data = data

    def __getitem__(self, key: str) -> SeqlockBlock:
        return self.blocks[key]

    def raw(self, key: str) -> np.ndarray:
        """The block's payload for a single writer streaming values (the latency ring)."""
        return self.blocks[key].payload

    def close(self) -> None:
        for block in self.blocks.values():
            block._view.release()
        self.blocks.clear()
        del self._data
        self._shm.close()
        if self.owner:
            self._shm.unlink()
