"""The 3964R engine, sans-IO: the protocol document's vectors byte for byte, the awkward
bytes (DLE in data, BCC equal to DLE or NAK), the initialization conflict in both priority
orders, every kind of line fault, and arbitrary bytes."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.serial3964.engine import (
    DLE,
    MAX_BLOCK,
    NAK,
    STX,
    Engine3964,
    Lost,
    Received,
    SendFailed,
    Sent,
    Settings,
    frame,
)
from drivers.serial3964.telegrams import TelegramFormatError, decode_request

VECTORS = [
    (b"STATUS", "53 54 41 54 55 53 10 03 07"),
    (bytes.fromhex("EE0000"), "EE 00 00 10 03 FD"),
    (bytes.fromhex("011002"), "01 10 10 02 10 03 10"),
    (bytes.fromhex("1003"), "10 10 03 10 03 10"),
    (b"1.000000 2.500000 ", "31 2E 30 30 30 30 30 30 20 32 2E 35 30 30 30 30 30 20 10 03 15"),
    (b"G", "47 10 03 54"),
    (b"", "10 03 13"),
]


@pytest.mark.parametrize(("payload", "wire"), VECTORS)
def test_the_documents_vectors_byte_for_byte(payload, wire):
    assert frame(payload) == bytes.fromhex(wire)
    # and a receiver takes exactly these bytes, answering DLE twice
    receiver = Engine3964()
    assert receiver.receive(bytes([STX]), 0.0) == []
    assert receiver.data_to_send() == bytes([DLE])
    assert receiver.receive(bytes.fromhex(wire), 0.01) == [Received(payload)]
    assert receiver.data_to_send() == bytes([DLE])


def test_sender_steps_by_step():
    sender = Engine3964()
    sender.send(b"STATUS", 0.0)
    assert sender.data_to_send() == bytes([STX])
    sender.receive(bytes([DLE]), 0.01)
    assert sender.data_to_send() == frame(b"STATUS")
    assert sender.receive(bytes([DLE]), 0.02) == [Sent(b"STATUS")]
    assert not sender.busy


class Wire:
    """Two engines and a line between them, on a simulated clock. ``fault`` may change
    what crosses: it gets (bytes, direction) and returns the bytes that arrive."""

    def __init__(self, a: Settings, b: Settings, fault=None, delay: float = 0.001):
        self.a, self.b = Engine3964(a), Engine3964(b)
        self.fault = fault or (lambda data, direction: data)
        self.now, self.delay = 0.0, delay
        self.events = {"a": [], "b": []}

    def step(self) -> bool:
        moved = False
        for src, dst, name in ((self.a, self.b, "b"), (self.b, self.a, "a")):
            data = src.data_to_send()
            if data:
                moved = True
                for byte in self.fault(data, name):
                    self.now += self.delay
                    self.events[name] += dst.receive(bytes([byte]), self.now)
        return moved

    def run(self, limit: float = 600.0) -> None:
        while self.now < limit:
            if self.step():
                continue
            deadlines = [d for d in (self.a.next_deadline(), self.b.next_deadline()) if d]
            if not deadlines:
                if not (self.a.busy or self.b.busy):
                    return
                raise AssertionError("busy without a deadline: the engines would hang")
            self.now = max(self.now, min(deadlines))
            self.events["a"] += self.a.poll(self.now)
            self.events["b"] += self.b.poll(self.now)
        raise AssertionError("no end within the time limit")

    def received(self, name):
        return [e.payload for e in self.events[name] if isinstance(e, Received)]


LOW, HIGH = Settings(priority="low"), Settings(priority="high")


@pytest.mark.parametrize(
    "payload", [bytes.fromhex("011002"), b"1.000000 2.500000 ", b"\x10" * 20, bytes(range(256))]
)
def test_awkward_bytes_cross_the_line(payload):
    wire = Wire(LOW, HIGH)
    wire.a.send(payload, 0.0)
    wire.run()
    assert wire.received("b") == [payload]
    assert [type(e) for e in wire.events["a"]] == [Sent]


@pytest.mark.parametrize(("first", "second"), [(LOW, HIGH), (HIGH, LOW)])
def test_simultaneous_stx_low_priority_yields(first, second):
    wire = Wire(first, second)
    wire.a.send(b"from a", 0.0)
    wire.b.send(b"from b", 0.0)  # both STX at once
    wire.run()
    assert wire.received("b") == [b"from a"] and wire.received("a") == [b"from b"]
    low = wire.a if first.priority == "low" else wire.b
    high = wire.b if low is wire.a else wire.a
    assert low.counters.conflicts == 1 and high.counters.conflicts == 0
    # the high-priority block went first
    order = [e for e in wire.events["a" if low is wire.a else "b"]]
    assert isinstance(order[0], Received)


def test_no_answer_ends_in_a_reported_failure_after_the_connection_attempts():
    sender = Engine3964(Settings(connection_attempts=6))
    sender.send(b"HELLO 1", 0.0)
    now, events = 0.0, []
    while sender.busy:
        now = sender.next_deadline()
        events += sender.poll(now)
    assert [type(e) for e in events] == [SendFailed]
    assert "6 connection attempts" in events[0].reason
    assert sender.data_to_send() == bytes([STX] * 6 + [NAK])
    assert now == pytest.approx(6 * 2.0)


def test_a_wrong_bcc_is_refused_and_the_repeat_delivered():
    flipped = {"done": False}

    def corrupt_first_bcc(data, direction):
        if direction == "b" and len(data) > 3 and not flipped["done"]:
            flipped["done"] = True
            return data[:-1] + bytes([data[-1] ^ 0x01])
        return data

    wire = Wire(LOW, HIGH, corrupt_first_bcc)
    wire.a.send(b"TRAIN 1 2 3 4 5 6", 0.0)
    wire.run()
    assert wire.received("b") == [b"TRAIN 1 2 3 4 5 6"]
    assert wire.b.counters.bcc_errors == 1 and wire.a.counters.retries == 1


def test_slow_characters_past_zvz_and_an_unfinished_block():
    receiver = Engine3964()
    receiver.receive(bytes([STX]), 0.0)
    receiver.receive(b"AB", 0.1)
    assert receiver.poll(0.1 + 0.2) == []
    receiver.poll(0.1 + 0.221)  # ZVZ: answer NAK, wait for a repeat
    assert receiver.data_to_send().endswith(bytes([NAK]))
    assert receiver.poll(0.4 + 4.0) == [Lost("no repeat within the block wait time")]
    # junk while idle: NAK once the line is quiet, then business as usual
    receiver.receive(b"xyz", 10.0)
    receiver.poll(10.3)
    assert receiver.data_to_send() == bytes([NAK])
    receiver.receive(bytes([STX]), 11.0)
    assert receiver.receive(frame(b"ok"), 11.01) == [Received(b"ok")]


def test_a_lost_final_dle_does_not_deliver_twice():
    dropped = {"done": False}

    def drop_first_ack(data, direction):
        if (
            direction == "a"
            and data == bytes([DLE])
            and wire.b.counters.blocks_received == 1
            and not dropped["done"]
        ):
            dropped["done"] = True
            return b""
        return data

    wire = Wire(LOW, HIGH, drop_first_ack)
    wire.a.send(b"CORR 0 0 0 0 0 0", 0.0)
    wire.run()
    assert wire.received("b") == [b"CORR 0 0 0 0 0 0"]
    assert wire.b.counters.repeats_dropped == 1 and [type(e) for e in wire.events["a"]] == [Sent]


def _noisy(seed: int, rate: float):
    rng = random.Random(seed)

    def fault(data, direction):
        out = bytearray()
        for byte in data:
            roll = rng.random()
            if roll < rate:  # a flipped bit
                out.append(byte ^ (1 << rng.randrange(8)))
            elif roll < 2 * rate:  # a lost byte
                continue
            elif roll < 3 * rate:  # an extra character
                out += bytes([byte, rng.randrange(256)])
            else:
                out.append(byte)
        return bytes(out)

    return fault


@pytest.mark.parametrize("rate", [0.0, 0.002, 0.01])
@pytest.mark.parametrize("seed", range(8))
def test_request_response_over_a_noisy_line_is_exactly_once_and_in_order(seed, rate):
    """A robot-like exchange: A sends a request, B answers, A sends the next one. Every
    block arrives once and in order, or its sender is told it failed; nothing hangs.
    (An 8-bit XOR cannot catch every multi-byte error: a block that slips through garbled
    must then fail the telegram layer's syntax check.)"""
    wire = Wire(
        Settings(priority="low", qvz=0.2, zvz=0.05, block_wait=0.4),
        Settings(priority="high", qvz=0.2, zvz=0.05, block_wait=0.4),
        _noisy(seed, rate),
    )
    requests = [f"TRAIN {i} 0 0 0 0 0".encode() for i in range(40)]
    answered = []
    for request in requests:
        wire.a.send(request, wire.now)
        wire.run(limit=wire.now + 120)
        outcome = [e for e in wire.events["a"] if isinstance(e, Sent | SendFailed)][-1]
        if isinstance(outcome, SendFailed):
            continue
        got = wire.received("b")[-1]
        wire.b.taken()
        wire.b.send(b"MOVE" + got[5:], wire.now)
        wire.run(limit=wire.now + 120)
        replies = wire.received("a")
        if replies and replies[-1] == b"MOVE" + got[5:]:
            answered.append(request)
            wire.a.taken()
    delivered = wire.received("b")
    intact = [d for d in delivered if d in requests]
    assert len(intact) == len(set(intact)), "a block arrived twice"
    assert intact == [r for r in requests if r in intact], "out of order"
    for garbled in (d for d in delivered if d not in requests):
        with pytest.raises(TelegramFormatError):
            decode_request(garbled)
    if rate == 0:
        assert answered == requests
    else:
        assert len(answered) >= 0.8 * len(requests)


@given(st.lists(st.tuples(st.binary(max_size=30), st.floats(0, 1)), max_size=40))
@settings(max_examples=200)
def test_the_receiver_survives_any_bytes_at_any_time(chunks):
    engine = Engine3964()
    now = 0.0
    for data, pause in chunks:
        now += pause
        engine.poll(now)
        engine.receive(data, now)
        engine.data_to_send()
    # and it still takes a good block afterwards
    now += 10
    engine.poll(now)
    now += 10
    engine.poll(now)
    engine.receive(bytes([STX]), now)
    assert engine.receive(frame(b"still here"), now + 0.01) == [Received(b"still here")]


# -- bounds (issue 17: doubled DLEs skipped the block-length check) --------------------------


@pytest.mark.parametrize(
    "payload",
    [
        bytes(range(256)) * 7 + bytes(208),  # 2000 bytes, seven DLEs per 256
        b"\x10" * 2000,  # every byte doubled on the wire
        b"\x10" * (MAX_BLOCK + 1),
        b"x" * MAX_BLOCK + b"\x10",
    ],
)
def test_a_block_longer_than_the_maximum_is_refused_whatever_its_bytes(payload):
    receiver = Engine3964()
    receiver.receive(bytes([STX]), 0.0)
    assert receiver.data_to_send() == bytes([DLE])
    assert receiver.receive(frame(payload), 0.01) == []
    assert NAK in receiver.data_to_send() and receiver.counters.naks_sent >= 1
    assert len(receiver._buffer) <= MAX_BLOCK and len(receiver._wire) <= 2 * MAX_BLOCK + 3
    # the line recovers: the partner's repeat of a good block is taken
    receiver.poll(10.0)
    receiver.receive(bytes([STX]), 20.0)
    assert receiver.receive(frame(b"ok"), 20.01) == [Received(b"ok")]


def test_a_block_of_exactly_the_maximum_is_delivered_even_all_dles():
    receiver = Engine3964()
    receiver.receive(bytes([STX]), 0.0)
    assert receiver.receive(frame(b"\x10" * MAX_BLOCK), 0.01) == [Received(b"\x10" * MAX_BLOCK)]


def test_two_megabytes_of_dle_dle_never_fill_a_buffer():
    receiver = Engine3964()
    receiver.receive(bytes([STX]), 0.0)
    assert receiver.data_to_send() == bytes([DLE])
    flood = b"\x10" * 4096
    for k in range(512):  # 2 MiB
        assert receiver.receive(flood, 0.001 * k) == []
        assert len(receiver._buffer) <= MAX_BLOCK and len(receiver._wire) <= 2 * MAX_BLOCK + 3
        assert receiver.data_to_send() in (b"", bytes([NAK]))  # one NAK, then quiet
    assert receiver.counters.blocks_received == 0 and receiver.counters.naks_sent == 1


@given(
    st.lists(st.binary(max_size=600).map(lambda b: b.replace(b"\x00", b"\x10")), max_size=12),
    st.booleans(),
)
@settings(max_examples=200)
def test_no_block_beyond_the_maximum_is_ever_delivered(chunks, start):
    """DLE-heavy bytes (every zero made a DLE), with or without an STX first."""
    engine = Engine3964()
    now = 0.0
    if start:
        engine.receive(bytes([STX]), now)
    for data in chunks:
        now += 0.01
        for event in engine.receive(data, now) + engine.poll(now):
            if isinstance(event, Received):
                assert len(event.payload) <= MAX_BLOCK
        assert len(engine._buffer) <= MAX_BLOCK and len(engine._wire) <= 2 * MAX_BLOCK + 3
        engine.data_to_send()
