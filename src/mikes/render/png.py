"""PNG encoding of Cairo surfaces, a few times cheaper than ``surface.write_to_png``.

Cairo writes through libpng with zlib's default level and adaptive row filters: about 30 ms for
the 1000 × 1100 px live map on a development machine, most of a frame's cost. The live pictures
are mostly flat colour, so zlib's fastest level without row filters gives files about 15 %
larger in a quarter of the time. An opaque surface is written as 8-bit RGB (the pixel values
are exactly Cairo's); one with transparency is left to Cairo, which un-premultiplies the alpha.
"""

from __future__ import annotations

import struct
import sys
import zlib

import cairo
import numpy as np

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: zlib level of the pixel data: 1 (fastest); the pictures are mostly flat colour
ZLIB_LEVEL = 1


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def encode_png(surface: cairo.ImageSurface) -> bytes:
    """The surface as PNG bytes: fast RGB for an opaque ARGB32 or RGB24 surface, else Cairo's."""
    surface.flush()
    fmt = surface.get_format()
    w, h, stride = surface.get_width(), surface.get_height(), surface.get_stride()
    if fmt not in (cairo.FORMAT_ARGB32, cairo.FORMAT_RGB24) or w == 0 or h == 0:
        return _cairo_png(surface)
    # one native-endian 32-bit word per pixel: A (ignored in RGB24), R, G, B from the top
    px = np.ndarray((h, stride // 4), dtype=np.dtype("=u4"), buffer=surface.get_data())[:, :w]
    if fmt == cairo.FORMAT_ARGB32 and int((px >> 24).min()) != 255:
        return _cairo_png(surface)
    raw = np.empty((h, 1 + 3 * w), dtype=np.uint8)
    raw[:, 0] = 0  # row filter: none
    rgb = raw[:, 1:].reshape(h, w, 3)
    octets = px.view(np.uint8).reshape(h, w, 4)  # the word's bytes in memory order
    for channel, shift in enumerate((16, 8, 0)):  # R, G, B
        rgb[..., channel] = octets[..., _BYTE_OF_SHIFT[shift]]
    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)  # 8 bits, truecolour, no interlace
    return (PNG_SIGNATURE + _chunk(b"IHDR", header)
            + _chunk(b"IDAT", zlib.compress(raw, ZLIB_LEVEL)) + _chunk(b"IEND", b""))


#: where the byte ``(word >> shift) & 0xFF`` of a native 32-bit word lies in memory
_BYTE_OF_SHIFT = {shift: (shift // 8 if sys.byteorder == "little" else 3 - shift // 8)
                  for shift in (0, 8, 16, 24)}


def _cairo_png(surface: cairo.ImageSurface) -> bytes:
    import io

    buf = io.BytesIO()
    surface.write_to_png(buf)
    return buf.getvalue()
