"""Fuzz targets of both optoNCDT decoders: any bytes decode to values in range and replies,
and a value sent after any garbage is decoded: the decoder resynchronises within one value."""

from __future__ import annotations

from drivers.optoncdt.protocol import (
    Ild1320Decoder,
    Ild1402Decoder,
    ild1320_encode,
    ild1402_encode,
)
from tests.fuzz.common import held_bytes

VALUES_AFTER = 3  # good values sent after the garbage; all but the first must come out
MAX_HELD = 8 * 1024


def _resynchronises(decoder, encode, bits: int, data: bytes) -> None:
    marker = int.from_bytes(data[:3].ljust(3, b"\0"), "little") % (1 << bits)
    garbage = data[3:]
    cut = len(garbage) // 2
    values = []
    for piece in (garbage[:cut], garbage[cut:]):
        decoded, _replies = decoder.feed(piece)
        values += decoded
    assert all(0 <= v < 1 << bits for v in values), values
    after = []
    for _ in range(VALUES_AFTER):
        decoded, _replies = decoder.feed(encode(marker))
        after += decoded
    assert after[-(VALUES_AFTER - 1) :] == [marker] * (VALUES_AFTER - 1), (marker, after)
    assert held_bytes(decoder) <= MAX_HELD, held_bytes(decoder)


def ild1402(data: bytes) -> None:
    _resynchronises(Ild1402Decoder(), ild1402_encode, 14, data)


def ild1320(data: bytes) -> None:
    _resynchronises(Ild1320Decoder(), ild1320_encode, 18, data)
