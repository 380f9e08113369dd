"""Fuzz targets of the Gocator parsers, control and data channel: any bytes give messages
or ``GocatorProtocolError`` (after which the driver reconnects with a fresh parser), and
valid messages after any garbage are decoded again within the parser's bound on a
message's length — a wrong length field never swallows the stream for longer."""

from __future__ import annotations

from drivers.gocator import protocol
from drivers.gocator.protocol import ControlParser, DataParser, GocatorProtocolError, Stamp
from tests.fuzz.common import held_bytes

CHUNK = 4 * 1024  # valid messages are fed in pieces of this size


def _resynchronises(new_parser, decode, good: bytes, found, garbage: bytes) -> None:
    parser = new_parser()
    for piece in (garbage[: len(garbage) // 2], garbage[len(garbage) // 2 :]):
        try:
            decode(parser, piece)
        except GocatorProtocolError:
            parser = new_parser()  # the driver reconnects
    chunk = good * (CHUNK // len(good) + 1)
    fed = 0
    for piece in _pieces(good, chunk):  # a few messages first: most inputs end there
        assert fed <= parser.limit + 2 * len(chunk), f"nothing decoded in {fed} bytes"
        try:
            if any(found(m) for m in decode(parser, piece)):
                return
        except GocatorProtocolError:
            parser = new_parser()
        fed += len(piece)
        assert held_bytes(parser) <= parser.limit + len(chunk), held_bytes(parser)


def _pieces(good: bytes, chunk: bytes):
    yield good
    yield good * 4
    while True:
        yield chunk


def data(data: bytes) -> None:
    marker = int.from_bytes(data[:4].ljust(4, b"\0"), "little")
    good = protocol.stamp_message(marker, 1234)
    _resynchronises(
        DataParser,
        DataParser.messages,
        good,
        lambda m: isinstance(m, Stamp) and m.frame == marker,
        data[4:],
    )


def control(data: bytes) -> None:
    marker = int.from_bytes(data[:2].ljust(2, b"\0"), "little")
    good = protocol.reply(marker, 1, b"fuzz")
    _resynchronises(
        ControlParser,
        ControlParser.replies,
        good,
        lambda r: r.code == marker and r.data == b"fuzz",
        data[2:],
    )
