"""Finding GigE Vision cameras: DISCOVERY sent to one camera's address or broadcast on an
interface, the answers' bootstrap registers decoded. A datagram that is not a well-formed
answer is ignored (another device on port 3956 must not stop the search).
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
from dataclasses import dataclass

from drivers.gige import gvcp


@dataclass(frozen=True)
class Discovered:
    """A camera's answer to DISCOVERY (its bootstrap registers 0x0000–0x00F7)."""

    address: str
    manufacturer: str
    model: str
    serial: str
    version: int


async def discover(
    address: str = "255.255.255.255",
    port: int = gvcp.PORT,
    timeout: float = 0.5,
    interface: str = "0.0.0.0",
) -> list[Discovered]:
    """Cameras answering a DISCOVERY sent to ``address`` (one camera's address, or a
    broadcast address from ``interface``)."""
    loop = asyncio.get_running_loop()
    answers: list[Discovered] = []

    class _Listener(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
            with contextlib.suppress(gvcp.GvcpFormatError, ValueError):
                ack = gvcp.decode_ack(data)
                if ack.status == 0 and ack.answer == gvcp.DISCOVERY + 1:
                    answers.append(_discovered(addr[0], ack.payload))

    broadcast = address.endswith(".255")
    transport, _ = await loop.create_datagram_endpoint(
        _Listener, local_addr=(interface, 0), allow_broadcast=broadcast
    )
    try:
        flags = gvcp.ACK_REQUIRED | (gvcp.BROADCAST_ACK if broadcast else 0)
        transport.sendto(gvcp.encode_command(gvcp.DISCOVERY, 1, flags=flags), (address, port))
        await asyncio.sleep(timeout)
    finally:
        transport.close()
    return answers


def _discovered(address: str, payload: bytes) -> Discovered:
    if len(payload) < 0xF8:
        raise ValueError("short DISCOVERY answer")

    def text(offset: int, size: int) -> str:
        return payload[offset : offset + size].split(b"\0")[0].decode("latin-1")

    return Discovered(
        address,
        text(gvcp.MANUFACTURER, 32),
        text(gvcp.MODEL, 32),
        text(gvcp.SERIAL, 16),
        struct.unpack_from(">I", payload)[0],
    )
