"""The few GenICam features a camera driver needs, resolved from the device's XML.

Supported nodes: Integer (pValue or constant Value), IntReg / MaskedIntReg (Address,
Length, Endianess), Command (pValue, CommandValue), Enumeration (pValue, EnumEntry Value).
Float, SwissKnife, Converter and selectors are not evaluated: a feature built on them is
reported as unsupported rather than guessed. The XML is parsed with defusedxml (no DTDs,
no entities). This resolver is the fallback of ``drivers.gige.genapi`` (the EMVA reference
GenApi), used when the ``genicam`` package cannot load a file.

Errors: ``parse_url``, ``unpack``, ``GenICam(...)`` and every lookup raise only
``GenICamError`` (a ``drivers.sensor.DriverError`` and a ``ValueError``), on any input: a
file that does not parse, a zip that is not one, is empty or inflates past ``MAX_INFLATED``,
a number that is not one.
"""

from __future__ import annotations

import io
import re
import zipfile
import zlib
from dataclasses import dataclass
from typing import cast
from xml.etree.ElementTree import Element, ParseError

from defusedxml import DefusedXmlException
from defusedxml.ElementTree import fromstring

from drivers.sensor import DriverError

_LOCAL = re.compile(r"^local:(?:///)?([^;]+);(?:0x)?([0-9a-f]+);(?:0x)?([0-9a-f]+)$", re.I)


MAX_INFLATED = 32 * 1024 * 1024  # bytes: GenICam files of real cameras are under 2 MiB


class GenICamError(DriverError, ValueError):
    """The XML does not parse, lacks the feature, or builds it from nodes we do not
    evaluate."""


@dataclass(frozen=True)
class Register:
    address: int
    length: int
    big_endian: bool
    access: str


def parse_url(url: str) -> tuple[str, int, int]:
    """``Local:name;ADDR;SIZE`` (hex) → (name, address, size)."""
    match = _LOCAL.match(url.strip().rstrip("\0"))
    if not match:
        raise GenICamError(f"unsupported XML URL {url!r} (only Local: is read)")
    return match.group(1), int(match.group(2), 16), int(match.group(3), 16)


def unpack(name: str, data: bytes) -> str:
    """The XML text of a download: a .zip's first file, or the data itself."""
    if name.lower().endswith(".zip"):
        data = _inflate(name, data)
    return data.rstrip(b"\0").decode("utf-8", errors="replace")


def _inflate(name: str, data: bytes) -> bytes:
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            members = archive.infolist()
            if not members:
                raise GenICamError(f"{name}: the zip is empty")
            # the sizes in the directory may lie: read in pieces and stop at the bound
            with archive.open(members[0]) as member:
                out = member.read(MAX_INFLATED + 1)
    except GenICamError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, OSError) as exc:
        raise GenICamError(f"{name}: not a readable zip ({exc})") from None
    except (ValueError, EOFError, RuntimeError, zlib.error) as exc:  # corrupt, encrypted
        raise GenICamError(f"{name}: not a readable zip ({exc})") from None
    if len(out) > MAX_INFLATED:
        raise GenICamError(f"{name}: inflates to more than {MAX_INFLATED} bytes")
    return out


def number(text: str | None, where: str, default: int | None = None) -> int:
    """An integer of the XML (decimal or 0x hex), or ``GenICamError`` naming the node."""
    if text is None:
        if default is None:
            raise GenICamError(f"{where}: missing")
        return default
    try:
        return int(text, 0)
    except ValueError:
        raise GenICamError(f"{where}: {text[:40]!r} is not an integer") from None


def parse_xml(xml: str | bytes) -> Element:
    """The root element of a GenICam file, parsed without DTDs or entities."""
    try:
        root = fromstring(xml.encode() if isinstance(xml, str) else xml, forbid_dtd=True)
    except (ParseError, DefusedXmlException, ValueError, LookupError) as exc:
        raise GenICamError(f"the camera's GenICam XML does not parse: {exc}") from None
    return cast(Element, root)  # defusedxml is untyped; its elements are the stdlib's


class GenICam:
    def __init__(self, xml: str):
        root = parse_xml(xml)
        self._nodes: dict[str, Element] = {}
        for element in root.iter():
            name = element.get("Name")
            # enum entries share names with features (TriggerSelector's AcquisitionStart)
            if name is not None and self._kind(element) != "EnumEntry":
                self._nodes.setdefault(name, element)

    def _node(self, name: str) -> Element:
        try:
            return self._nodes[name]
        except KeyError:
            raise GenICamError(f"the camera's XML has no feature {name!r}") from None

    @staticmethod
    def _kind(element: Element) -> str:
        return element.tag.rsplit("}", 1)[-1]

    @staticmethod
    def _child(element: Element, tag: str) -> str | None:
        for child in element:
            if child.tag.rsplit("}", 1)[-1] == tag:
                return (child.text or "").strip()
        return None

    def register(self, name: str) -> Register:
        """The register behind a feature, following pValue links."""
        element, seen = self._node(name), set[str]()
        while self._kind(element) not in ("IntReg", "MaskedIntReg", "StringReg"):
            pointer = self._child(element, "pValue")
            if pointer is None or pointer in seen:
                raise GenICamError(
                    f"feature {name!r} is a {self._kind(element)} without a register we can follow"
                )
            seen.add(pointer)
            element = self._node(pointer)
        address = self._child(element, "Address")
        if address is None:
            raise GenICamError(f"feature {name!r}: register without a fixed Address")
        where = f"feature {name!r} register {element.get('Name')!r}"
        return Register(
            number(address, f"{where} Address"),
            number(self._child(element, "Length"), f"{where} Length", 4),
            (self._child(element, "Endianess") or "BigEndian") == "BigEndian",
            self._child(element, "AccessMode") or "RW",
        )

    def constant(self, name: str) -> int | None:
        value = self._child(self._node(name), "Value")
        return None if value is None else number(value, f"{name} Value")

    def command(self, name: str) -> tuple[Register, int]:
        element = self._node(name)
        if self._kind(element) != "Command":
            raise GenICamError(f"{name!r} is not a command")
        return self.register(name), number(
            self._child(element, "CommandValue"), f"{name} CommandValue", 1
        )

    def enum_entries(self, name: str) -> dict[str, int]:
        element = self._node(name)
        entries: dict[str, int] = {}
        for child in element:
            if self._kind(child) == "EnumEntry":
                entry = child.get("Name")
                value = number(self._child(child, "Value"), f"{name} entry {entry}")
                if entry is not None:  # a nameless entry cannot be chosen by name
                    entries[entry] = value
        return entries
