"""Image output through OpenImageIO: EXR keeps scene-linear float data, PNG gets the sRGB transfer."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_image(path: str | Path, rgba_bottom_up: np.ndarray) -> None:
    """Write film pixels (float32 [H,W,4], row 0 at the bottom) to ``path``; the format follows its suffix."""
    import OpenImageIO as oiio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pixels = np.ascontiguousarray(rgba_bottom_up[::-1])
    buf = oiio.ImageBuf(pixels)
    if path.suffix.lower() != ".exr":
        buf = oiio.ImageBufAlgo.colorconvert(buf, "linear", "sRGB")
        buf.set_write_format(oiio.UINT8)
    if not buf.write(str(path)):
        raise OSError(f"could not write {path}: {buf.geterror()}")


def read_image(path: str | Path) -> np.ndarray:
    """Pixels of an image file as float32 [H,W,C], row 0 at the top (as stored)."""
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(path))
    pixels = buf.get_pixels(oiio.FLOAT)
    if buf.has_error:
        raise OSError(f"could not read {path}: {buf.geterror()}")
    return pixels
