"""The native snippets' warp-aggregated atomics against plain numpy: every caller counted once, every box
component reduced exactly, under heavy contention (most threads of a warp on one slot)."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from native.intrinsics import aggregated_grow_box, aggregated_increment
from tests.conftest import devices


@wp.kernel
def increment_and_grow(slot_of: wp.array(dtype=int), lo: wp.array(dtype=wp.vec3), hi: wp.array(dtype=wp.vec3),
                       counts: wp.array(dtype=int), ranks: wp.array(dtype=int), box_lo: wp.array(dtype=wp.vec3),
                       box_hi: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    if i % 3 == 2:  # some lanes inactive: the aggregation must use only the lanes that call it
        return
    s = slot_of[i]
    ranks[i] = aggregated_increment(counts, s)
    aggregated_grow_box(box_lo, box_hi, s, lo[i], hi[i])


@pytest.mark.parametrize("device", devices())
def test_aggregated_atomics_match_numpy(device, rng):
    n, slots = 1 << 16, 7
    slot_of = np.where(rng.random(n) < 0.8, 0, rng.integers(0, slots, n)).astype(np.int32)  # slot 0 contended
    lo = rng.standard_normal((n, 3)).astype(np.float32) * np.float32(100.0)
    lo[rng.random((n, 3)) < 0.01] = -0.0  # signed zeros are the integer trick's trap
    hi = lo + rng.random((n, 3)).astype(np.float32)
    hi[rng.random((n, 3)) < 0.01] = -0.0
    counts = wp.zeros(slots, dtype=int, device=device)
    ranks = wp.full(n, -1, dtype=int, device=device)
    box_lo = wp.full(slots, wp.vec3(1e30), dtype=wp.vec3, device=device)
    box_hi = wp.full(slots, wp.vec3(-1e30), dtype=wp.vec3, device=device)
    wp.launch(increment_and_grow, dim=n, device=device,
              inputs=[wp.array(slot_of, device=device), wp.array(lo, dtype=wp.vec3, device=device),
                      wp.array(hi, dtype=wp.vec3, device=device), counts, ranks, box_lo, box_hi])
    active = np.arange(n) % 3 != 2
    s, r = slot_of[active], ranks.numpy()[active]
    assert counts.numpy().tolist() == np.bincount(s, minlength=slots).tolist()
    for k in range(slots):  # each caller of a slot got a distinct rank below its count
        assert np.array_equal(np.sort(r[s == k]), np.arange((s == k).sum()))
        expected_lo = lo[active][s == k].min(0)
        expected_hi = hi[active][s == k].max(0)
        assert np.array_equal(box_lo.numpy()[k], expected_lo), k  # -0 and +0 compare equal
        assert np.array_equal(box_hi.numpy()[k], expected_hi), k
