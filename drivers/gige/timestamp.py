"""A GigE Vision camera's timestamp latch, from its GenICam XML: which register to write to
copy the camera's timestamp counter into its latched value, and where to read that value.

SFNC names it ``TimestampLatch`` / ``TimestampLatchValue``, the GigE Vision bootstrap (older
files) ``GevTimestampControlLatch`` / ``GevTimestampValue``; both are tried, SFNC first.
The command is followed to its register and value by the XML (``drivers.gige.genicam``),
so that the driver writes it itself, with the time taken right before the write and when
its acknowledgement came: the round trip that bounds when the camera latched. The value is
read from its register when the XML gives it one (4 or 8 bytes); a value built by a formula
(the bootstrap's two words joined by an IntSwissKnife) is read from the bootstrap's latched
value registers when the command writes the bootstrap's timestamp control register. A
camera whose XML has neither has no latch (``find`` returns None): its frames are stamped
by their arrivals alone.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.gige import gvcp
from drivers.gige.genicam import GenICam, GenICamError

NAMES = (
    ("TimestampLatch", "TimestampLatchValue"),
    ("GevTimestampControlLatch", "GevTimestampValue"),
)


@dataclass(frozen=True)
class Latch:
    feature: str  # the command's name in the XML
    register: int  # written with ``value`` to latch
    value: int
    address: int  # the latched value: ``length`` bytes here
    length: int
    big_endian: bool
    words: bool  # read as READREG of its words (the bootstrap's high and low registers)


def find(features: GenICam) -> Latch | None:
    """The camera's timestamp latch by its XML, or None."""
    for command, value_name in NAMES:
        try:
            register, value = features.command(command)
        except GenICamError:
            continue
        try:
            where = features.register(value_name)
        except GenICamError:
            where = None
        if where is not None and where.length in (4, 8):
            return Latch(
                command,
                register.address,
                value,
                where.address,
                where.length,
                where.big_endian,
                words=False,
            )
        if register.address == gvcp.TIMESTAMP_CONTROL:
            return Latch(command, register.address, value, gvcp.TIMESTAMP_HIGH, 8, True, words=True)
    return None
