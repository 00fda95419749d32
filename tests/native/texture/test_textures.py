"""Textures: conversion to scene-linear MIP chains (against OpenImageIO-independent numpy), the disk cache,
bad images, and the device lookup against a float64 numpy bilinear / trilinear reference."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest
import warp as wp

pytest.importorskip("OpenImageIO")  # (absent on the GPU machine: images are read here)

from native.ooc.texture_cache import build_textures
from native.texture.device_textures import CLIP, EXTEND, MIRROR, REPEAT, TextureBinding, Textures, texture_lookup
from native.texture.mip_cache import MISSING_COLOR, cache_dir, load_mip_chain
from tests.conftest import devices


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LANTERN_TEXTURE_CACHE", str(tmp_path / "cache"))


def srgb_to_linear(c):
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def write_png(path, rgb_u8: np.ndarray, palette: bool = False) -> None:
    """A PNG written by hand (8-bit RGB, or indexed with a palette), so the reader is tested on real bytes."""
    h, w, channels = rgb_u8.shape
    if channels == 4:  # RGBA, straight alpha as PNG stores it
        rows = rgb_u8.reshape(h, w * 4)
        header = struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0)
        extra = []
    elif palette:
        colors, index = np.unique(rgb_u8.reshape(-1, 3), axis=0, return_inverse=True)
        rows = index.reshape(h, w).astype(np.uint8)
        header = struct.pack(">IIBBBBB", w, h, 8, 3, 0, 0, 0)
        extra = [(b"PLTE", colors.astype(np.uint8).tobytes())]
    else:
        rows = rgb_u8.reshape(h, w * 3)
        header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
        extra = []
    raw = b"".join(b"\x00" + rows[y].tobytes() for y in range(h))
    chunk = lambda tag, data: struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))
    body = chunk(b"IHDR", header) + b"".join(chunk(t, d) for t, d in extra) + chunk(b"IDAT", zlib.compress(raw)) \
        + chunk(b"IEND", b"")
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + body)


def test_srgb_png_becomes_linear_and_is_cached(tmp_path):
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, (16, 32, 3), dtype=np.uint8)
    write_png(tmp_path / "a.png", image)
    chain = load_mip_chain("a", "sRGB", path=str(tmp_path / "a.png"))
    assert not chain.warnings and chain.width == 32 and chain.height == 16 and len(chain.levels) == 6
    # an 8-bit sRGB image stays encoded (Cycles interpolates such images before decoding them)
    assert chain.srgb_encoded
    assert np.abs(chain.levels[0][..., :3].astype(np.float64) - image / 255.0).max() < 2e-3  # float16 rounding
    assert (chain.levels[0][..., 3] == 1).all()
    expected = srgb_to_linear(image / 255.0)
    # coarser levels (linear) average what Cycles' lookups of it give: decode(interpolated encoded values),
    # which the decode's convexity makes no brighter than the linear average; then box filters keep the mean
    level_1 = chain.levels[1][..., :3].astype(np.float64).mean()
    assert 0.7 * expected.mean() < level_1 <= expected.mean() * (1 + 2e-3)  # (white noise: every edge darkens)
    for level in chain.levels[2:]:
        assert level[..., :3].astype(np.float64).mean() == pytest.approx(level_1, rel=2e-3)
    files = sorted(cache_dir().glob("*.tx"))
    assert len(files) == 1
    stamp = files[0].stat().st_mtime_ns
    again = load_mip_chain("a", "sRGB", path=str(tmp_path / "a.png"))
    assert np.array_equal(again.levels[0], chain.levels[0]) and files[0].stat().st_mtime_ns == stamp
    raw = load_mip_chain("a", "Non-Color", path=str(tmp_path / "a.png"))
    assert np.abs(raw.levels[0][..., :3].astype(np.float64) - image / 255.0).max() < 2e-3
    assert len(list(cache_dir().glob("*.tx"))) == 2  # another color space, another cache entry


def test_palette_png_reads_like_rgb(tmp_path):
    image = np.zeros((8, 8, 3), np.uint8)
    image[::2] = (200, 30, 90)
    image[1::2] = (10, 250, 0)
    write_png(tmp_path / "rgb.png", image)
    write_png(tmp_path / "palette.png", image, palette=True)
    a = load_mip_chain("rgb", "sRGB", path=str(tmp_path / "rgb.png"))
    b = load_mip_chain("palette", "sRGB", path=str(tmp_path / "palette.png"))
    assert not b.warnings and np.array_equal(a.levels[0], b.levels[0])


def test_missing_and_broken_images_render_magenta_with_a_warning(tmp_path):
    missing = load_mip_chain("gone", "sRGB", path=str(tmp_path / "nowhere.png"))
    (tmp_path / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    broken = load_mip_chain("broken", "sRGB", path=str(tmp_path / "broken.png"))
    for chain, name in ((missing, "gone"), (broken, "broken")):
        assert np.array_equal(chain.levels[0].reshape(4), np.float16(MISSING_COLOR))
        assert len(chain.warnings) == 1 and f"'{name}'" in chain.warnings[0] and "magenta" in chain.warnings[0]


def test_nan_pixels_become_black_with_a_warning():
    pixels = np.full((4, 4, 4), 0.5, np.float32)
    pixels[1, 2, 0] = np.nan
    pixels[3, 3, 1] = np.inf
    chain = load_mip_chain("nan", "Linear Rec.709", pixels=pixels, alpha_mode="none")
    assert np.isfinite(chain.levels[0].astype(np.float32)).all()
    assert chain.warnings and "2 pixels" in chain.warnings[0]
    # rows arrive bottom-up (Blender's order) and are stored top-down
    assert (chain.levels[0][3 - 1, 2, :3] == 0).all() and (chain.levels[0][0, 3, :3] == 0).all()


def test_straight_alpha_is_premultiplied_for_filtering():
    """A transparent texel's color must not bleed into its opaque neighbour's filtered value."""
    pixels = np.zeros((2, 2, 4), np.float32)
    pixels[..., :3] = (1.0, 0.0, 0.0)
    pixels[0, 0] = (0.0, 1.0, 0.0, 0.0)  # fully transparent green
    pixels[..., 3] = np.where((np.arange(4).reshape(2, 2) == 0), 0.0, 1.0)
    chain = load_mip_chain("alpha", "Linear Rec.709", pixels=pixels, alpha_mode="straight")
    top = chain.levels[-1].astype(np.float64)[0, 0]
    assert chain.associated and top[3] == pytest.approx(0.75) and top[1] == pytest.approx(0.0)
    assert top[0] / top[3] == pytest.approx(1.0, abs=1e-3)  # unassociated: pure red


@wp.kernel
def lookup_kernel(t: Textures, tex: int, uv: wp.array(dtype=wp.vec2), lod: wp.array(dtype=float),
                  out: wp.array(dtype=wp.vec4)):
    i = wp.tid()
    out[i] = texture_lookup(t, tex, uv[i][0], uv[i][1], lod[i])


def reference_bilinear(level: np.ndarray, mode: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    h, w, _ = level.shape
    x = u * w - 0.5
    y = (1 - v) * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    ax, ay = (x - x0)[:, None], (y - y0)[:, None]

    def wrap(i, n):
        if mode == REPEAT:
            return i % n, np.ones_like(i, bool)
        if mode == EXTEND:
            return np.clip(i, 0, n - 1), np.ones_like(i, bool)
        if mode == CLIP:
            return np.clip(i, 0, n - 1), (i >= 0) & (i < n)
        m = i % (2 * n)
        return np.where(m >= n, 2 * n - 1 - m, m), np.ones_like(i, bool)

    def fetch(xi, yi):
        (xw, xin), (yw, yin) = wrap(xi, w), wrap(yi, h)
        return level[yw, xw] * (xin & yin)[:, None]

    return (fetch(x0, y0) * (1 - ax) + fetch(x0 + 1, y0) * ax) * (1 - ay) + \
        (fetch(x0, y0 + 1) * (1 - ax) + fetch(x0 + 1, y0 + 1) * ax) * ay


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("extension", ["repeat", "extend", "clip", "mirror"])
@pytest.mark.parametrize("side", [8, 64], ids=["tiled", "packed"])
def test_trilinear_lookup_matches_numpy(device, extension, side):
    """Through tiles of 8 (level 0 a 8 x 4 grid of them, its right column and bottom row padded: 64 x 36 is not
    a multiple of 8 high) and through one packed tail tile."""
    rng = np.random.default_rng(5)
    pixels = rng.uniform(0, 1, (36, 64, 4)).astype(np.float32)
    chain = load_mip_chain("noise", "Non-Color", pixels=pixels, alpha_mode="channel_packed")
    t = build_textures([TextureBinding(load_mip_chain("other", "Non-Color", pixels=pixels[:4, :4])),
                        TextureBinding(chain, "linear", extension)], device, side)
    n = 4000
    uv = rng.uniform(-1.5, 2.5, (n, 2))
    lod_base = rng.uniform(-12.0, 0.0, n)  # from finer than a texel to the whole image
    out = wp.zeros(n, dtype=wp.vec4, device=device)
    wp.launch(lookup_kernel, dim=n, device=device,
              inputs=[t, 1, wp.array(uv.astype(np.float32), dtype=wp.vec2, device=device),
                      wp.array(lod_base.astype(np.float32), dtype=float, device=device), out])
    levels = [level.astype(np.float64) for level in chain.levels]
    mode = {"repeat": REPEAT, "extend": EXTEND, "clip": CLIP, "mirror": MIRROR}[extension]
    lod = np.clip(lod_base + 0.5 * np.log2(64 * 36), 0, len(levels) - 1)
    l0 = np.floor(lod).astype(int)
    blend = (lod - l0)[:, None]
    expected = np.zeros((n, 4))
    for k in range(len(levels)):
        here = l0 == k
        if here.any():
            a = reference_bilinear(levels[k], mode, uv[here, 0], uv[here, 1])
            b = reference_bilinear(levels[min(k + 1, len(levels) - 1)], mode, uv[here, 0], uv[here, 1])
            expected[here] = a * (1 - blend[here]) + b * blend[here]
    if mode == CLIP:
        outside = (uv < 0).any(axis=1) | (uv > 1).any(axis=1)
        expected[outside] = 0.0
    assert np.abs(out.numpy() - expected).max() < 1e-4


@pytest.mark.parametrize("device", devices())
def test_closest_reads_level_zero_texels(device):
    pixels = np.arange(4 * 8 * 4, dtype=np.float32).reshape(4, 8, 4) / 128.0
    chain = load_mip_chain("steps", "Non-Color", pixels=pixels, alpha_mode="channel_packed")
    t = build_textures([TextureBinding(chain, "closest", "repeat")], device)
    uv = np.array([[0.01, 0.99], [0.51, 0.26], [1.01, 0.74]], np.float32)
    out = wp.zeros(3, dtype=wp.vec4, device=device)
    wp.launch(lookup_kernel, dim=3, device=device, inputs=[t, 0, wp.array(uv, dtype=wp.vec2, device=device),
                                                           wp.array(np.zeros(3, np.float32), dtype=float,
                                                                    device=device), out])
    top_down = pixels[::-1]
    expected = [top_down[0, 0], top_down[2, 4], top_down[1, 0]]
    assert np.allclose(out.numpy(), expected, atol=1e-3)


def test_images_above_the_size_limit_are_resized_with_a_warning(tmp_path, monkeypatch):
    """(The limit is lowered here: a real 16k image would take the test minutes to write.)"""
    import native.texture.mip_cache as mip_cache

    monkeypatch.setattr(mip_cache, "MAX_SIZE", 32)
    image = np.zeros((64, 128, 3), np.uint8)
    image[:, 64:] = 255
    write_png(tmp_path / "big.png", image)
    chain = load_mip_chain("big", "Non-Color", path=str(tmp_path / "big.png"))
    assert (chain.width, chain.height) == (32, 16)
    assert len(chain.warnings) == 1 and "'big'" in chain.warnings[0] and "128x64" in chain.warnings[0]
    assert chain.levels[0][..., 0].astype(np.float64).mean() == pytest.approx(0.5, abs=0.02)


def test_straight_alpha_png_keeps_its_color_where_transparent(tmp_path):
    """A PNG's color is straight: where alpha is 0 it still holds a color, which must not reach the filtered
    texture premultiplied twice (OpenImageIO premultiplies on reading unless asked not to)."""
    image = np.zeros((4, 4, 4), np.uint8)
    image[..., :3] = (0, 200, 0)
    image[..., 3] = 255
    image[:, :2, 3] = 64  # the left half a quarter opaque, still green
    write_png(tmp_path / "rgba.png", image)
    chain = load_mip_chain("rgba", "Non-Color", path=str(tmp_path / "rgba.png"))
    level = chain.levels[0].astype(np.float64)
    assert chain.associated
    assert np.allclose(level[:, :2, 1] / level[:, :2, 3], 200 / 255, atol=3e-3)  # straight green, once premultiplied
    assert np.allclose(level[:, :2, 3], 64 / 255, atol=2e-3)
