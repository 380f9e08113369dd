"""GenICam features through the EMVA reference GenApi (the ``genicam`` package): the
camera's XML in GenApi's ``NodeMap``, with our GVCP client as its port. GenApi evaluates
everything a real camera's XML uses (SwissKnife and IntSwissKnife formulas, Converter,
MaskedIntReg, selectors, pValue/pIndex indirection, StructReg, pIsAvailable …) and checks
limits and increments before anything is written.

GenApi calls the port synchronously. ``Features`` is therefore used from one worker thread
(``camera.GigECamera`` runs it in an executor), and the port hands each access to the
event loop that owns the GVCP socket and waits for the answer: control privilege and
heartbeat stay on one socket.

A file is loaded here only after it loaded in a child process without crashing it
(``drivers.gige.genapi_probe``): the XML comes from the network, GenApi is C++.

Errors: every method raises only ``GenICamError`` (a ``DriverError``): an XML GenApi cannot
load, a feature that does not exist or is not of the right kind, a value outside the
feature's limits or increment, and a GVCP failure underneath (its message included).
``available()`` says whether the ``genicam`` package can be imported at all.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Callable
from typing import Any, TypeAlias, TypeVar

from drivers.gige.genapi_check import check
from drivers.gige.genapi_probe import probe
from drivers.gige.genicam import GenICamError

try:
    from genicam import genapi
except ImportError:  # pragma: no cover - the package is a dependency; a broken wheel
    genapi = None

ReadFn = Callable[[int, int], bytes]  # (address, length) → exactly length bytes
WriteFn = Callable[[int, bytes], None]
# genicam ships no type information: its node objects (INode, IInteger …) are Any to mypy.
# What we rely on is checked (get_int); get() gives object; limits() states GenApi's types.
Node: TypeAlias = Any
T = TypeVar("T")


def available() -> bool:
    return genapi is not None


# GenApi's port base class, or object without the package: not a static type for mypy
class _Port(genapi.AbstractPort if genapi is not None else object):  # type: ignore[misc]
    """GenApi's view of the device: bytes by address, read and written through GVCP.
    A failure underneath is kept (GenApi turns it into its own exception on the way
    up) so that the caller gets the transport's own message."""

    def __init__(self, read: ReadFn, write: WriteFn) -> None:
        super().__init__()
        self._read, self._write = read, write
        self.failure: Exception | None = None

    def get_access_mode(self) -> object:  # an EAccessMode
        return genapi.EAccessMode.RW

    def read(self, address: int, length: int) -> bytes:
        try:
            data = self._read(address, length)
        except Exception as exc:
            self.failure = exc
            raise
        if len(data) != length:
            self.failure = GenICamError(f"read of {length} bytes at {address:#x} gave {len(data)}")
            raise self.failure
        return data

    def write(self, address: int, value: bytes) -> None:
        try:
            self._write(address, bytes(value))
        except Exception as exc:
            self.failure = exc
            raise


class Features:
    """Features by name, evaluated by GenApi over a port."""

    def __init__(self, xml: str, read: ReadFn, write: WriteFn, port_name: str = "Device") -> None:
        if genapi is None:
            raise GenICamError("the genicam package (EMVA GenApi) is not installed")
        check(xml)  # what GenApi is known to crash on, with a clear message
        probe(xml)  # and what nobody knows yet: in a child process first
        self._map = genapi.NodeMap()
        try:
            self._map.load_xml_from_string(xml)
        except (genapi.GenericException, RuntimeError, ValueError) as exc:
            raise GenICamError(f"GenApi cannot load the camera's XML: {_short(exc)}") from None
        self._port = _Port(read, write)
        try:
            self._map.connect(self._port, port_name)
        except genapi.GenericException as exc:
            raise GenICamError(f"the XML has no port {port_name!r}: {_short(exc)}") from None

    def _node(self, name: str) -> Node:
        try:
            return self._map.get_node(name)
        except genapi.GenericException:
            raise GenICamError(f"the camera's XML has no feature {name!r}") from None

    def _call(self, name: str, what: str, action: Callable[[], T]) -> T:
        self._port.failure = None
        try:
            return action()
        except genapi.GenericException as exc:
            failure = self._port.failure
            if failure is not None:
                raise GenICamError(f"{name}: {what}: {failure}") from failure
            raise GenICamError(f"{name}: {what}: {_short(exc)}") from None
        except (TypeError, ValueError, AttributeError) as exc:
            raise GenICamError(f"{name}: {what}: {exc}") from None
        except Exception as exc:  # the port's own error (GVCP), raised through GenApi
            raise GenICamError(f"{name}: {what}: {exc}") from exc

    def has(self, name: str) -> bool:
        return bool(self._map.has_node(name))

    def kind(self, name: str) -> str:
        """The feature's interface: Integer, Float, Enumeration, Boolean, Command, String …"""
        return type(self._node(name)).__name__.removeprefix("I")

    def get(self, name: str) -> object:
        """The value: int, float, bool, str (an enumeration's symbolic name)."""
        node = self._node(name)
        if isinstance(node, genapi.ICommand | genapi.ICategory):
            raise GenICamError(f"{name} is a {self.kind(name)}: it has no value")
        return self._call(name, "read", lambda: node.value)

    def get_int(self, name: str) -> int:
        """An integer, or an enumeration's integer value (a PixelFormat code, say)."""
        node = self._node(name)
        if isinstance(node, genapi.IEnumeration):
            return int(self._call(name, "read", lambda: node.get_int_value()))
        value = self.get(name)
        if isinstance(value, bool) or not isinstance(value, int):
            raise GenICamError(f"{name} is a {self.kind(name)}, not an integer")
        return value

    def set(self, name: str, value: int | float | str) -> None:
        """Set a value; GenApi refuses one outside the limits or off the increment."""
        node = self._node(name)
        if isinstance(node, genapi.ICommand | genapi.ICategory):
            raise GenICamError(f"{name} is a {self.kind(name)}: execute it, do not set it")
        if isinstance(node, genapi.IEnumeration) and isinstance(value, int):
            self._call(name, f"set to {value}", lambda: node.set_int_value(value))
            return
        if isinstance(value, float) and not math.isfinite(value):
            raise GenICamError(f"{name}: {value} is not a finite number")

        def assign() -> None:
            node.value = value

        self._call(name, f"set to {value!r}", assign)

    def execute(self, name: str) -> None:
        node = self._node(name)
        if not isinstance(node, genapi.ICommand):
            raise GenICamError(f"{name} is a {self.kind(name)}, not a command")
        self._call(name, "execute", node.execute)

    def limits(
        self, name: str
    ) -> tuple[str, ...] | tuple[int, int, int | None] | tuple[float, float, None]:
        """(min, max, inc) of an Integer (inc None where it has none), (min, max, None) of
        a Float, the symbolic names of an Enumeration's available entries."""
        node = self._node(name)
        if isinstance(node, genapi.IEnumeration):
            return tuple(self._call(name, "entries", lambda: list(node.symbolics)))
        if isinstance(node, genapi.IInteger):
            return self._call(name, "limits", lambda: (node.min, node.max, node.inc))
        if isinstance(node, genapi.IFloat):
            return self._call(name, "limits", lambda: (node.min, node.max, None))
        raise GenICamError(f"{name} is a {self.kind(name)}: it has no limits")

    def names(self) -> list[str]:
        return [node.node.name for node in self._map.nodes]


def _short(exc: Exception) -> str:
    """GenApi's message without its source-file trailer."""
    text = str(exc)
    return re.sub(
        r" : \w+ thrown (in node '[^']*' while calling '[^']*' )?\(file [^)]*\)$", "", text
    )


def register_io(
    read_register: Callable[[int], int],
    write_register: Callable[[int, int], None],
    read_memory: Callable[[int, int], bytes],
    write_memory: Callable[[int, bytes], None],
) -> tuple[ReadFn, WriteFn]:
    """A (read, write) pair for ``Features`` over four blocking GVCP calls: whole aligned
    words with READREG/WRITEREG (every camera has them), other spans with READMEM and a
    read-modify-write of the words they touch."""

    def read(address: int, length: int) -> bytes:
        if length == 4 and address % 4 == 0:
            return struct.pack(">I", read_register(address))
        start, end = address & ~3, -(-(address + length) // 4) * 4
        data = read_memory(start, end - start)
        return data[address - start : address - start + length]

    def write(address: int, data: bytes) -> None:
        if len(data) == 4 and address % 4 == 0:
            write_register(address, struct.unpack(">I", data)[0])
            return
        start, end = address & ~3, -(-(address + len(data)) // 4) * 4
        words = bytearray(read_memory(start, end - start))
        words[address - start : address - start + len(data)] = data
        write_memory(start, bytes(words))

    return read, write
