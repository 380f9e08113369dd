"""Run inside a network namespace that has only loopback (``unshare -n``): our camera
simulator on 127.0.0.1:3956 with its broadcast DISCOVERY socket, found and used by Aravis'
tools and by our own broadcast discovery. No datagram can leave the machine: the namespace
has no other interface. Prints one JSON object with what each client saw.

``python -m tests.gige_netns``
"""

from __future__ import annotations

import asyncio
import fcntl
import json
import socket
import struct

from drivers.gige import gvcp
from drivers.gige.camera import discover
from simulators.gige_camera import GigECameraSimulator

SIOCGIFFLAGS, SIOCSIFFLAGS, IFF_UP = 0x8913, 0x8914, 0x1


def loopback_up() -> None:
    """``ip link set lo up`` without needing iproute2."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        request = struct.pack("16sH14x", b"lo", 0)
        flags = struct.unpack("16sH14x", fcntl.ioctl(sock, SIOCGIFFLAGS, request))[1]
        fcntl.ioctl(sock, SIOCSIFFLAGS, struct.pack("16sH14x", b"lo", flags | IFF_UP))


async def _tool(*args: str, timeout: float = 20.0) -> str:
    process = await asyncio.create_subprocess_exec(
        *args, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT
    )
    try:
        out, _ = await asyncio.wait_for(process.communicate(), timeout)
    except TimeoutError:
        process.kill()
        out, _ = await process.communicate()
    return out.decode(errors="replace")


async def main() -> dict:
    loopback_up()
    sim = await GigECameraSimulator(serial="VSD-NETNS", width=320, height=240, rate=25).start(
        "127.0.0.1", gvcp.PORT, broadcast=True
    )
    try:
        found = await discover("255.255.255.255", interface="127.0.0.1", timeout=0.5)
        return {
            "broadcast_bound": sim.broadcast,
            "ours": [[c.address, c.serial, c.model] for c in found],
            "arv_list": await _tool("arv-tool-0.8"),
            "arv_control": await _tool(
                "arv-tool-0.8",
                "-a",
                "127.0.0.1",
                "control",
                "Width=160",
                "Width",
                "PayloadSize",
                "PixelFormat",
                "GevSCPSPacketSize",
            ),
            # the timestamp latch by both of its names, through Aravis' own GenICam
            "arv_latch": await _tool(
                "arv-tool-0.8",
                "-a",
                "127.0.0.1",
                "control",
                "GevTimestampControlLatch",
                "GevTimestampValue",
                "TimestampLatchValue",
            ),
            "latches": sim.latches,
            "camera_test": await _tool("arv-camera-test-0.8", "--duration=2"),
            "frames_sent": sim.frames_sent,
        }
    finally:
        await sim.close()


if __name__ == "__main__":
    print(json.dumps(asyncio.run(main())))
