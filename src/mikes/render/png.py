"""PNG encoding of Cairo surfaces, a few times cheaper than ``surface.write_to_png``.

Cairo writes through libpng with zlib's default level and adaptive row filters: about 30 ms for
the 1000 × 1100 px live map on a development machine, most of a frame's cost. The live pictures
are mostly flat colour, so zlib's fastest level without row filters gives files about 15 %
larger in a quarter of the time. An opaque surface is written as 8-bit RGB (the pixel values
are exactly Cairo's); one with transparency is left to Cairo, which un-premultiplies the alpha.

:class:`PngEncoder` is the same writer for a picture redrawn again and again (the live map):
it compresses bands of rows independently (a full flush between them) and keeps each band's
compressed bytes, so a band whose pixels did not change since the last picture is not
converted or compressed again. Between two frames of the live map only the rows around the
robot, its rays and the title change.
"""

from __future__ import annotations

import struct
import sys
import zlib
from collections.abc import Callable

import cairo
import numpy as np

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: zlib level of the pixel data: 1 (fastest); the pictures are mostly flat colour
ZLIB_LEVEL = 1


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def encode_png(surface: cairo.ImageSurface) -> bytes:
    """The surface as PNG bytes: fast RGB for an opaque ARGB32 or RGB24 surface, else Cairo's."""
    px = _opaque_pixels(surface)
    if px is None:
        return _cairo_png(surface)
    return _png(px.shape[1], px.shape[0], zlib.compress(_raw_rows(px), ZLIB_LEVEL))


def _opaque_pixels(surface: cairo.ImageSurface) -> np.ndarray | None:
    """The (h, w) native 32-bit pixel words of an opaque ARGB32 or RGB24 surface, else None."""
    surface.flush()
    fmt = surface.get_format()
    w, h, stride = surface.get_width(), surface.get_height(), surface.get_stride()
    if fmt not in (cairo.FORMAT_ARGB32, cairo.FORMAT_RGB24) or w == 0 or h == 0:
        return None
    # one native-endian 32-bit word per pixel: A (ignored in RGB24), R, G, B from the top
    px = np.ndarray((h, stride // 4), dtype=np.dtype("=u4"), buffer=surface.get_data())[:, :w]
    if fmt == cairo.FORMAT_ARGB32 and int((px >> 24).min()) != 255:
        return None
    return px


def _raw_rows(px: np.ndarray) -> np.ndarray:
    """PNG scanlines of pixel words: a filter byte (none) and R, G, B per pixel."""
    h, w = px.shape
    raw = np.empty((h, 1 + 3 * w), dtype=np.uint8)
    raw[:, 0] = 0  # row filter: none
    rgb = raw[:, 1:].reshape(h, w, 3)
    octets = px.view(np.uint8).reshape(h, w, 4)  # the word's bytes in memory order
    for channel, shift in enumerate((16, 8, 0)):  # R, G, B
        rgb[..., channel] = octets[..., _BYTE_OF_SHIFT[shift]]
    return raw


def _png(w: int, h: int, zdata: bytes) -> bytes:
    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)  # 8 bits, truecolour, no interlace
    return (PNG_SIGNATURE + _chunk(b"IHDR", header) + _chunk(b"IDAT", zdata)
            + _chunk(b"IEND", b""))


#: the last, empty deflate block (what a raw deflate stream ends with)
_FINAL_BLOCK = zlib.compressobj(ZLIB_LEVEL, zlib.DEFLATED, -15).flush()
_ADLER_BASE = 65521


def adler32_combine(adler1: int, adler2: int, len2: int) -> int:
    """The Adler-32 of two byte strings joined, from theirs and the second one's length
    (zlib's ``adler32_combine``, which Python's zlib module does not offer)."""
    base = _ADLER_BASE
    rem = len2 % base
    sum1 = adler1 & 0xFFFF
    sum2 = (rem * sum1) % base
    sum1 = (sum1 + (adler2 & 0xFFFF) + base - 1) % base
    sum2 = (sum2 + (adler1 >> 16) + (adler2 >> 16) + base - rem) % base
    return sum1 | (sum2 << 16)


class PngEncoder:
    """:func:`encode_png` for a picture drawn again and again: unchanged bands are reused.

    The image is cut into bands of ``band_rows`` rows, each compressed on its own into raw
    deflate ending in a full flush (byte-aligned, no reference into an earlier band), so the
    bands' bytes can be joined into one stream; the zlib checksum is combined from the bands'.
    A band whose pixels equal those of the previous picture keeps its compressed bytes. The
    output is a valid PNG of exactly the surface's pixels, a few per cent larger than one
    stream would be. Not thread-safe: one encoder per picture and thread.
    """

    def __init__(self, band_rows: int = 16) -> None:
        self.band_rows = int(band_rows)
        self._prev: np.ndarray | None = None  # the previous picture's pixel words
        self._bands: list[tuple[bytes, int, int]] = []  # (deflate bytes, adler32, raw length)
        #: bands compressed again / reused in the last picture (for tests and the bench)
        self.last_recompressed = 0
        self.last_reused = 0
        #: called before each band is compressed: where the live pictures give way (the
        #: daemon's pictures thread waits there for the localizer)
        self.pause: Callable[[], object] | None = None

    def encode(self, surface: cairo.ImageSurface) -> bytes:
        """The surface as PNG bytes."""
        surface.flush()
        fmt = surface.get_format()
        w, h, stride = surface.get_width(), surface.get_height(), surface.get_stride()
        prev = self._prev
        if fmt not in (cairo.FORMAT_ARGB32, cairo.FORMAT_RGB24) or w == 0 or h == 0:
            self._prev = None
            return _cairo_png(surface)
        words = np.ndarray((h, stride // 4), dtype=np.dtype("=u4"), buffer=surface.get_data())
        px = words[:, :w]
        if prev is None or prev.shape != words.shape:
            changed = np.ones(h, dtype=bool)
            self._bands = []
            prev = self._prev = np.empty_like(words)
        else:
            # whole rows as 64-bit words where the stride allows (half the comparisons)
            wide = "=u8" if stride % 8 == 0 else "=u4"
            changed = (words.view(wide) != prev.view(wide)).any(axis=1)
        step = self.band_rows
        bands = []
        recompressed = 0
        for i, r0 in enumerate(range(0, h, step)):
            r1 = min(h, r0 + step)
            if i < len(self._bands) and not changed[r0:r1].any():
                bands.append(self._bands[i])
                continue
            # only changed rows are checked for transparency: the others were opaque before
            if fmt == cairo.FORMAT_ARGB32 and int((px[r0:r1] >> 24).min()) != 255:
                self._prev = None
                return _cairo_png(surface)
            if self.pause is not None:
                self.pause()
            raw = _raw_rows(px[r0:r1]).tobytes()
            comp = zlib.compressobj(ZLIB_LEVEL, zlib.DEFLATED, -15)
            bands.append((comp.compress(raw) + comp.flush(zlib.Z_FULL_FLUSH),
                          zlib.adler32(raw), len(raw)))
            prev[r0:r1] = words[r0:r1]
            recompressed += 1
        self._bands = bands
        self.last_recompressed, self.last_reused = recompressed, len(bands) - recompressed
        adler = 1
        for _, band_adler, length in bands:
            adler = adler32_combine(adler, band_adler, length)
        # zlib header: deflate, 32 KB window, fastest level (0x78 0x01 passes the FCHECK)
        zdata = b"".join([b"\x78\x01", *(b[0] for b in bands), _FINAL_BLOCK,
                          struct.pack(">I", adler)])
        return _png(w, h, zdata)


#: where the byte ``(word >> shift) & 0xFF`` of a native 32-bit word lies in memory
_BYTE_OF_SHIFT = {shift: (shift // 8 if sys.byteorder == "little" else 3 - shift // 8)
                  for shift in (0, 8, 16, 24)}


def _cairo_png(surface: cairo.ImageSurface) -> bytes:
    import io

    buf = io.BytesIO()
    surface.write_to_png(buf)
    return buf.getvalue()
