"""A figure as PNG bytes: rendered by Agg, written as 8-bit RGB when every pixel is opaque.

Matplotlib writes its RGBA buffer as an RGBA PNG at zlib level 6. The report's figures are
opaque (white face colour), so the alpha channel carries nothing: written as RGB at zlib level 3
the same pixels take about half the encoding time and a file about a tenth smaller. A figure
with any transparent pixel keeps its alpha channel.
"""

from __future__ import annotations

import io

import matplotlib
import numpy as np
from matplotlib.figure import Figure
from PIL import Image
from PIL.PngImagePlugin import PngInfo

__all__ = ["figure_png", "COMPRESS_LEVEL"]

#: zlib level of the PNGs: 3 compresses about as well as 6 on these figures, in half the time.
COMPRESS_LEVEL = 3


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
        raise ValueError(f"the Agg buffer of {pixels.size} bytes is not {width} RGBA pixels wide")
    rgba = pixels.reshape(-1, width, 4)
    opaque = bool(np.all(rgba[..., 3] == 255))
    image = Image.fromarray(np.ascontiguousarray(rgba[..., :3]) if opaque else rgba, "RGB" if opaque else "RGBA")
    info = PngInfo()
    info.add_text("Software", f"Matplotlib version{matplotlib.__version__}, https://matplotlib.org/")
    out = io.BytesIO()
    image.save(out, format="png", pnginfo=info, compress_level=COMPRESS_LEVEL)
    return out.getvalue()
