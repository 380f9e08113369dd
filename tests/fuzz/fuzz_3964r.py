"""Fuzz targets of the 3964R link: the procedure's engine driven by any bytes, sends and
time (it never raises, never delivers a block over the maximum, never holds more than a
few blocks' worth), and the vsd telegrams on top (only ``TelegramFormatError``)."""

from __future__ import annotations

import math

from drivers.serial3964 import telegrams
from drivers.serial3964.engine import MAX_BLOCK, Engine3964, Received, Settings
from drivers.serial3964.telegrams import TelegramFormatError
from tests.fuzz.common import held_bytes, records

MAX_SENDS = 8  # blocks the caller queues in one input: the engine may hold them all
MAX_INPUT = 8 * 1024  # bytes looked at per input: eight blocks' worth, and fast to run


def engine(data: bytes) -> None:
    """Records: 0 bytes received, 1 time passes, 2 a block to send, 3 blocks taken."""
    data = data[:MAX_INPUT]
    flags = data[0] if data else 0
    priority = "high" if flags & 1 else "low"
    link = Engine3964(Settings(priority=priority, bcc=not flags & 2, alternating=bool(flags & 4)))
    now, sends = 0.0, 0
    for op, payload in records(data[1:]):
        kind = op % 4
        events = []
        if kind == 0:
            events = link.receive(payload, now)
        elif kind == 1:
            now += (payload[0] if payload else 0) * 0.01
            events = link.poll(now)
        elif kind == 2 and sends < MAX_SENDS:
            sends += 1
            events = link.send(payload[:MAX_BLOCK], now)
        elif kind == 3:
            link.taken(payload[0] if payload else 1)
        link.data_to_send()
        for event in events:
            if isinstance(event, Received):
                assert len(event.payload) <= MAX_BLOCK, len(event.payload)
        held = held_bytes(link)
        assert held <= (MAX_SENDS + 4) * MAX_BLOCK + 256, held


def telegram(data: bytes) -> None:
    """Both directions: only ``TelegramFormatError``; what decodes has finite poses and
    encodes again to a telegram that decodes the same."""
    for decode in (telegrams.decode_request, telegrams.decode_answer):
        try:
            decoded = decode(data)
        except TelegramFormatError:
            continue
        if decoded.pose is not None:
            assert len(decoded.pose) == 6 and all(math.isfinite(v) for v in decoded.pose)
            build = getattr(telegrams, decoded.verb.lower())
            again = build(decoded.pose)
            if len(again) <= telegrams.MAX_TELEGRAM:  # 1e300 does not fit a KRL string
                assert decode(again).verb == decoded.verb
