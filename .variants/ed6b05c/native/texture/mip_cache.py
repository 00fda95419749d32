"""Images → scene-linear RGBA MIP chains, converted once and cached on disk as OpenImageIO tiled textures.

Every image is read by OpenImageIO (any format it reads: PNG with palettes, 16-bit TIFF, EXR, HDR...),
converted from its Blender color space to scene-linear Rec.709 (``Non-Color`` data stays as it is), given
four channels, cleaned of NaN and infinities (a named warning: Blender would render them as black or
fireflies), and MIP-mapped by ``maketx``'s box filter in linear light, where averaging is energy-preserving.
The ``.tx`` file is keyed by the source's path, size and modification time (or by the pixels' hash) and the
color space, so the next render, and the next frame, read it back without converting again.

An image that cannot be read renders magenta (Blender's missing-texture color) and its warning names it.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CACHE_VERSION = 2  # 2: straight-alpha files read unassociated (1 premultiplied them twice)
MAX_SIZE = 8192  # the largest side kept: a 16k image is resized (8 GB of half RGBA pyramid is no texture)
MISSING_COLOR = (1.0, 0.0, 1.0, 1.0)
# Blender color space names → OpenImageIO's built-in (ACES studio) config names; None: scene-linear Rec.709.
_TO_LINEAR_FROM = {
    "srgb": "sRGB Encoded Rec.709 (sRGB)",
    "rec.1886": "Gamma 2.4 Encoded Rec.709",
    "display p3": "sRGB Encoded P3-D65",
    "linear rec.709": None, "linear": None, "scene_linear": None, "non-color": None, "raw": None,
    "acescg": "ACEScg", "aces2065-1": "ACES2065-1", "linear rec.2020": "Linear Rec.2020",
    "linear p3-d65": "Linear P3-D65",
}
LINEAR_TARGET = "Linear Rec.709 (sRGB)"


@dataclass
class MipChain:
    """Level 0 first, each float16 [H, W, 4], rows top-down as stored (v = 1 is row 0)."""

    name: str
    levels: list[np.ndarray]
    warnings: list[str] = field(default_factory=list)
    associated: bool = False  # color premultiplied by alpha (filtered so), to divide out after a lookup
    srgb_encoded: bool = False  # level 0 kept sRGB-encoded, decoded after interpolation (8-bit sRGB images)

    @property
    def width(self) -> int:
        return int(self.levels[0].shape[1])

    @property
    def height(self) -> int:
        return int(self.levels[0].shape[0])

    @property
    def nbytes(self) -> int:
        return sum(level.nbytes for level in self.levels)


def cache_dir() -> Path:
    """``$LANTERN_TEXTURE_CACHE``, else the user's cache folder."""
    override = os.environ.get("LANTERN_TEXTURE_CACHE")
    base = Path(override) if override else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / \
        "lantern" / "textures"
    base.mkdir(parents=True, exist_ok=True)
    return base


def missing_chain(name: str, problem: str) -> MipChain:
    return MipChain(name, [np.array([[MISSING_COLOR]], np.float16)],
                    [f"Image '{name}': {problem}; rendered magenta"])


def load_mip_chain(name: str, colorspace: str = "sRGB", path: str | None = None,
                   pixels: np.ndarray | None = None, alpha_mode: str = "straight") -> MipChain:
    """The MIP chain of the image at ``path`` or of ``pixels`` (float32 [H, W, C], rows bottom-up as Blender
    holds them, already in ``colorspace``'s encoding). ``alpha_mode`` is Blender's: "straight" color is
    premultiplied here so that filtering does not bleed the color of transparent pixels (Cycles does the
    same), "premul" already is, "channel_packed" alpha is unrelated data, "none" alpha is ignored (1).
    Never raises for a bad image: it comes back magenta with a warning."""
    warnings = []
    alpha_mode = alpha_mode.lower()
    space = _TO_LINEAR_FROM.get(colorspace.lower(), "unknown")
    if space == "unknown":
        warnings.append(f"Image '{name}': color space '{colorspace}' is read as scene-linear Rec.709")
        space = None
    try:
        key = _cache_key(f"{colorspace.lower()}|{alpha_mode}", path, pixels)
    except OSError as err:
        return missing_chain(name, f"cannot read {path} ({err.strerror or err})")
    tx = cache_dir() / f"{key}.tx"
    if not tx.exists():
        source = _read_source(path, pixels)
        if source is None or source.has_error:
            detail = (source.geterror() if source is not None else "") or "unreadable"
            return missing_chain(name, f"cannot read {path or 'its pixels'} ({detail.strip().splitlines()[0]})")
        made, problems = _convert(source, space, alpha_mode)
        warnings += [f"Image '{name}': {p}" for p in problems]
        if made is None:
            return missing_chain(name, "has no pixels")
        _write_tx(made, tx)
    levels = _read_levels(tx)
    if not levels:
        tx.unlink(missing_ok=True)
        return missing_chain(name, "its cached MIP chain could not be read")
    encoded = space == _TO_LINEAR_FROM["srgb"] and _is_integer_image(path)
    associated = alpha_mode in ("straight", "premul")
    if encoded:
        levels = _cycles_consistent_levels(levels, associated)
    return MipChain(name, levels, warnings, associated=associated, srgb_encoded=encoded)


def _is_integer_image(path: str | None) -> bool:
    """An 8- or 16-bit file: Cycles keeps such sRGB images encoded and interpolates them so (measured here:
    with 16-bit PNGs too, the edges of a checkerboard's squares come out as Cycles' only so)."""
    import OpenImageIO as oiio

    if path is None:
        return False
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        return False
    try:
        fmt = inp.spec().format
        return fmt == oiio.UINT8 or fmt == oiio.UINT16
    finally:
        inp.close()


def _cycles_consistent_levels(levels: list[np.ndarray], associated: bool) -> list[np.ndarray]:
    """Level 0 sRGB-encoded (lookups interpolate it, then decode: Cycles' magnified look), and the coarser
    levels the averages of exactly that function: level 1 integrates decode(bilinear(encoded level 0)) over
    each of its texels by 4 x 4 points, the rest box-filter level 1. So a minified lookup converges to what
    Cycles' unfiltered samples average to (its edges darker than linear light's; on the grazing checkerboard
    the two differ by 0.4% in the mean)."""
    encoded = _srgb_encode(levels[0], associated).astype(np.float32)
    if len(levels) == 1:
        return [encoded.astype(np.float16)]
    h, w = encoded.shape[:2]
    out = [encoded.astype(np.float16)]
    h1, w1 = levels[1].shape[:2]
    # points at texel-space offsets (k + 0.5) / 4 - 0.5 around each level-0 texel centre, so 4 x 4 per texel
    total = np.zeros((h, w, 4), np.float64)
    for oy in (-0.375, -0.125, 0.125, 0.375):
        for ox in (-0.375, -0.125, 0.125, 0.375):
            total += _decoded_bilinear(encoded, ox, oy, associated)
    per_texel = total / 16.0
    level = _box_to(per_texel, h1, w1)
    out.append(level.astype(np.float16))
    for target in levels[2:]:
        level = _box_to(level, target.shape[0], target.shape[1])
        out.append(level.astype(np.float16))
    return out


def _decoded_bilinear(encoded: np.ndarray, ox: float, oy: float, associated: bool) -> np.ndarray:
    """decode(bilinear interpolation of ``encoded`` at every texel centre + (ox, oy) texels), wrapping."""
    x0, fx = (0, ox) if ox >= 0 else (-1, 1.0 + ox)
    y0, fy = (0, oy) if oy >= 0 else (-1, 1.0 + oy)
    a = np.roll(encoded, (-y0, -x0), axis=(0, 1))
    b = np.roll(a, -1, axis=1)
    c = np.roll(a, -1, axis=0)
    d = np.roll(b, -1, axis=0)
    v = (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy
    alpha = v[..., 3:4]
    scale = np.where(alpha > 0, alpha, 1.0) if associated else np.ones_like(alpha)
    e = np.clip(v[..., :3] / scale, 0.0, None)
    linear = np.where(e <= 0.04045, e / 12.92, ((e + 0.055) / 1.055) ** 2.4)
    return np.concatenate([linear * scale, alpha], axis=-1)


def _box_to(level: np.ndarray, height: int, width: int) -> np.ndarray:
    """Box-average ``level`` down to height x width (each output texel the mean of its block)."""
    h, w = level.shape[:2]
    ys = np.linspace(0, h, height + 1).round().astype(int)
    xs = np.linspace(0, w, width + 1).round().astype(int)
    rows = np.add.reduceat(level, ys[:-1], axis=0) / np.diff(ys)[:, None, None]
    return np.add.reduceat(rows, xs[:-1], axis=1) / np.diff(xs)[None, :, None]


def _srgb_encode(level: np.ndarray, associated: bool) -> np.ndarray:
    """Linear RGBA → sRGB-encoded color (premultiplied again where it was): lookups interpolate the encoded
    values, then decode, as Cycles does with byte images when it magnifies them."""
    data = level.astype(np.float32)
    alpha = data[..., 3:4]
    scale = np.where(alpha > 0, alpha, 1.0) if associated else np.ones_like(alpha)
    c = np.maximum(np.where(alpha > 0, data[..., :3] / scale, 0.0) if associated else data[..., :3], 0.0)
    encoded = np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1.0 / 2.4) - 0.055)
    return np.concatenate([encoded * scale, alpha], axis=-1).astype(np.float16)


def _cache_key(conversion: str, path: str | None, pixels: np.ndarray | None) -> str:
    h = hashlib.sha1(f"v{CACHE_VERSION}|{conversion}|".encode())
    if path is not None:
        st = os.stat(path)
        h.update(f"{os.path.realpath(path)}|{st.st_size}|{st.st_mtime_ns}".encode())
    else:
        data = np.ascontiguousarray(pixels, np.float32)
        h.update(str(data.shape).encode())
        h.update(data.tobytes())
    return h.hexdigest()


def _read_source(path: str | None, pixels: np.ndarray | None):
    import OpenImageIO as oiio

    if path is not None:
        # OpenImageIO premultiplies straight-alpha files (PNG, TGA...) on reading unless told not to; Blender's
        # alpha mode says what the file holds, and the conversion below premultiplies after decoding colors
        config = oiio.ImageSpec()
        config.attribute("oiio:UnassociatedAlpha", 1)
        buf = oiio.ImageBuf(str(path), 0, 0, config)
        buf.read(force=True)  # palette PNGs come in expanded to RGB(A)
        return buf
    if pixels is None or pixels.size == 0:
        return None
    data = np.ascontiguousarray(np.asarray(pixels, np.float32)[::-1])  # Blender's rows are bottom-up
    if data.ndim == 2:
        data = data[..., None]
    return oiio.ImageBuf(data)


def _convert(source, space: str | None, alpha_mode: str):
    """(RGBA float ImageBuf in scene-linear, problems) of a source image."""
    import OpenImageIO as oiio

    spec = source.spec()
    if spec.width <= 0 or spec.height <= 0:
        return None, []
    problems = []
    largest = max(spec.width, spec.height)
    if largest > MAX_SIZE:
        width = max(1, round(spec.width * MAX_SIZE / largest))
        height = max(1, round(spec.height * MAX_SIZE / largest))
        source = oiio.ImageBufAlgo.resize(source, roi=oiio.ROI(0, width, 0, height, 0, 1, 0, spec.nchannels))
        problems.append(f"{spec.width}x{spec.height} is larger than {MAX_SIZE} on a side; rendered at "
                        f"{width}x{height}")
        spec = source.spec()
    pixels = source.get_pixels(oiio.FLOAT)[:, :, :]
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    channels = pixels.shape[2]
    alpha_channel = spec.alpha_channel if spec.alpha_channel >= 0 else (3 if channels >= 4 else
                                                                       (1 if channels == 2 else -1))
    if channels >= 3:
        rgb = pixels[..., :3]
    else:
        rgb = np.repeat(pixels[..., :1], 3, axis=2)
    alpha = pixels[..., alpha_channel] if alpha_channel >= 0 and alpha_mode != "none" else \
        np.ones(rgb.shape[:2], np.float32)
    finite = np.isfinite(rgb).all(axis=2) & np.isfinite(alpha)
    if not finite.all():
        problems.append(f"{int((~finite).sum())} pixels are NaN or infinite; rendered black")
        rgb = np.where(finite[..., None], rgb, 0.0)
        alpha = np.where(finite, alpha, 1.0)
    buf = oiio.ImageBuf(np.ascontiguousarray(rgb, np.float32))
    if space is not None:
        converted = oiio.ImageBufAlgo.colorconvert(buf, space, LINEAR_TARGET)
        if converted.has_error:
            problems.append(f"color conversion failed ({converted.geterror()}); read as linear")
        else:
            buf = converted
    linear = buf.get_pixels(oiio.FLOAT)
    if alpha_mode == "straight":
        linear = linear * np.clip(alpha, 0.0, 1.0)[..., None]
    rgba = np.concatenate([linear, alpha[..., None].astype(np.float32)], axis=2)
    return oiio.ImageBuf(np.ascontiguousarray(rgba)), problems


def _write_tx(buf, target: Path) -> None:
    """maketx into a temporary name, then an atomic rename: concurrent renders (a farm) never read a half file."""
    import OpenImageIO as oiio

    config = oiio.ImageSpec()
    config.attribute("maketx:filtername", "box")
    config.attribute("maketx:fixnan", "black")
    temporary = target.with_suffix(f".{os.getpid()}.tmp.tx")
    if not oiio.ImageBufAlgo.make_texture(oiio.MakeTxTexture, buf, str(temporary), config):
        raise OSError(f"maketx failed for {target.name}: {oiio.geterror()}")
    os.replace(temporary, target)


def _read_levels(tx: Path) -> list[np.ndarray]:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(tx))
    if inp is None:
        return []
    levels = []
    try:
        level = 0
        while inp.seek_subimage(0, level):
            spec = inp.spec()
            data = inp.read_image(0, level, 0, 4, "half")
            if data is None:
                return []
            levels.append(np.ascontiguousarray(np.asarray(data, np.float16).reshape(spec.height, spec.width, 4)))
            level += 1
    finally:
        inp.close()
    return levels
