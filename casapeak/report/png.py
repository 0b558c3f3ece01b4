"""A figure as PNG bytes: rendered by Agg, written as 8-bit RGB when every pixel is opaque.

Matplotlib hands its RGBA buffer to Pillow, which writes an RGBA PNG at zlib level 6 and tries
every PNG row filter on every row. The report's figures are opaque (white face colour), so the
alpha channel carries nothing, and the rows of a plot (long runs of one colour) compress as well
unfiltered: written as RGB, filter 0 ("None") on every row, zlib level 3, the same pixels take
about a third of the encoding time and a file about as large. A figure with any transparent pixel
keeps its alpha channel. The file is assembled here from its chunks (the PNG specification, W3C
Recommendation, second edition: signature, IHDR, tEXt, IDAT, IEND, each with its CRC-32).
"""

from __future__ import annotations

import io
import struct
import zlib

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from casapeak.exceptions import DataError

__all__ = ["figure_png", "png_bytes", "COMPRESS_LEVEL"]

#: zlib level of the PNGs: 3 compresses these figures about as well as Pillow's level 6, far faster.
COMPRESS_LEVEL = 3

_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def png_bytes(pixels: np.ndarray, software: str = "") -> bytes:
    """A PNG of 8-bit ``pixels``, shape ``(height, width, 3)`` (RGB) or ``(height, width, 4)`` (RGBA).

    Parameters
    ----------
    pixels : ndarray of uint8
        The image, top row first.
    software : str
        Written in a ``tEXt`` chunk under the keyword ``Software`` when not empty.
    """
    if pixels.dtype != np.uint8 or pixels.ndim != 3 or pixels.shape[2] not in (3, 4) or 0 in pixels.shape[:2]:
        raise DataError(f"pixels must be uint8 of shape (height, width, 3 or 4); got {pixels.dtype} {pixels.shape}")
    height, width, channels = pixels.shape
    # each row is preceded by its filter type, 0: the bytes as they are
    rows = np.zeros((height, 1 + width * channels), dtype=np.uint8)
    rows[:, 1:] = pixels.reshape(height, -1)
    header = struct.pack(">IIBBBBB", width, height, 8, 2 if channels == 3 else 6, 0, 0, 0)
    out = [_SIGNATURE, _chunk(b"IHDR", header)]
    if software:
        out.append(_chunk(b"tEXt", b"Software\x00" + software.encode("latin-1", "replace")))
    out += [_chunk(b"IDAT", zlib.compress(rows.tobytes(), COMPRESS_LEVEL)), _chunk(b"IEND", b"")]
    return b"".join(out)


def figure_png(figure: Figure, dpi: float) -> bytes:
    """The PNG of ``figure`` at ``dpi``: ``int(size_in * dpi)`` pixels, as ``savefig`` would draw them.

    Parameters
    ----------
    figure : Figure
        The figure (rc settings as the caller has them).
    dpi : float
        Pixels per inch.
    """
    raw = io.BytesIO()
    figure.savefig(raw, format="rgba", dpi=dpi)
    width = int(figure.get_figwidth() * dpi)
    pixels = np.frombuffer(raw.getbuffer(), dtype=np.uint8)
    if width <= 0 or pixels.size % (4 * width):
        raise DataError(f"the Agg buffer of {pixels.size} bytes is not {width} RGBA pixels wide")
    rgba = pixels.reshape(-1, width, 4)
    opaque = bool(np.all(rgba[..., 3] == 255))
    return png_bytes(rgba[..., :3] if opaque else rgba,
                     software=f"Matplotlib version{matplotlib.__version__}, https://matplotlib.org/")
