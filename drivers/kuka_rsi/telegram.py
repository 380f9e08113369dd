"""RSI telegrams, sans-IO: ``<Rob>`` bytes in, a typed robot state out; a correction in,
``<Sen>`` bytes out (docs/protocols/kuka-rsi.md).

Hostile input is refused before and by the XML parser: oversized documents, DTDs and
entities (refused like defusedxml does, by the expat handlers, and before that by a byte
check), documents nested deeper than a telegram ever is, binary junk. Expat is driven
directly, without ElementTree's tree builder: at 4 ms cycles the parse must be cheap.

Error types (the fuzz targets allow nothing else):
- ``parse_robot_telegram`` raises only ``TelegramError`` (the peer's fault), whatever the
  bytes: an unexpected exception inside the parser is turned into one, too.
- ``salvage_ipoc`` never raises; ``build_reply`` raises ``ValueError`` for misuse of the API.

What a telegram's values must be: integers (IPOC, Delay, digital IO) are ASCII digits only
("²" and other Unicode digits are refused, though ``str.isdigit`` and ``int`` accept some),
an IPOC at most 2**64, Delay and IO values 32-bit; numbers are plain ASCII decimals (no
``1_0``, no Unicode digits), finite and at most ``MAX_MAGNITUDE``. The document is read as
UTF-8 whatever its XML declaration says (telegrams are ASCII; an unknown declared encoding
must not reach Python's codec lookup).

Cost: the link answers every 4 ms and this parse was the largest part of its CPU (issue 23).
The numbers of one element are checked together: plain decimals (ASCII digits, sign, point,
no exponent, at most 40 characters) need no regex — ``float`` reads exactly them the same
way — and anything else goes through the per-value check, which also names the offender.
Values found good are remembered (a few dozen elements' worth), and so is the last good
telegram: a robot standing still sends the same bytes every cycle but for the IPOC's digits,
and such a repeat is recognised by comparing bytes (``_repeat_of_last``).
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from typing import Any, NoReturn
from xml.parsers import expat
from xml.sax.saxutils import escape

MAX_TELEGRAM = 64 * 1024  # bytes; real telegrams are well under 2 KiB
MAX_DEPTH = 3  # <Rob><Element><Child/></Element></Rob> at most
MAX_ELEMENTS = 256
MAX_IPOC = 2**64
MAX_INT = 2**32  # Delay and digital IO: KRL INT is 32 bit (sign allowed for IO)
MAX_MAGNITUDE = 1e7  # mm, degrees, any Tech value: 10 km is beyond every cell

CARTESIAN = ("X", "Y", "Z", "A", "B", "C")
AXES = ("A1", "A2", "A3", "A4", "A5", "A6")
EXTERNAL = ("E1", "E2", "E3", "E4", "E5", "E6")
POSE_ELEMENTS = {
    "RIst": CARTESIAN,
    "RSol": CARTESIAN,
    "AIPos": AXES,
    "ASPos": AXES,
    "EIPos": EXTERNAL,
    "ESPos": EXTERNAL,
    "MACur": AXES,
}
CORRECTION_ELEMENTS = {"RKorr": CARTESIAN, "AK": AXES, "AKorr": AXES}
_IPOC = re.compile(rb"<IPOC>\s*([0-9]{1,20})\s*</IPOC>")
_INTEGER = re.compile(r"[ \t\r\n]*([+-]?[0-9]{1,20})[ \t\r\n]*", re.ASCII)
_NUMBER = re.compile(
    r"[ \t\r\n]*([+-]?(?:[0-9]{1,40}(?:\.[0-9]{0,40})?|\.[0-9]{1,40})(?:[eE][+-]?[0-9]{1,4})?)"
    r"[ \t\r\n]*",
    re.ASCII,
)
# what is left of a plain decimal once these are deleted: nothing
_PLAIN_DECIMAL = str.maketrans("", "", "0123456789+-. \t\r\n")
# values of an element already read and found good: a robot standing still sends the same
# strings every cycle (bounded: emptied when full)
_FLOATS_SEEN: dict[tuple[str, ...], tuple[float, ...]] = {}
_FLOATS_KEPT = 64


class TelegramError(ValueError):
    """The robot (or whoever sent it) sent something that is not a usable telegram."""


@dataclass(frozen=True)
class RobotTelegram:
    """One ``<Rob>`` telegram. Poses are tuples in the element's axis order; an element the
    robot's SEND list does not contain is None. Everything else is kept by name."""

    ipoc: int
    type: str | None = None
    poses: dict[str, tuple[float, ...]] = field(default_factory=dict)  # "RIst" → (X, Y, Z, A, B, C)
    delay: int | None = None
    digital: dict[str, int] = field(default_factory=dict)  # "Digout.o1" → 1, "DiL" → 0
    tech: dict[str, float] = field(default_factory=dict)  # "Tech.C11" → 0.0
    other: dict[str, Any] = field(default_factory=dict)  # unknown elements: attributes or text

    def pose(self, name: str) -> tuple[float, ...] | None:
        return self.poses.get(name)


def parse_robot_telegram(data: bytes) -> RobotTelegram:
    """The telegram in ``data``; ``TelegramError`` (only) when it is not a usable one."""
    repeated = _repeat_of_last(data)
    if repeated is not None:
        return repeated
    try:
        telegram = _parse(data)
    except TelegramError:
        raise
    except Exception as exc:  # defence in depth: a parser bug must not end the link
        raise TelegramError(f"unreadable telegram ({type(exc).__name__}: {exc})") from None
    _remember(data, telegram)
    return telegram


# The last good telegram that ends in its IPOC, cut after "<IPOC>" (one tuple: one
# assignment replaces it whole). A robot standing still sends these bytes every cycle with
# nothing but the IPOC's digits changed: the same document, so the same telegram but for
# the IPOC — recognised by comparing bytes, without parsing again.
_IPOC_LAST = b"</IPOC></Rob>"
_last_good: tuple[bytes, RobotTelegram] | None = None


def _remember(data: bytes, telegram: RobotTelegram) -> None:
    global _last_good
    if type(data) is bytes and data.endswith(_IPOC_LAST):
        cut = data.rfind(b"<IPOC>") + len(b"<IPOC>")
        if cut >= len(b"<IPOC>") and data[cut : -len(_IPOC_LAST)].isdigit():
            _last_good = (data[:cut], telegram)


def _repeat_of_last(data: bytes) -> RobotTelegram | None:
    """The telegram when ``data`` is the last good one with other IPOC digits, else None.
    "<IPOC>" there is the start tag of the root's last child (``<`` cannot be in a value or
    a text of a document that parsed) and the digits are its whole text, so the document is
    as well-formed as before and reads the same but for the IPOC."""
    known = _last_good
    if known is None or type(data) is not bytes or len(data) > MAX_TELEGRAM:
        return None
    head, last = known
    if not (data.startswith(head) and data.endswith(_IPOC_LAST)):
        return None
    digits = data[len(head) : -len(_IPOC_LAST)]
    if not (0 < len(digits) <= 20 and digits.isdigit()):  # bytes.isdigit: ASCII only
        return None
    ipoc = int(digits)
    if ipoc > MAX_IPOC:
        return None  # the parse names the problem
    return RobotTelegram(
        ipoc,
        last.type,
        dict(last.poses),
        last.delay,
        dict(last.digital),
        dict(last.tech),
        dict(last.other),
    )


def _parse(data: bytes) -> RobotTelegram:
    if not isinstance(data, bytes | bytearray):
        raise TelegramError(f"a telegram is bytes, not {type(data).__name__}")
    if len(data) > MAX_TELEGRAM:
        raise TelegramError(f"telegram of {len(data)} bytes exceeds {MAX_TELEGRAM}")
    if b"<!" in data:  # DOCTYPE, ENTITY, CDATA, comments: never in a telegram
        raise TelegramError("DTDs, entities and comments are not allowed in a telegram")
    root_tag, root_attrs, children = _elements(data)
    if root_tag != "Rob":
        raise TelegramError(f"root element <{root_tag}>, expected <Rob>")
    kind = next((v for k, v in root_attrs.items() if k.lower() == "type"), None)
    ipoc = None
    poses, digital, tech, other = {}, {}, {}, {}
    delay = None
    for tag, attrs, text in children:
        if tag == "IPOC":
            ipoc = _integer(text, "IPOC", limit=MAX_IPOC)
        elif tag in POSE_ELEMENTS:
            axes = POSE_ELEMENTS[tag]
            values: Any = [attrs.get(axis) for axis in axes]
            pose = _floats(values) if len(attrs) == len(axes) else None
            if pose is None:  # other letter cases, extra or missing attributes, errors
                upper = {k.upper(): v for k, v in attrs.items()}
                pose = tuple(_number(upper, tag, axis) for axis in axes)
            poses[tag] = pose
        elif tag == "Delay":
            upper = {k.upper(): v for k, v in attrs.items()}
            if "D" not in upper:
                raise TelegramError("<Delay> lacks attribute D")
            delay = _integer(upper["D"], "Delay D")
        elif tag == "Tech":
            values = _floats(list(attrs.values()))
            if values is None:  # the per-value check names the offending one
                values = [_float(value, f"Tech {name}") for name, value in attrs.items()]
            for name, value in zip(attrs, values, strict=True):
                tech[f"Tech.{name}"] = value
        elif tag.startswith(("Dig", "Di", "Do")):
            if attrs:
                for name, value in attrs.items():
                    digital[f"{tag}.{name}"] = _whole(value, f"{tag} {name}")
            else:
                digital[tag] = _integer(text, tag, signed=True)
        else:
            other[tag] = dict(attrs) if attrs else text.strip()
    if ipoc is None:
        raise TelegramError("telegram without <IPOC>")
    return RobotTelegram(ipoc, kind, poses, delay, digital, tech, other)


def _refuse(*_args: object) -> NoReturn:
    raise TelegramError("DTDs and entities are not allowed in a telegram")


def _elements(data: bytes) -> tuple[str, dict[str, str], list[list[Any]]]:
    """(root tag, root attributes, [(tag, attributes, text) of each child]) by expat, with
    the protections defusedxml applies (no DTD, no entity declarations or references)."""
    # the encoding is forced: a declared one ("x") would otherwise be looked up by Python
    parser = expat.ParserCreate("utf-8")
    parser.StartDoctypeDeclHandler = _refuse
    parser.EntityDeclHandler = _refuse
    parser.UnparsedEntityDeclHandler = _refuse
    parser.ExternalEntityRefHandler = _refuse
    root: list[Any] = []
    children: list[list[Any]] = []
    depth = 0
    text: list[str] = []

    def start(tag: str, attrs: dict[str, str]) -> None:
        nonlocal depth
        depth += 1
        if depth > MAX_DEPTH:
            raise TelegramError(f"elements nested deeper than {MAX_DEPTH} levels")
        if depth == 1:
            root.extend((tag, attrs))
        elif depth == 2:
            if len(children) >= MAX_ELEMENTS:
                raise TelegramError(f"more than {MAX_ELEMENTS} elements")
            text.clear()
            children.append([tag, attrs, ""])

    def end(_tag: str) -> None:
        nonlocal depth
        if depth == 2:
            children[-1][2] = "".join(text)
        depth -= 1

    def characters(chunk: str) -> None:
        if depth == 2:
            text.append(chunk)

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = characters
    try:
        parser.Parse(data, True)
    except expat.ExpatError as exc:
        raise TelegramError(f"not well-formed XML: {exc}") from None
    if not root:
        raise TelegramError("no root element")
    return root[0], root[1], children


def salvage_ipoc(data: bytes) -> int | None:
    """The IPOC of a telegram that does not parse, if it has a readable one: the reply
    (holding still) must still go out, or the robot counts a lost cycle."""
    if len(data) > MAX_TELEGRAM:
        return None
    found = _IPOC.findall(data)
    if len(found) != 1 or int(found[0]) > MAX_IPOC:
        return None
    return int(found[0])


def _number(attrs: dict[str, str], tag: str, attribute: str) -> float:
    """The attribute (any letter case: Type/TYPE, d/D) as a finite number."""
    value = attrs.get(attribute.upper())
    if value is None:
        raise TelegramError(f"<{tag}> lacks attribute {attribute}")
    return _float(value, f"{tag} {attribute}")


def _floats(values: Sequence[Any]) -> tuple[float, ...] | None:
    """The values as numbers if every one is a plain decimal (see the module docstring)
    within ``MAX_MAGNITUDE``; None otherwise (missing ones too): the caller then checks them
    one by one. Plain decimals are all that ``_NUMBER`` takes without an exponent, and at
    most 40 characters cannot hold more digits than it allows."""
    if not values or None in values:
        return None
    key = tuple(values)
    known = _FLOATS_SEEN.get(key)
    if known is not None:
        return known
    if "".join(values).translate(_PLAIN_DECIMAL) or max(map(len, values)) > 40:
        return None
    try:
        numbers = tuple(map(float, values))
    except ValueError:  # "", "+", "1.2.3", "1 2": the per-value check says which
        return None
    if max(map(abs, numbers)) > MAX_MAGNITUDE:
        return None
    if len(_FLOATS_SEEN) >= _FLOATS_KEPT:
        _FLOATS_SEEN.clear()
    _FLOATS_SEEN[key] = numbers
    return numbers


def _float(text: str, where: str) -> float:
    """A plain ASCII decimal, finite and within ``MAX_MAGNITUDE`` (``float()`` alone would
    take "1_0", "١", "infinity" and 1e308)."""
    match = _NUMBER.fullmatch(text) if isinstance(text, str) else None
    if match is None:
        raise TelegramError(f"{where}: {_shown(text)} is not a number")
    value = float(match.group(1))
    if not math.isfinite(value) or abs(value) > MAX_MAGNITUDE:
        raise TelegramError(
            f"{where}: {_shown(text)} is not a finite number within ±{MAX_MAGNITUDE:g}"
        )
    return value


def _integer(text: str | None, where: str, *, signed: bool = False, limit: int = MAX_INT) -> int:
    """ASCII digits only: ``str.isdigit`` accepts "²", which ``int`` then refuses."""
    match = _INTEGER.fullmatch(text or "")
    value = int(match.group(1)) if match else None
    if value is None or value > limit or value < (-limit if signed else 0):
        kind = "an integer" if signed else "a non-negative integer"
        raise TelegramError(f"{where}: {_shown(text)} is not {kind} up to {limit}")
    return value


def _whole(text: str, where: str) -> int:
    """An IO attribute: a number with an integer value (some configs write 1.0), 32-bit."""
    value = _float(text, where)
    if not value.is_integer() or abs(value) > MAX_INT:
        raise TelegramError(f"{where}: {_shown(text)} is not an integer up to {MAX_INT}")
    return int(value)


def _shown(text: str | None) -> str:
    """The offending value for an error message, short (it goes into counters and logs)."""
    shown = repr(text)
    return shown if len(shown) <= 40 else shown[:37] + "..."


@functools.lru_cache(maxsize=16)
def _reply_template(sentype: str, element: str, decimals: int) -> tuple[str, str, int]:
    """The reply's fixed parts, checked once per combination: ``<Sen …>``, the correction
    element as a format string, and its number of values."""
    if element not in CORRECTION_ELEMENTS:
        raise ValueError(f"unknown correction element {element!r}")
    if not isinstance(sentype, str) or not re.fullmatch(r"[A-Za-z0-9_]{1,32}", sentype):
        raise ValueError(f"SENTYPE {sentype!r} is not a plain name")
    if not isinstance(decimals, int) or not 0 <= decimals <= 8:
        raise ValueError(f"decimals must be an integer 0 to 8, got {decimals!r}")
    axes = CORRECTION_ELEMENTS[element]
    values = " ".join(f'{a}="{{:.{decimals}f}}"' for a in axes)
    return f'<Sen Type="{sentype}">', f"<{element} {values} />", len(axes)


def _plain_ascii(text: str) -> str:
    """A message the robot's EStr can show: printable ASCII, anything else as '?' (the
    reply is ASCII; a daemon message with an umlaut must not end the link)."""
    return "".join(c if " " <= c <= "~" else "?" for c in text)


def build_reply(
    ipoc: int,
    correction: Collection[float],
    *,
    sentype: str = "ImFree",
    element: str = "RKorr",
    decimals: int = 4,
    digital_out: int | None = None,
    message: str | None = None,
    stop: bool = False,
    tech: dict[str, float] | None = None,
) -> bytes:
    """One ``<Sen>`` reply with the echoed IPOC and fixed-decimal numbers."""
    if not isinstance(ipoc, int) or ipoc < 0:
        raise ValueError(f"IPOC must be a non-negative integer, got {ipoc!r}")
    head, values, count = _reply_template(sentype, element, decimals)
    if len(correction) != count:
        raise ValueError(f"{element} needs {count} values, got {len(correction)}")
    parts = [head]
    if message is not None:
        parts.append(f"<EStr>{escape(_plain_ascii(message[:80]))}</EStr>")
    parts.append(values.format(*correction))
    if tech:
        parts.append(
            "<Tech " + " ".join(f'{k}="{v:.{decimals}f}"' for k, v in tech.items()) + " />"
        )
    if digital_out is not None:
        parts.append(f"<DiO>{int(digital_out)}</DiO>")
    if stop:
        parts.append("<Stop>1</Stop>")
    parts.append(f"<IPOC>{ipoc}</IPOC></Sen>")
    return "".join(parts).encode("ascii")
