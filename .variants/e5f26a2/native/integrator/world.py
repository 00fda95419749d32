"""The world: a constant color, or an equirectangular environment map importance-sampled as Cycles' world
MIS does (``kernel/light/background.h``).

Direction ↔ map: Cycles' equirectangular convention, u = 0.5 - atan2(y, x) / 2pi and v = 1 - acos(z) / pi
(v = 1 is the zenith, the image's top row), after the Mapping node's rotation (``to_map``). The sampling
distribution is the map's luminance times sin(theta), piecewise constant over the texels of a MIP level no
wider than ``SAMPLING_WIDTH``: a marginal CDF over rows and a conditional CDF per row. The solid-angle pdf is
p(u, v) / (2 pi^2 sin(theta)).
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..texture.device_textures import NO_FILTER_LOD, Textures, texture_lookup
from ..texture.mip_cache import MipChain

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

SAMPLING_WIDTH = 1024
_LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


@wp.struct
class World:
    color: wp.vec3  # constant radiance (no map), or the map's multiplier (strength)
    has_map: int
    texture: int
    to_map: wp.mat33  # world direction -> map direction (a rotation)
    marginal_cdf: wp.array(dtype=float)  # rows + 1 entries, 0 ... 1
    conditional_cdf: wp.array(dtype=float)  # rows x (cols + 1)
    row_weight: wp.array(dtype=float)  # each row's share (pdf of the row)
    texel_weight: wp.array(dtype=float)  # rows x cols, each texel's share within its row
    rows: int
    cols: int


def build_world(color, device, chain: MipChain | None = None, texture: int = -1, to_map=None) -> World:
    """The device world: ``color`` alone, or ``chain`` (texture index ``texture``) scaled by ``color``."""
    w = World()
    w.color = wp.vec3(*[float(c) for c in color])
    w.has_map = int(chain is not None)
    w.texture = int(texture)
    w.to_map = wp.mat33(np.asarray(to_map if to_map is not None else np.eye(3), np.float32))
    if chain is None:
        one = wp.array(np.ones(2, np.float32), dtype=float, device=device)
        w.marginal_cdf = w.conditional_cdf = w.row_weight = w.texel_weight = one
        w.rows = w.cols = 1
        return w
    marginal, conditional, rows_pdf, texels_pdf = sampling_tables(chain)
    w.rows, w.cols = texels_pdf.shape
    arr = lambda a: wp.array(np.ascontiguousarray(a, np.float32).ravel(), dtype=float, device=device)
    w.marginal_cdf, w.conditional_cdf = arr(marginal), arr(conditional)
    w.row_weight, w.texel_weight = arr(rows_pdf), arr(texels_pdf)
    return w


def sampling_tables(chain: MipChain):
    """(marginal CDF [R+1], conditional CDFs [R, C+1], row pmf [R], texel pmf within row [R, C]) from the
    finest level no wider than SAMPLING_WIDTH. A black map samples uniformly in (u, v)."""
    level = next((lv for lv in chain.levels if lv.shape[1] <= SAMPLING_WIDTH), chain.levels[-1])
    rgb = np.maximum(level[..., :3].astype(np.float64), 0.0)
    rows, cols = rgb.shape[:2]
    v_centre = 1.0 - (np.arange(rows) + 0.5) / rows  # row 0 is the top (v near 1)
    weight = (rgb @ _LUMINANCE) * np.sin(math.pi * v_centre)[:, None]
    weight = np.where(np.isfinite(weight), weight, 0.0)
    # Rows are sampled bottom (v = 0) to top so that the sampled v grows with the random number.
    weight = weight[::-1]
    row_sum = weight.sum(axis=1)
    empty = row_sum <= 0
    texel_pmf = np.where(empty[:, None], 1.0 / cols, weight / np.where(empty, 1.0, row_sum)[:, None])
    total = row_sum.sum()
    row_pmf = row_sum / total if total > 0 else np.full(rows, 1.0 / rows)
    conditional = np.concatenate([np.zeros((rows, 1)), np.cumsum(texel_pmf, axis=1)], axis=1)
    conditional[:, -1] = 1.0
    marginal = np.concatenate([[0.0], np.cumsum(row_pmf)])
    marginal[-1] = 1.0
    return marginal, conditional, row_pmf, texel_pmf


@wp.func
def direction_to_uv(d: wp.vec3) -> wp.vec2:
    u = 0.5 - wp.atan2(d[1], d[0]) / (2.0 * wp.pi)
    v = 1.0 - wp.acos(wp.clamp(d[2], -1.0, 1.0)) / wp.pi
    return wp.vec2(u, v)


@wp.func
def uv_to_direction(u: float, v: float) -> wp.vec3:
    phi = wp.pi - 2.0 * wp.pi * u
    theta = wp.pi * (1.0 - v)
    s = wp.sin(theta)
    return wp.vec3(s * wp.cos(phi), s * wp.sin(phi), wp.cos(theta))


@wp.func
def world_radiance(w: World, tex: Textures, d: wp.vec3) -> wp.vec3:
    if w.has_map == 0:
        return w.color
    uv = direction_to_uv(wp.normalize(w.to_map * d))
    c = texture_lookup(tex, w.texture, uv[0], uv[1], NO_FILTER_LOD)
    return wp.cw_mul(w.color, wp.vec3(c[0], c[1], c[2]))


@wp.func
def find_interval(cdf: wp.array(dtype=float), first: int, n: int, x: float) -> int:
    """The i in [0, n) with cdf[first + i] <= x < cdf[first + i + 1] (cdf has n + 1 entries from ``first``)."""
    lo = int(0)
    hi = n
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if cdf[first + mid] <= x:
            lo = mid
        else:
            hi = mid
    return lo


@wp.func
def world_pdf(w: World, d: wp.vec3) -> float:
    """Solid-angle pdf of ``world_sample`` drawing direction ``d`` (0 without a map)."""
    if w.has_map == 0:
        return 0.0
    uv = direction_to_uv(wp.normalize(w.to_map * d))
    sin_theta = wp.sin(wp.pi * uv[1])
    if sin_theta <= 0.0:
        return 0.0
    row = wp.clamp(int(uv[1] * float(w.rows)), 0, w.rows - 1)
    col = wp.clamp(int((uv[0] - wp.floor(uv[0])) * float(w.cols)), 0, w.cols - 1)
    density = w.row_weight[row] * w.texel_weight[row * w.cols + col] * float(w.rows * w.cols)
    return density / (2.0 * wp.pi * wp.pi * sin_theta)


@wp.func
def world_sample(w: World, tex: Textures, u1: float, u2: float):
    """(direction, radiance, solid-angle pdf) of one direction drawn from the map's distribution."""
    row = find_interval(w.marginal_cdf, 0, w.rows, u2)
    lo = w.marginal_cdf[row]
    dv = (u2 - lo) / wp.max(w.marginal_cdf[row + 1] - lo, 1.0e-30)
    v = (float(row) + wp.clamp(dv, 0.0, 1.0)) / float(w.rows)
    base = row * (w.cols + 1)
    col = find_interval(w.conditional_cdf, base, w.cols, u1)
    lo_u = w.conditional_cdf[base + col]
    du = (u1 - lo_u) / wp.max(w.conditional_cdf[base + col + 1] - lo_u, 1.0e-30)
    u = (float(col) + wp.clamp(du, 0.0, 1.0)) / float(w.cols)
    d_map = uv_to_direction(u, v)
    d = wp.transpose(w.to_map) * d_map
    sin_theta = wp.sin(wp.pi * v)
    pdf = float(0.0)
    if sin_theta > 0.0:
        density = w.row_weight[row] * w.texel_weight[row * w.cols + col] * float(w.rows * w.cols)
        pdf = density / (2.0 * wp.pi * wp.pi * sin_theta)
    return d, world_radiance(w, tex, d), pdf
