"""Sampling helpers shared by the integrator kernels, and the pixel filter table.

Sample numbers: Owen-scrambled Sobol points padded in pairs of dimensions, as Burley, "Practical Hash-based
Owen Scrambling" (JCGT 2020) builds them and as Cycles' default (Sobol-Burley) does. Why: a path's decisions
(pixel position, light sample, BSDF direction, ...) are stratified across a pixel's samples, so the error
falls faster than with independent random numbers at the same cost (BENCHMARKS.md: equal-time error against
Cycles, before and after). Each pair of dimensions draws the 2D Sobol (0,2)-sequence at the sample index
shuffled by a nested uniform scramble keyed by (pixel, pair), and each coordinate is Owen-scrambled by its own
key: pairs are independent of each other, points stay stratified within a pair. A ``SampleState`` (pixel key,
sample index, next dimension) is passed along and returned advanced, so a pixel's sample k is the same on CPU
and GPU and independent of tiling and of how many passes came before.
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


SampleState = wp.vec3ui  # (pixel key, sample index, next dimension)


def _signed(value: int) -> int:
    """A 32-bit constant as the signed literal Warp emits without a narrowing warning."""
    return value - (1 << 32) if value >= 1 << 31 else value


LK_1, LK_2, LK_3, LK_4 = (wp.constant(wp.uint32(_signed(v))) for v in (0x6C50B47C, 0xB82F1E52, 0xC7AFE638, 0x8D22F6E6))
GOLDEN = wp.constant(wp.uint32(_signed(0x9E3779B9)))
DIMENSION_SALT = wp.constant(wp.uint32(0x68E31DA4))
TO_UNIT = 2.3283064365386963e-10  # 2^-32
ONE_BELOW = 0.99999994  # the largest float32 below 1


@wp.func
def reverse_bits(x: wp.uint32) -> wp.uint32:
    x = ((x >> wp.uint32(1)) & wp.uint32(0x55555555)) | ((x & wp.uint32(0x55555555)) << wp.uint32(1))
    x = ((x >> wp.uint32(2)) & wp.uint32(0x33333333)) | ((x & wp.uint32(0x33333333)) << wp.uint32(2))
    x = ((x >> wp.uint32(4)) & wp.uint32(0x0F0F0F0F)) | ((x & wp.uint32(0x0F0F0F0F)) << wp.uint32(4))
    x = ((x >> wp.uint32(8)) & wp.uint32(0x00FF00FF)) | ((x & wp.uint32(0x00FF00FF)) << wp.uint32(8))
    return (x >> wp.uint32(16)) | (x << wp.uint32(16))


@wp.func
def mix_key(a: wp.uint32, b: wp.uint32) -> wp.uint32:
    """A well-mixed 32-bit hash of two keys (lowbias32 of their combination)."""
    h = a ^ (b + GOLDEN + (a << wp.uint32(6)) + (a >> wp.uint32(2)))
    h = h ^ (h >> wp.uint32(16))
    h = h * wp.uint32(0x7FEB352D)
    h = h ^ (h >> wp.uint32(15))
    h = h * wp.uint32(LOWBIAS32_MULTIPLIER_2)
    return h ^ (h >> wp.uint32(16))


@wp.func
def laine_karras(x: wp.uint32, key: wp.uint32) -> wp.uint32:
    """Laine and Karras' permutation: on bit-reversed numbers, an Owen scramble keyed by ``key``."""
    x = x + key
    x = x ^ (x * LK_1)
    x = x ^ (x * LK_2)
    x = x ^ (x * LK_3)
    return x ^ (x * LK_4)


@wp.func
def superset_xor(x: wp.uint32) -> wp.uint32:
    """Bit m of the result is the XOR of the bits k of x whose position contains m's (k & m == m): the
    Sobol sequence's second dimension in reversed bit order (its generator is Pascal's triangle mod 2, and by
    Lucas' theorem C(k, m) is odd exactly then), in five word-wide steps instead of a loop over 32 bits."""
    x = x ^ ((x >> wp.uint32(1)) & wp.uint32(0x55555555))
    x = x ^ ((x >> wp.uint32(2)) & wp.uint32(0x33333333))
    x = x ^ ((x >> wp.uint32(4)) & wp.uint32(0x0F0F0F0F))
    x = x ^ ((x >> wp.uint32(8)) & wp.uint32(0x00FF00FF))
    return x ^ ((x >> wp.uint32(16)) & wp.uint32(0x0000FFFF))


@wp.func
def sampler_init(pixel_key: int, sample_index: int) -> SampleState:
    return SampleState(wp.uint32(pixel_key), wp.uint32(sample_index), wp.uint32(0))


@wp.func
def shuffled_index(state: SampleState, pair_key: wp.uint32) -> wp.uint32:
    """The pair's index: the sample index Owen-scrambled by the pair's key (Burley's shuffle)."""
    return reverse_bits(laine_karras(reverse_bits(state[1]), pair_key))


@wp.func
def sobol_coordinate(index: wp.uint32, odd: bool, key: wp.uint32) -> float:
    """Coordinate 0 or 1 of the 2D Sobol point of ``index``, Owen-scrambled by ``key``. The scramble works on
    the coordinate's bits reversed, which are the index itself for the first coordinate (the radical
    inverse) and its superset XOR for the second: neither coordinate is formed before it is scrambled."""
    bits = index
    if odd:
        bits = superset_xor(index)
    return wp.min(float(reverse_bits(laine_karras(bits, key))) * TO_UNIT, ONE_BELOW)


@wp.func
def next_sample(state: SampleState):
    """(the state's next dimension's number in [0, 1), the state advanced one dimension)."""
    dim = state[2]
    pair_key = mix_key(state[0], dim >> wp.uint32(1))
    u = sobol_coordinate(shuffled_index(state, pair_key), (dim & wp.uint32(1)) != wp.uint32(0),
                         mix_key(pair_key, dim + DIMENSION_SALT))
    return u, SampleState(state[0], state[1], dim + wp.uint32(1))


@wp.func
def next_pair(state: SampleState):
    """(u1, u2, advanced state): two numbers from one pair of dimensions (the state first moved to an even
    dimension), so a 2D decision is stratified as a 2D Sobol point; the index is shuffled once for both."""
    dim = (state[2] + wp.uint32(1)) & ~wp.uint32(1)
    pair_key = mix_key(state[0], dim >> wp.uint32(1))
    index = shuffled_index(state, pair_key)
    u1 = sobol_coordinate(index, False, mix_key(pair_key, dim + DIMENSION_SALT))
    u2 = sobol_coordinate(index, True, mix_key(pair_key, dim + wp.uint32(1) + DIMENSION_SALT))
    return u1, u2, SampleState(state[0], state[1], dim + wp.uint32(2))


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
