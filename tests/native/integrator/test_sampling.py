"""The Owen-scrambled Sobol sampler (integrator/sampling.py) against a numpy reference of Burley 2020, and the
stratification it exists for: 2^k samples of one pair of dimensions are a (0, 2)-net in base 2."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from native.integrator.sampling import SampleState, next_pair, next_sample, sampler_init

MASK = 0xFFFFFFFF


def reverse(x: np.ndarray) -> np.ndarray:
    x = x.astype(np.uint64)
    out = np.zeros_like(x)
    for bit in range(32):
        out |= ((x >> np.uint64(bit)) & np.uint64(1)) << np.uint64(31 - bit)
    return out


def mix_key(a, b):
    a, b = np.uint64(a), np.uint64(b)
    h = (a ^ ((b + np.uint64(0x9E3779B9) + ((a << np.uint64(6)) & np.uint64(MASK)) + (a >> np.uint64(2)))
              & np.uint64(MASK))) & np.uint64(MASK)
    h ^= h >> np.uint64(16)
    h = (h * np.uint64(0x7FEB352D)) & np.uint64(MASK)
    h ^= h >> np.uint64(15)
    h = (h * np.uint64(0x846CA68B)) & np.uint64(MASK)
    return h ^ (h >> np.uint64(16))


def scramble(x: np.ndarray, key) -> np.ndarray:
    x = reverse(x)
    x = (x + np.uint64(key)) & np.uint64(MASK)
    for c in (0x6C50B47C, 0xB82F1E52, 0xC7AFE638, 0x8D22F6E6):
        x ^= (x * np.uint64(c)) & np.uint64(MASK)
    return reverse(x)


def sobol_second(index: np.ndarray) -> np.ndarray:
    out = np.zeros(len(index), np.uint64)
    for n, i in enumerate(index.astype(np.uint64)):
        v, x = 0x80000000, 0
        i = int(i)
        while i:
            if i & 1:
                x ^= v
            i >>= 1
            v ^= v >> 1
        out[n] = x
    return out


def reference(pixel_key: int, indices: np.ndarray, dim: int) -> np.ndarray:
    pair_key = mix_key(pixel_key, dim >> 1)
    index = scramble(indices.astype(np.uint64), pair_key)
    bits = reverse(index) if dim % 2 == 0 else sobol_second(index)
    bits = scramble(bits, mix_key(pair_key, (dim + 0x68E31DA4) & MASK))
    return np.minimum(bits.astype(np.float32) * np.float32(2.0 ** -32), np.float32(0.99999994))


@wp.kernel
def draw(pixel_key: int, dims: int, skip: int, out: wp.array2d(dtype=float)):
    i = wp.tid()
    state = sampler_init(pixel_key, i)
    for _ in range(skip):
        u, state = next_sample(state)
    for d in range(dims // 2):
        u1, u2, state = next_pair(state)
        out[i, 2 * d] = u1
        out[i, 2 * d + 1] = u2


def samples(pixel_key: int, count: int, dims: int, skip: int = 0) -> np.ndarray:
    out = wp.zeros((count, dims), dtype=float, device="cpu")
    wp.launch(draw, dim=count, inputs=[pixel_key, dims, skip, out], device="cpu")
    return out.numpy()


@pytest.mark.parametrize("pixel_key", [0, 12345, 2**31 - 1])
def test_matches_the_numpy_reference_bit_for_bit(pixel_key):
    got = samples(pixel_key, 300, 6)
    indices = np.arange(300)
    for dim in range(6):
        assert np.array_equal(got[:, dim], reference(pixel_key, indices, dim)), dim


@pytest.mark.parametrize("pixel_key", [1, 987654])
def test_each_pair_is_a_0_2_net(pixel_key):
    """256 samples: every elementary interval of volume 1/256 (256x1, 128x2, ..., 1x256 cells) holds exactly
    one point, in every pair of dimensions."""
    got = samples(pixel_key, 256, 8)
    for pair in range(4):
        x, y = got[:, 2 * pair], got[:, 2 * pair + 1]
        for k in range(9):
            cells = (np.floor(x * 2 ** k).astype(int) << (8 - k)) + np.floor(y * 2 ** (8 - k)).astype(int)
            assert len(np.unique(cells)) == 256, (pair, k)


def test_pairs_are_independent_and_odd_draws_realign():
    """Different pairs are decorrelated (their scrambles differ), and a pair after one single draw starts on
    the next even dimension, so it is still a net."""
    got = samples(7, 4096, 4)
    assert abs(np.corrcoef(got[:, 0], got[:, 2])[0, 1]) < 0.05
    assert abs(got.mean() - 0.5) < 0.01
    shifted = samples(7, 256, 2, skip=1)
    x, y = shifted[:, 0], shifted[:, 1]
    assert len(np.unique((np.floor(x * 16).astype(int) << 4) + np.floor(y * 16).astype(int))) == 256
    assert np.array_equal(shifted[:, 0], reference(7, np.arange(256), 2))
