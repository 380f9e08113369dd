"""The vsd telegram layer over 3964R (docs/protocols/3964r.md): one ASCII telegram per
block, a verb and space-separated fields, poses as six decimal numbers X Y Z A B C.

``decode_request`` / ``decode_answer`` raise ``TelegramFormatError`` (only) with a reason;
the daemon answers a bad request with ``FAIL BADMSG <reason>``. Pose numbers must be finite
plain decimals (ASCII digits, an optional exponent) and at most ``MAX_POSE`` (mm, degrees:
an offset from the working point); the builders raise ``ValueError`` for misuse.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass

PROTOCOL_VERSION = 1
MAX_TELEGRAM = 200  # characters; a KRL string of CHAR[200]
MAX_POSE = 1e5  # mm, degrees: an offset of 100 m is beyond every cell
_CODE = re.compile(r"[A-Z][A-Z0-9_]{0,15}")
_POSITION = re.compile(r"[1-9][0-9]{0,2}")
_WORD = re.compile(r"[A-Za-z0-9_.\-]{1,32}")
# what KRL's %f writes (float() alone would also take "1_0", "nan" and "infinity")
_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]{1,3})?")
REQUESTS = ("HELLO", "TRAIN", "CORR", "NOMINAL", "ABORT")
ANSWERS = ("READY", "MOVE", "DONE", "FAIL", "OK")


class TelegramFormatError(ValueError):
    """A telegram that is not one of ours; the message says why (fits a FAIL text)."""


@dataclass(frozen=True)
class Telegram:
    verb: str
    pose: tuple[float, ...] | None = None  # six numbers for TRAIN, CORR, NOMINAL, MOVE, DONE
    word: str | None = None  # HELLO version, READY state, ABORT/FAIL code
    text: str = ""  # FAIL text
    position: int | None = None  # TRAIN, CORR: the position's number (None: not sent)


def _pose(fields: list[str], verb: str) -> tuple[float, ...]:
    if len(fields) != 6:
        raise TelegramFormatError(f"{verb} needs 6 numbers X Y Z A B C, got {len(fields)}")
    values = []
    for name, text in zip("XYZABC", fields, strict=True):
        if not _NUMBER.fullmatch(text):
            raise TelegramFormatError(f"{verb} {name}={text!r} is not a number")
        value = float(text)
        if not math.isfinite(value) or abs(value) > MAX_POSE:
            raise TelegramFormatError(f"{verb} {name}={text!r} is not finite within ±{MAX_POSE:g}")
        values.append(value)
    return tuple(values)


def _split(data: bytes) -> list[str]:
    if len(data) > MAX_TELEGRAM:
        raise TelegramFormatError(f"{len(data)} characters, more than {MAX_TELEGRAM}")
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        raise TelegramFormatError("not ASCII") from None
    if any(not (32 <= ord(c) < 127) for c in text):
        raise TelegramFormatError("control characters in the telegram")
    fields = text.split()
    if not fields:
        raise TelegramFormatError("empty telegram")
    return fields


def decode_request(data: bytes) -> Telegram:
    """A telegram from the robot."""
    verb, *rest = _split(data)
    if verb == "HELLO":
        if len(rest) != 1 or not rest[0].isdigit():
            raise TelegramFormatError("HELLO needs the protocol version, a whole number")
        return Telegram("HELLO", word=rest[0])
    if verb in ("TRAIN", "CORR", "NOMINAL"):
        position = None
        if len(rest) == 7:  # a seventh field: the position (older programs send none)
            if not _POSITION.fullmatch(rest[6]):
                raise TelegramFormatError(f"{verb} position {rest[6][:16]!r} is not 1-999")
            position = int(rest.pop())
        return Telegram(verb, pose=_pose(rest, verb), position=position)
    if verb == "ABORT":
        if len(rest) != 1 or not _CODE.fullmatch(rest[0]):
            raise TelegramFormatError("ABORT needs one upper-case code")
        return Telegram("ABORT", word=rest[0])
    raise TelegramFormatError(f"unknown verb {verb[:16]!r}; expected one of {', '.join(REQUESTS)}")


def decode_answer(data: bytes) -> Telegram:
    """A telegram from the PC (the robot side's view; the simulator and tests use it)."""
    verb, *rest = _split(data)
    if verb in ("MOVE", "DONE"):
        return Telegram(verb, pose=_pose(rest, verb))
    if verb == "READY":
        if len(rest) != 1 or not _WORD.fullmatch(rest[0]):
            raise TelegramFormatError("READY needs one state word")
        return Telegram("READY", word=rest[0])
    if verb == "FAIL":
        if not rest or not _CODE.fullmatch(rest[0]):
            raise TelegramFormatError("FAIL needs an upper-case code")
        return Telegram("FAIL", word=rest[0], text=" ".join(rest[1:]))
    if verb == "OK" and not rest:
        return Telegram("OK")
    raise TelegramFormatError(f"unknown answer {verb[:16]!r}; expected one of {', '.join(ANSWERS)}")


def _numbers(pose: Iterable[float]) -> str:
    values = [float(v) for v in pose]
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"a pose is six finite numbers, got {pose!r}")
    return " ".join(f"{v:.4f}" for v in values)


def hello(version: int = PROTOCOL_VERSION) -> bytes:
    return f"HELLO {int(version)}".encode()


def _position(position: int | None) -> str:
    if position is None:
        return ""
    if not (isinstance(position, int) and 1 <= position <= 999):
        raise ValueError(f"a position is a whole number 1-999, not {position!r}")
    return f" {position}"


def train(pose: Iterable[float], position: int | None = None) -> bytes:
    return f"TRAIN {_numbers(pose)}{_position(position)}".encode()


def corr(pose: Iterable[float], position: int | None = None) -> bytes:
    return f"CORR {_numbers(pose)}{_position(position)}".encode()


def nominal(pose: Iterable[float], position: int | None = None) -> bytes:
    return f"NOMINAL {_numbers(pose)}{_position(position)}".encode()


def abort(code: str) -> bytes:
    if not _CODE.fullmatch(code):
        raise ValueError(f"an ABORT code is an upper-case word, not {code!r}")
    return f"ABORT {code}".encode()


def ready(state: str) -> bytes:
    if not _WORD.fullmatch(state):
        raise ValueError(f"a READY state is one word, not {state!r}")
    return f"READY {state}".encode()


def move(pose: Iterable[float]) -> bytes:
    return f"MOVE {_numbers(pose)}".encode()


def done(pose: Iterable[float]) -> bytes:
    return f"DONE {_numbers(pose)}".encode()


def ok() -> bytes:
    return b"OK"


def fail(code: str, text: str = "") -> bytes:
    if not _CODE.fullmatch(code):
        raise ValueError(f"a FAIL code is an upper-case word, not {code!r}")
    clean = "".join(c if 32 <= ord(c) < 127 else "?" for c in text)
    out = f"FAIL {code} {clean}".strip()
    return out[:MAX_TELEGRAM].encode("ascii")
