"""Serial ports opened for one reader, by every driver that reads a line (the optoNCDT
lasers, the 3964R robot link): a second reader of a serial line splits its bytes between
the two and reconfigures the line under the first, and a pty's number is given again once
its pair is closed (a driver reconnecting to the path of a device that went away would
otherwise read another device's stream). pyserial's lock (``exclusive=True``, flock) says
so with a raw "Could not exclusively lock port …: [Errno 11] …"; here it is one line that
names the port and the problem."""

from __future__ import annotations

import errno
from typing import Any

import serial

# flock's "would block": another open file holds the lock
_LOCKED = (errno.EAGAIN, errno.EWOULDBLOCK)


class PortInUseError(serial.SerialException):  # type: ignore[misc]  # pyserial: no types
    """Another reader holds the port (its exclusive lock)."""

    def __init__(self, url: str):
        super().__init__(f"serial port {url} is in use by another reader")
        self.url = url


def open_exclusive(url: str, **settings: Any) -> Any:
    """``serial.serial_for_url(url, exclusive=True, **settings)``: the port for this reader
    alone (a pyserial port: it has no types); PortInUseError when another holds it."""
    try:
        return serial.serial_for_url(url, exclusive=True, **settings)
    except serial.SerialException as exc:
        if exc.errno in _LOCKED:
            raise PortInUseError(url) from None
        raise
