"""The shared memory between the daemon and the RSI link process: whatever part of a write
another core sees, a reader gets either the old values at the old sequence, the new values
at the new one, or nothing (it looks again). Python has no memory barriers, so on a weakly
ordered CPU the reader can see any subset of the writer's stores."""

from __future__ import annotations

import threading

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.kuka_rsi.shared import SharedArea

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@st.composite
def writes_seen_in_part(draw):
    size = draw(st.integers(1, 14))
    old = draw(st.lists(finite, min_size=size, max_size=size))
    new = draw(st.lists(finite, min_size=size, max_size=size))
    writes_before = draw(st.integers(0, 3))
    return size, old, new, writes_before, draw(st.randoms(use_true_random=False))


@given(writes_seen_in_part())
@settings(max_examples=400, deadline=None)
def test_a_reader_never_takes_a_mix_of_two_writes(case):
    size, old, new, writes_before, rng = case
    area = SharedArea({"before": size, "after": size})
    try:
        before, after = area["before"], area["after"]
        for _ in range(writes_before):
            before.write([0.5] * size)
        before.write(old)
        after._array[:] = before._array  # the same block, one write further
        after.write(new)
        old_sequence, new_sequence = before.sequence, after.sequence
        # what another core may see: every slot old or new, the sequence at any of the
        # three values the writer stores in it
        seen = np.where(
            [rng.random() < 0.5 for _ in range(len(before._array))],
            after._array,
            before._array,
        )
        seen[0] = rng.choice([old_sequence, old_sequence + 1, new_sequence])
        before._array[:] = seen
        snapshot = before.snapshot()
        if snapshot is not None:
            sequence, values = snapshot
            assert (sequence, values) in ((old_sequence, old), (new_sequence, new))
    finally:
        area.close()


def test_a_block_never_written_reads_as_zeros_on_both_sides():
    area = SharedArea({"state": 5, "command": 3})
    try:
        attached = SharedArea(area.layout, area.name)
        try:
            assert attached["state"].snapshot() == (0.0, [0.0] * 5)
            assert list(attached["command"].read()) == [0.0] * 3
            area["state"].write([1.0, 2.0, 3.0, 4.0, 5.0])
            assert attached["state"].snapshot() == (2.0, [1.0, 2.0, 3.0, 4.0, 5.0])
            area["state"].write([9.0])  # a short write leaves the rest as it was
            assert attached["state"].snapshot()[1] == [9.0, 2.0, 3.0, 4.0, 5.0]
        finally:
            attached.close()
    finally:
        area.close()


def test_a_writer_that_died_halfway_does_not_stop_the_reader():
    """The link process killed between two stores leaves its block odd for good: the
    daemon's read gives the last state it read whole (whose last telegram then ages until
    the link counts as lost) instead of spinning for ever."""
    area = SharedArea({"state": 3})
    try:
        block = area["state"]
        block.write([1.0, 2.0, 3.0])
        assert list(block.read()) == [1.0, 2.0, 3.0]
        block._view[0] += 1  # the writer's first store, and no other
        block._view[1] = 7.0
        got: list = []
        reader = threading.Thread(target=lambda: got.append(list(block.read())), daemon=True)
        reader.start()
        reader.join(timeout=30)  # bounded by the tries, not by time: 30 s is only the guard
        assert not reader.is_alive(), "read() spins on a block a dead writer left odd"
        assert got == [[1.0, 2.0, 3.0]]
        block.write([4.0, 5.0, 6.0])  # a writer after it starts from an even sequence again
        assert list(block.read()) == [4.0, 5.0, 6.0]
    finally:
        area.close()
