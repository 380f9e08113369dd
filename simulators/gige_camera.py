"""A GigE Vision camera on loopback: GVCP with the bootstrap registers (current IP and
subnet filled in), DISCOVERY by unicast and, where it can bind 255.255.255.255, by
broadcast; a GenICam XML with the SFNC features in its own memory
(``simulators.gige_genicam``), control privilege and heartbeat like a real camera, values
checked against the XML's limits and increments, GVSP streaming of images from a source
(the cell physics camera, say) at the configured rate in the configured pixel format
(encoded as a camera does), continuous, single-frame or one frame per TriggerSoftware,
packet resend and test packets, and faults on request (packet loss, reordering, stalls,
frames sent late). Its timestamp counter (ns since it started, or since a timestamp reset)
stamps the frames and is what the timestamp latch reads (``latch=False``: a camera without
one). Aravis' arv-tool and arv-camera-test find, read and stream from it.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import random
import socket
import struct
import time
import zlib
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drivers.gige import gvcp, gvsp, pixels
from simulators.gige_genicam import (
    CONTINUOUS,
    HEIGHT_INC,
    READ_ONLY,
    REG,
    SINGLE_FRAME,
    WIDTH_INC,
    XML,
    XML_ADDRESS,
    XML_WITHOUT_LATCH,
)

__all__ = ["REG", "XML", "XML_ADDRESS", "Faults", "GigECameraSimulator"]

FLOAT = struct.Struct(">f")
SUBNET, GATEWAY = 0x0034, 0x0044  # bootstrap: current subnet mask and default gateway
TEST_PACKET = 0x80000000  # GevSCPSFireTestPacket: the camera sends one packet of that size


def _in_format(image: np.ndarray, code: int) -> np.ndarray:
    """The source image at the pixel depth of ``code`` (8-bit sources are scaled up, as a
    sensor read out at more bits would give them)."""
    bits = pixels.pixel_format(code).bits
    if image.dtype == np.uint8:
        return image if bits == 8 else image.astype(np.uint16) << (bits - 8)
    return (image >> (16 - bits)).astype(np.uint8 if bits == 8 else np.uint16)


@dataclass
class Faults:
    loss: float = 0.0  # share of stream packets not sent (first time)
    reorder: float = 0.0  # share of packets swapped with the next one
    stall_every: int = 0  # every n-th frame pauses the stream …
    stall: float = 0.0  # … this long
    silent_until: float = 0.0  # time.monotonic() until which no frame is sent (cable pulled)
    lag: tuple[float, float] = (0.0, 0.0)  # s: each frame sent this long after its exposure
    seed: int = 0


class _Gvcp(asyncio.DatagramProtocol):
    def __init__(self, camera: GigECameraSimulator):
        self.camera = camera

    def connection_made(self, transport):
        self.transport = transport

    def datagram_received(self, data, addr):
        try:
            command = gvcp.decode_command(data)
        except gvcp.GvcpFormatError:
            return
        reply = self.camera.handle(command, addr)
        if reply is not None and command.flags & gvcp.ACK_REQUIRED:
            self.transport.sendto(reply, addr)


class _Discovery(asyncio.DatagramProtocol):
    """The broadcast socket: DISCOVERY only, answered from the camera's own socket."""

    def __init__(self, camera: GigECameraSimulator):
        self.camera = camera

    def datagram_received(self, data, addr):
        with contextlib.suppress(gvcp.GvcpFormatError):
            command = gvcp.decode_command(data)
            if command.command == gvcp.DISCOVERY and self.camera._transport is not None:
                reply = self.camera.handle(command, addr)
                if reply is not None and command.flags & gvcp.ACK_REQUIRED:
                    self.camera._transport.sendto(reply, addr)


class GigECameraSimulator:
    def __init__(
        self,
        source: Callable[[float], np.ndarray] | None = None,
        *,
        width: int = 640,
        height: int = 480,
        rate: float = 25.0,
        faults: Faults | None = None,
        heartbeat_ms: int = 3000,
        serial: str = "VSD-SIM-0001",
        latch: bool = True,
    ):
        self.source = source or self._test_pattern
        self.latch = latch
        self.rate, self.faults = rate, faults or Faults()
        self.rng = random.Random(self.faults.seed)
        self.registers: dict[int, int] = {}
        self.memory = bytearray(0x800)
        self.xml = XML if latch else XML_WITHOUT_LATCH
        self.latches = 0  # timestamp latches executed
        self.owner: tuple | None = None
        self.last_contact = 0.0
        self.frames_sent = self.packets_resent = self.triggers = 0
        self.sending_since: float | None = None  # monotonic time of the first frame sent
        self.broadcast = False  # whether the broadcast DISCOVERY socket could be bound
        self._history: OrderedDict[int, list[bytes]] = OrderedDict()
        self._stream = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._stream.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8 * 1024 * 1024)
        self._task: asyncio.Task | None = None
        self._transport = None
        self._discovery = None
        self._trigger: asyncio.Event | None = None
        self._block = 0
        self._start = time.monotonic()  # the timestamp counter's zero, on the monotonic clock
        self._sending_at = 0.0  # when the last frame (delayed by ``lag``) goes out
        self._setup(width, height, heartbeat_ms, serial)

    def _setup(self, width, height, heartbeat_ms, serial) -> None:
        r = self.registers
        r.update(
            {
                gvcp.VERSION: 0x00010002,
                gvcp.DEVICE_MODE: 0x80000000,
                gvcp.CURRENT_IP: 0,
                SUBNET: 0,
                GATEWAY: 0,
                gvcp.STREAM_CHANNELS: 1,
                gvcp.GVCP_CAPABILITY: gvcp.CAPABILITY_RESEND | gvcp.CAPABILITY_WRITEMEM,
                gvcp.HEARTBEAT_TIMEOUT: heartbeat_ms,
                gvcp.TICK_HIGH: 0,
                gvcp.TICK_LOW: 1_000_000_000,
                gvcp.CCP: 0,
                gvcp.SCP0: 0,
                gvcp.SCPS0: 1500,
                gvcp.SCPD0: 0,
                gvcp.SCDA0: 0,
                REG["Width"]: width,
                REG["Height"]: height,
                REG["PixelFormat"]: gvsp.MONO8,
                REG["OffsetX"]: 0,
                REG["OffsetY"]: 0,
                REG["SensorWidth"]: width,
                REG["SensorHeight"]: height,
                REG["ExposureTime"]: _float_bits(10_000.0),
                REG["Acquisition"]: 0,
                REG["AcquisitionMode"]: CONTINUOUS,
                REG["TriggerSelector"]: 0,
                REG["TriggerMode"]: 0,
                REG["TriggerSource"]: 0,
                REG["TriggerSoftware"]: 0,
                REG["GainRaw"]: 0,
                REG["TLParamsLocked"]: 0,
            }
        )
        if self.latch:
            r.update({gvcp.TIMESTAMP_CONTROL: 0, gvcp.TIMESTAMP_HIGH: 0, gvcp.TIMESTAMP_LOW: 0})
        # a MAC address from the locally administered range, unique per serial number
        mac = 0x02_00_00_00_00_00 | zlib.crc32(serial.encode())
        r[gvcp.MAC_HIGH], r[gvcp.MAC_LOW] = mac >> 32, mac & 0xFFFFFFFF
        for address, text, size in (
            (gvcp.MANUFACTURER, "vsd", 32),
            (gvcp.MODEL, "vsd simulated camera", 32),
            (gvcp.DEVICE_VERSION, "1.0", 32),
            (0x00A8, "GigE Vision camera simulator", 48),  # manufacturer info
            (gvcp.SERIAL, serial, 16),
            (gvcp.USER_NAME, "", 16),
            (gvcp.FIRST_URL, f"Local:vsd-camera.xml;{XML_ADDRESS:x};{len(XML):x}", 512),
        ):
            self.memory[address : address + size] = text.encode().ljust(size, b"\0")[:size]

    async def start(
        self, host: str = "127.0.0.1", port: int = 0, broadcast: bool = False
    ) -> GigECameraSimulator:
        """Listen on ``host``:``port`` (0: any free port); with ``broadcast``, also answer
        DISCOVERY sent to 255.255.255.255 on that port where it can be bound (else it
        stays unicast only: ``self.broadcast`` says which). Off by default: on a machine
        in a real network, other hosts' discovery would find the simulator."""
        loop = asyncio.get_running_loop()
        self._trigger = asyncio.Event()
        self._transport, _ = await loop.create_datagram_endpoint(
            lambda: _Gvcp(self), local_addr=(host, port)
        )
        self.address = self._transport.get_extra_info("sockname")
        self._stream.bind((self.address[0], 0))  # a camera streams from its own address
        ip = struct.unpack(">I", socket.inet_aton(self.address[0]))[0]
        self.registers[gvcp.CURRENT_IP] = ip
        self.registers[SUBNET] = 0xFF000000 if ip >> 24 == 127 else 0xFFFFFF00
        if broadcast:
            with contextlib.suppress(OSError):
                self._discovery, _ = await loop.create_datagram_endpoint(
                    lambda: _Discovery(self),
                    local_addr=("255.255.255.255", self.address[1]),
                    reuse_port=True,
                )
                self.broadcast = True
        self._task = asyncio.create_task(self._stream_frames())
        return self

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        for transport in (self._transport, self._discovery):
            if transport is not None:
                transport.close()
        self._stream.close()

    # GVCP ------------------------------------------------------------------------------
    def _read(self, address: int) -> int | None:
        if address in self.registers:
            return self.registers[address]
        if address + 4 <= len(self.memory):
            return struct.unpack_from(">I", self.memory, address)[0]
        return None

    def _memory(self, address: int, count: int) -> bytes | None:
        """Memory reads cover everything: the XML, the strings and the registers (GenICam
        clients read IntRegs with READMEM)."""
        if address >= XML_ADDRESS:
            start = address - XML_ADDRESS
            return self.xml[start : start + count].ljust(count, b"\0")
        if address + count <= len(self.memory) and not any(
            a in self.registers for a in range(address & ~3, address + count, 4)
        ):
            return bytes(self.memory[address : address + count])
        if address % 4 or count % 4:
            return None
        words = [self._read(a) for a in range(address, address + count, 4)]
        return None if None in words else b"".join(struct.pack(">I", w) for w in words)

    def handle(self, command: gvcp.Command, peer) -> bytes | None:
        now = time.monotonic()
        self._expire(now)
        controller = self.owner is not None and peer == self.owner
        if controller:
            self.last_contact = now
        c, answer = command.command, command.command + 1
        try:
            if c == gvcp.DISCOVERY:
                return gvcp.encode_ack(0, answer, command.req_id, self._memory(0, 0xF8))
            if c == gvcp.READREG:
                values = [self._read(a) for a in gvcp.words(command.payload)]
                if None in values:
                    return gvcp.encode_ack(0x8003, answer, command.req_id)
                return gvcp.encode_ack(0, answer, command.req_id, gvcp.readreg(values))
            if c == gvcp.READMEM:
                address, _, count = struct.unpack(">IHH", command.payload[:8])
                data = self._memory(address, count)
                if data is None:
                    return gvcp.encode_ack(0x8003, answer, command.req_id)
                return gvcp.encode_ack(0, answer, command.req_id, struct.pack(">I", address) + data)
            if c == gvcp.WRITEREG:
                pairs = gvcp.words(command.payload)
                for address, value in zip(pairs[::2], pairs[1::2], strict=True):
                    status = self._write(address, value, peer, controller, now)
                    if status:
                        return gvcp.encode_ack(status, answer, command.req_id)
                return gvcp.encode_ack(
                    0, answer, command.req_id, struct.pack(">HH", 0, len(pairs) // 2)
                )
            if c == gvcp.WRITEMEM:
                (address,) = struct.unpack(">I", command.payload[:4])
                values = gvcp.words(command.payload[4:])
                for k, value in enumerate(values):
                    status = self._write(address + 4 * k, value, peer, controller, now)
                    if status:
                        return gvcp.encode_ack(status, answer, command.req_id)
                return gvcp.encode_ack(
                    0, answer, command.req_id, struct.pack(">HH", 0, len(command.payload) - 4)
                )
            if c == gvcp.PACKETRESEND:
                self._resend(command.payload)
                return None
        except (gvcp.GvcpFormatError, struct.error, ValueError):
            return gvcp.encode_ack(0x8002, answer, command.req_id)
        return gvcp.encode_ack(0x8001, answer, command.req_id)

    def _write(self, address, value, peer, controller, now) -> int:
        if address == gvcp.CCP:
            if self.owner is not None and not controller:
                return gvcp.ACCESS_DENIED  # somebody else has control
            self.owner = peer if value & 0x3 else None
            self.last_contact = now
            self.registers[gvcp.CCP] = value & 0x3
            return 0
        if not controller:
            return gvcp.ACCESS_DENIED
        if address in (REG[name] for name in READ_ONLY) or address in _READ_ONLY:
            return 0x8004  # write protect
        if address not in self.registers:
            return 0x8003
        status = self._check(address, value)
        if status:
            return status
        if address == gvcp.SCPS0 and value & TEST_PACKET:
            self._test_packet(value & 0xFFFF)
            value &= ~TEST_PACKET
        self.registers[address] = value
        if address == gvcp.TIMESTAMP_CONTROL:
            self._timestamp_control(value)
            return 0
        if address == REG["TriggerSoftware"] and value:
            self.triggers += 1
            self._trigger.set()
        elif address in (REG["Acquisition"], REG["TriggerMode"]):
            self._trigger.set()  # wake the stream: it may have to stop waiting for a trigger
        return 0

    def _check(self, address: int, value: int) -> int:
        """A value the camera cannot take is refused (0x8002), as cameras do."""
        r = self.registers
        limits = {
            REG["Width"]: (WIDTH_INC, r[REG["SensorWidth"]] - r[REG["OffsetX"]], WIDTH_INC),
            REG["Height"]: (HEIGHT_INC, r[REG["SensorHeight"]] - r[REG["OffsetY"]], HEIGHT_INC),
            REG["OffsetX"]: (0, r[REG["SensorWidth"]] - r[REG["Width"]], WIDTH_INC),
            REG["OffsetY"]: (0, r[REG["SensorHeight"]] - r[REG["Height"]], HEIGHT_INC),
            REG["GainRaw"]: (0, 240, 1),
            gvcp.SCPS0: (576, 9000, 1),
        }
        if address in limits:
            low, high, step = limits[address]
            plain = value & 0xFFFF if address == gvcp.SCPS0 else value
            if not low <= plain <= high or (plain - low) % step:
                return 0x8002
        if address == REG["PixelFormat"] and value not in pixels.FORMATS:
            return 0x8002  # a format this camera cannot send
        if address == REG["ExposureTime"] and not 10 <= _float(value) <= 1e6:
            return 0x8002
        return 0

    def _expire(self, now: float) -> None:
        timeout = self.registers[gvcp.HEARTBEAT_TIMEOUT] / 1000
        if self.owner is not None and now - self.last_contact > timeout:
            self.owner = None  # heartbeat lost: release control and stop streaming
            self.registers[gvcp.CCP] = 0
            self.registers[REG["Acquisition"]] = 0

    def ticks(self, moment: float) -> int:
        """The timestamp counter (ns) at ``moment`` on the monotonic clock: what a frame
        exposed then carries and what a latch then reads."""
        return int(max(0.0, moment - self._start) * 1e9)

    def _timestamp_control(self, value: int) -> None:
        """A write of the timestamp control register: reset the counter to 0, and/or latch
        its value now into the latched-value registers (both: reset first)."""
        now = time.monotonic()
        if value & gvcp.TIMESTAMP_RESET:
            self._start = now
        if value & gvcp.TIMESTAMP_LATCH:
            latched = self.ticks(now)
            self.registers[gvcp.TIMESTAMP_HIGH] = latched >> 32
            self.registers[gvcp.TIMESTAMP_LOW] = latched & 0xFFFFFFFF
            self.latches += 1

    # GVSP ------------------------------------------------------------------------------
    def _test_pattern(self, t: float) -> np.ndarray:
        h, w = self.registers[REG["Height"]], self.registers[REG["Width"]]
        v, u = np.mgrid[0:h, 0:w]
        cx, cy = w / 2 + w / 8 * np.sin(t), h / 2
        return np.where((u - cx) ** 2 + (v - cy) ** 2 < (h / 8) ** 2, 20, 200).astype(np.uint8)

    def _streaming(self) -> bool:
        r = self.registers
        return bool(r[REG["Acquisition"]] and r[gvcp.SCP0] and r[gvcp.SCDA0])

    async def _stream_frames(self) -> None:
        next_time = time.monotonic()
        while True:
            r = self.registers
            if r[REG["TriggerMode"]]:  # a frame per TriggerSoftware, exposed after it
                self._trigger.clear()
                if not r[REG["TriggerSoftware"]]:
                    await self._trigger.wait()
                if not r[REG["TriggerSoftware"]]:
                    continue  # woken by a mode change, not a trigger
                r[REG["TriggerSoftware"]] = 0
                next_time = time.monotonic()
            else:
                next_time += 1 / self.rate
                await asyncio.sleep(max(0.0, next_time - time.monotonic()))
                if r[REG["TriggerMode"]]:
                    continue  # switched to triggered while it slept: no free-run frame
            self._expire(time.monotonic())
            if not self._streaming() or time.monotonic() < self.faults.silent_until:
                continue
            self._frame()
            if r[REG["AcquisitionMode"]] == SINGLE_FRAME:
                r[REG["Acquisition"]] = 0
            f = self.faults
            if f.stall_every and self.frames_sent % f.stall_every == 0:
                await asyncio.sleep(f.stall)

    def _frame(self) -> None:
        r = self.registers
        self._block = self._block % 0xFFFF + 1
        # the timestamp is the exposure's, as a camera's: taken before the (slow) rendering,
        # or the moment the source says its image was exposed (monotonic)
        exposed = time.monotonic()
        image = self.source(exposed - self._start)
        if isinstance(image, tuple):
            image, exposed = image
        image = np.ascontiguousarray(image)
        stamp = self.ticks(exposed)
        code = r[REG["PixelFormat"]]
        packets = gvsp.frame_packets(
            self._block, _in_format(image, code), stamp, r[gvcp.SCPS0] & 0xFFFF, code
        )
        self._history[self._block] = packets
        while len(self._history) > 16:
            self._history.popitem(last=False)
        low, high = self.faults.lag
        if high > 0:  # a busy camera: sent late (in order), the loop answers GVCP meanwhile
            self._sending_at = max(self._sending_at, exposed + self.rng.uniform(low, high))
            wait = max(0.0, self._sending_at - time.monotonic())
            asyncio.get_running_loop().call_later(wait, self._send, packets)
        else:
            self._send(packets)
        self.frames_sent += 1
        if self.sending_since is None:
            self.sending_since = time.monotonic()

    def rate_kept(self) -> float:
        """Frames per second sent since the first one (what a busy machine let it keep;
        NaN before two frames)."""
        if self.sending_since is None or self.frames_sent < 2:
            return math.nan
        return (self.frames_sent - 1) / max(time.monotonic() - self.sending_since, 1e-9)

    def _destination(self):
        r = self.registers
        return socket.inet_ntoa(struct.pack(">I", r[gvcp.SCDA0])), r[gvcp.SCP0] & 0xFFFF

    def _test_packet(self, size: int) -> None:
        """GevSCPSFireTestPacket: one datagram of the packet size (IP and UDP headers
        included), so the client learns whether packets that large get through."""
        if self.registers[gvcp.SCP0] and self.registers[gvcp.SCDA0]:
            with contextlib.suppress(OSError):
                self._stream.sendto(bytes(max(size - 28, 8)), self._destination())

    def _send(self, packets: list[bytes]) -> None:
        f, destination = self.faults, self._destination()
        order = list(range(len(packets)))
        if f.reorder:
            for i in range(len(order) - 1):
                if self.rng.random() < f.reorder:
                    order[i], order[i + 1] = order[i + 1], order[i]
        for i in order:
            if f.loss and 0 < i < len(packets) - 1 and self.rng.random() < f.loss:
                continue  # payload packets only: the leader and trailer frame the block
            with contextlib.suppress(OSError):
                self._stream.sendto(packets[i], destination)

    def _resend(self, payload: bytes) -> None:
        _, block, first, last = struct.unpack(">HHII", payload[:12])
        packets = self._history.get(block)
        if packets is None:
            return
        for i in range(first, min(last, len(packets) - 1) + 1):
            with contextlib.suppress(OSError):
                self._stream.sendto(packets[i], self._destination())
            self.packets_resent += 1


_READ_ONLY = (gvcp.TIMESTAMP_HIGH, gvcp.TIMESTAMP_LOW)


def _float_bits(value: float) -> int:
    return struct.unpack(">I", FLOAT.pack(value))[0]


def _float(bits: int) -> float:
    return FLOAT.unpack(struct.pack(">I", bits & 0xFFFFFFFF))[0]
