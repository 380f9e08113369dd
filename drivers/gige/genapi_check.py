"""What the GenApi reference implementation takes on trust, checked before it sees a file:
every node reference (``pValue``, ``pPort``, ``pVariable`` …) names a node that exists and
is of a kind that reference can point to. GenApi (C++) crashes the process on some files
that break these rules (a ``pPort`` naming a register, found by mutating our simulator's
XML), and a camera's XML comes from the network.

Errors: ``check`` raises only ``GenICamError``.
"""

from __future__ import annotations

from xml.etree.ElementTree import Element

from drivers.gige.genicam import GenICamError, parse_xml

PORTS = {"Port", "ConfRom", "TextDesc", "IntKey", "AdvFeatureLock", "SmartFeature"}
VALUES = {
    "Integer",
    "IntReg",
    "MaskedIntReg",
    "IntSwissKnife",
    "IntConverter",
    "Float",
    "FloatReg",
    "Converter",
    "SwissKnife",
    "Boolean",
    "Enumeration",
    "StructEntry",
    "String",
    "StringReg",
}
NODES = VALUES | PORTS | {"Node", "Category", "Command", "Register", "StructReg", "EnumEntry"}
# references that must point to a value (a number, a flag, a string) of another node
VALUE_POINTERS = {
    "pValue",
    "pMin",
    "pMax",
    "pInc",
    "pVariable",
    "pIndex",
    "pAddress",
    "pLength",
    "pIsAvailable",
    "pIsImplemented",
    "pIsLocked",
    "pCommandValue",
    "pValueDefault",
    "pValueCopy",
    "pValueIndexed",
    "pPollingTime",
    "pBlockPolling",
    "pInvalidator",
    "pSelected",
    "pError",
    "pMinLength",
}
MAX_NODES = 100_000  # real files have a few thousand


def _tag(element: Element) -> str:
    return element.tag.rsplit("}", 1)[-1]


def check(xml: str | bytes) -> None:
    """Refuse a file whose references GenApi would follow into the wrong kind of node."""
    root = parse_xml(xml)
    kinds: dict[str, str] = {}
    for element in root.iter():
        tag, name = _tag(element), element.get("Name")
        if tag in NODES and name is not None and tag != "EnumEntry":
            if name in kinds:
                raise GenICamError(f"node {name!r} is defined twice")
            kinds[name] = tag
        if len(kinds) > MAX_NODES:
            raise GenICamError(f"more than {MAX_NODES} nodes")
    for element in root.iter():
        owner = element.get("Name", _tag(element))
        for child in element:
            tag = _tag(child)
            if not (len(tag) > 1 and tag[0] == "p" and tag[1].isupper()):
                continue
            target = (child.text or "").strip()
            if tag == "pInvalidator" and target not in kinds:
                continue  # GenApi ignores one it cannot find
            kind = kinds.get(target)
            if kind is None:
                raise GenICamError(f"{owner}: {tag} names {target[:60]!r}, which is not a node")
            if tag == "pPort" and kind not in PORTS:
                raise GenICamError(f"{owner}: pPort names {target!r}, a {kind}, not a port")
            if tag != "pPort" and kind in PORTS:
                raise GenICamError(f"{owner}: {tag} names the port {target!r}")
            if (
                tag in VALUE_POINTERS
                and tag not in ("pInvalidator", "pSelected")
                and (kind not in VALUES)
            ):
                raise GenICamError(f"{owner}: {tag} names {target!r}, a {kind}, not a value")
