"""PFNC pixel formats on the GigE Vision wire: payload sizes, decoding and encoding.

GigE Vision sends multi-byte pixels little-endian (PFNC), although every GVCP/GVSP header
field is big-endian. Unpacked Mono10/12/16 use two bytes per pixel (the value in the low
bits); the packed Mono10p/Mono12p formats are one little-endian bit stream over the whole
image (4 pixels in 5 bytes, 2 pixels in 3 bytes). Images come out as ``uint8`` (Mono8) or
``uint16`` (everything else). An unknown format or a payload of the wrong size raises
``PixelFormatError`` (a ``ValueError``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeAlias

import numpy as np
import numpy.typing as npt

MONO8, MONO10, MONO12, MONO16 = 0x01080001, 0x01100003, 0x01100005, 0x01100007
MONO10P, MONO12P = 0x010A0046, 0x010C0047


# a decoded image, height × width: uint8 for Mono8, uint16 for every other format
Image: TypeAlias = npt.NDArray[np.uint8] | npt.NDArray[np.uint16]


class PixelFormatError(ValueError):
    """A pixel format we do not decode, or a payload that does not fit its format."""


@dataclass(frozen=True)
class PixelFormat:
    name: str
    code: int
    bits: int  # significant bits per pixel
    packed: bool  # bits on the wire are ``bits`` per pixel, not whole bytes

    def payload_size(self, width: int, height: int) -> int:
        """Bytes of one image on the wire."""
        if self.packed:
            return -(-width * height * self.bits // 8)
        return width * height * (1 if self.bits == 8 else 2)


FORMATS = {
    f.code: f
    for f in (
        PixelFormat("Mono8", MONO8, 8, False),
        PixelFormat("Mono10", MONO10, 10, False),
        PixelFormat("Mono12", MONO12, 12, False),
        PixelFormat("Mono16", MONO16, 16, False),
        PixelFormat("Mono10p", MONO10P, 10, True),
        PixelFormat("Mono12p", MONO12P, 12, True),
    )
}
BY_NAME = {f.name: f for f in FORMATS.values()}


def pixel_format(code: int) -> PixelFormat:
    try:
        return FORMATS[code]
    except KeyError:
        names = ", ".join(BY_NAME)
        raise PixelFormatError(f"pixel format {code:#010x} is not one of {names}") from None


def decode(data: npt.NDArray[np.uint8], code: int, width: int, height: int) -> Image:
    """The image in ``data`` (uint8, exactly the payload size) as a height × width array."""
    fmt = pixel_format(code)
    if len(data) != fmt.payload_size(width, height):
        raise PixelFormatError(
            f"{fmt.name} {width}×{height} is {fmt.payload_size(width, height)} bytes, "
            f"not {len(data)}"
        )
    n = width * height
    if fmt.bits == 8:
        return data.reshape(height, width)
    if not fmt.packed:
        image = data.view("<u2").astype(np.uint16)
        return image.reshape(height, width)
    group_pixels, group_bytes = (4, 5) if fmt.bits == 10 else (2, 3)
    groups = -(-n // group_pixels)
    raw = np.zeros(groups * group_bytes, np.uint8)
    raw[: len(data)] = data
    b = raw.reshape(groups, group_bytes).astype(np.uint16)
    if fmt.bits == 12:
        pixels = np.stack([b[:, 0] | (b[:, 1] & 0x0F) << 8, b[:, 1] >> 4 | b[:, 2] << 4], 1)
    else:
        pixels = np.stack(
            [
                b[:, 0] | (b[:, 1] & 0x03) << 8,
                b[:, 1] >> 2 | (b[:, 2] & 0x0F) << 6,
                b[:, 2] >> 4 | (b[:, 3] & 0x3F) << 4,
                b[:, 3] >> 6 | b[:, 4] << 2,
            ],
            1,
        )
    return pixels.reshape(-1)[:n].reshape(height, width)


def encode(image: npt.ArrayLike, code: int) -> bytes:
    """The wire bytes of ``image`` in the format ``code`` (the simulator sends these)."""
    fmt = pixel_format(code)
    values = np.asarray(image)
    if fmt.bits == 8:
        return values.astype(np.uint8).tobytes()
    masked = values.astype(np.uint16) & ((1 << fmt.bits) - 1)
    if not fmt.packed:
        return masked.astype("<u2").tobytes()
    flat = masked.reshape(-1)
    group_pixels = 4 if fmt.bits == 10 else 2
    groups = -(-len(flat) // group_pixels)
    padded = np.zeros(groups * group_pixels, np.uint16)
    padded[: len(flat)] = flat
    p = padded.reshape(groups, group_pixels)
    if fmt.bits == 12:
        raw = np.stack([p[:, 0] & 0xFF, p[:, 0] >> 8 | (p[:, 1] & 0x0F) << 4, p[:, 1] >> 4], 1)
    else:
        raw = np.stack(
            [
                p[:, 0] & 0xFF,
                p[:, 0] >> 8 | (p[:, 1] & 0x3F) << 2,
                p[:, 1] >> 6 | (p[:, 2] & 0x0F) << 4,
                p[:, 2] >> 4 | (p[:, 3] & 0x03) << 6,
                p[:, 3] >> 2,
            ],
            1,
        )
    return raw.astype(np.uint8).tobytes()[: fmt.payload_size(len(flat), 1)]
