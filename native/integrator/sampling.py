"""Sampling helpers shared by the integrator kernels, and the pixel filter table.

Random numbers: Warp's counter-based PCG (``wp.rand_init`` / ``wp.randf``), seeded per pixel by a hash
of (scene seed, pixel) and offset by the sample index, so a pixel's sample k is the same on CPU and GPU
and independent of tiling and of how many passes came before.
"""

from __future__ import annotations

import numpy as np
import warp as wp

FILTER_TABLE_SIZE = 256
LOWBIAS32_MULTIPLIER_2 = 0x846CA68B - (1 << 32)  # as a signed 32-bit literal, so Warp emits no narrowing


@wp.func
def hash_pixel(seed: int, pixel: int) -> int:
    """A well-mixed 32-bit hash (lowbias32 by C. Wellons) of seed and pixel."""
    h = wp.uint32(seed) * wp.uint32(1664525) + wp.uint32(pixel) + wp.uint32(1013904223)
    h = h ^ (h >> wp.uint32(16))
    h = h * wp.uint32(0x7FEB352D)
    h = h ^ (h >> wp.uint32(15))
    h = h * wp.uint32(LOWBIAS32_MULTIPLIER_2)
    h = h ^ (h >> wp.uint32(16))
    return int(h >> wp.uint32(1))


@wp.func
def sample_cosine_hemisphere(n: wp.vec3, u1: float, u2: float) -> wp.vec3:
    """Cosine-weighted direction about n (Malley's method on a concentric-free polar disk)."""
    r = wp.sqrt(u1)
    phi = 2.0 * wp.pi * u2
    x = r * wp.cos(phi)
    y = r * wp.sin(phi)
    z = wp.sqrt(wp.max(0.0, 1.0 - u1))
    # Frisvad-style orthonormal basis (Duff et al. 2017, branchless)
    sign = 1.0
    if n[2] < 0.0:
        sign = -1.0
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    t = wp.vec3(1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0])
    s = wp.vec3(b, sign + n[1] * n[1] * a, -n[1])
    return wp.normalize(x * t + y * s + z * n)


@wp.func
def sample_filter(table: wp.array(dtype=float), u: float) -> float:
    """Offset from the pixel center drawn from the filter's 1D density (inverse CDF, linear lookup)."""
    x = u * float(FILTER_TABLE_SIZE - 1)
    i = wp.min(int(x), FILTER_TABLE_SIZE - 2)
    f = x - float(i)
    return table[i] * (1.0 - f) + table[i + 1] * f


@wp.func
def luminance(c: wp.vec3) -> float:
    return 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]


def blackman_harris_filter_table(width: float) -> np.ndarray:
    """Inverse CDF of Cycles' Blackman-Harris pixel filter of ``width`` pixels, sampled separably in x
    and y as Cycles does (filter importance sampling; every sample then has weight 1). As in Cycles'
    ``film.cpp``, the Blackman-Harris window spans twice the user's width: offsets reach +-width."""
    span = 2.0 * max(float(width), 1e-6)
    x = np.linspace(-0.5 * span, 0.5 * span, 4096)
    v = 2.0 * np.pi * (x / span + 0.5)
    density = 0.35875 - 0.48829 * np.cos(v) + 0.14128 * np.cos(2 * v) - 0.01168 * np.cos(3 * v)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(x))])
    cdf /= cdf[-1]
    return np.interp(np.linspace(0.0, 1.0, FILTER_TABLE_SIZE), cdf, x).astype(np.float32)
