"""Image files the reference scenes read, made by code (deterministic) into ``out/blend_assets/``: real files,
so each render exercises the path from disk through OpenImageIO and the MIP cache."""

from __future__ import annotations

from pathlib import Path

import numpy as np

ASSETS = Path(__file__).resolve().parents[1] / "out" / "blend_assets"


def _write_png(path: Path, pixels: np.ndarray, bits: int = 8) -> Path:
    """8- or 16-bit PNG of float pixels in [0, 1] (rows top-down), written only when missing."""
    import OpenImageIO as oiio

    if path.exists():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    top = (1 << bits) - 1
    data = np.clip(np.round(pixels * top), 0, top).astype(np.uint8 if bits == 8 else np.uint16)
    buf = oiio.ImageBuf(np.ascontiguousarray(data))
    temporary = path.with_suffix(".tmp.png")
    if not buf.write(str(temporary)):
        raise OSError(f"could not write {path}: {buf.geterror()}")
    temporary.replace(path)
    return path


def checker(size: int = 512, squares: int = 8, bits: int = 8) -> Path:
    """A two-tone checkerboard (sRGB-encoded 0.9 and 0.1): minification shows as its average. 16 bits: an
    image Cycles converts to linear on loading, as Lantern filters every image (8-bit sRGB images Cycles
    interpolates before decoding, which darkens their edges: a convention difference, BENCHMARKS.md)."""
    cell = size // squares
    y, x = np.mgrid[0:size, 0:size]
    on = ((x // cell + y // cell) % 2).astype(bool)
    rgb = np.where(on[..., None], np.array([0.9, 0.85, 0.8]), np.array([0.1, 0.12, 0.15]))
    return _write_png(ASSETS / f"checker_{size}_{squares}_{bits}.png", rgb, bits)


def bumps_normal_map(size: int = 256, bumps: int = 8) -> Path:
    """A tangent-space normal map of a grid of round bumps (OpenGL convention, +Y up, as Blender's)."""
    t = (np.arange(size) + 0.5) / size * bumps * 2.0 * np.pi
    u, v = np.meshgrid(t, t[::-1])  # row 0 is the top of the image, v = 1
    amplitude = 0.35
    dx = amplitude * np.cos(u) * np.sin(v)
    dy = amplitude * np.sin(u) * np.cos(v)
    n = np.stack([-dx, -dy, np.ones_like(dx)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return _write_png(ASSETS / f"bumps_{size}_{bumps}.png", n * 0.5 + 0.5)


def leaf_alpha(size: int = 256, holes: int = 5) -> Path:
    """An RGBA cut-out: a green sheet with round holes of alpha 0 (and soft 1-pixel edges)."""
    y, x = np.mgrid[0:size, 0:size] + 0.5
    cell = size / holes
    dx = (x % cell) - cell / 2
    dy = (y % cell) - cell / 2
    r = np.sqrt(dx * dx + dy * dy)
    alpha = np.clip(r - cell * 0.3, 0.0, 1.0)
    rgba = np.concatenate([np.broadcast_to([0.2, 0.6, 0.15], (size, size, 3)), alpha[..., None]], axis=-1)
    return _write_png(ASSETS / f"leaf_{size}_{holes}.png", rgba)
