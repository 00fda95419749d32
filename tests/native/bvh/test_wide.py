"""The four-wide collapse (bvh/wide.py): same leaves as the binary tree, each reached once, at most four
children per node, quantised boxes that contain the binary children's and are at most one step looser per
side, also after a refit's refresh. The decoder here is numpy's, in float64, independent of the kernels'."""

from __future__ import annotations

import numpy as np
import pytest

from native.bvh import refit_bottom_up, triangle_bounds
from native.bvh.wide import EMPTY_CHILD, NODE_ROWS, WIDTH, collapse_to_wide, refresh_wide
from tests.conftest import devices

from .test_builders import CASES, build_on


def wide_arrays(wide):
    """(decoded child lo [W, 4, 3], hi [W, 4, 3], frame steps [W, 3], codes [W, 4], sources [W, 4])."""
    rows = wide.nodes.numpy().reshape(-1, NODE_ROWS, 4)
    bits = rows.copy().view(np.int32)
    origin = rows[:, 0, :3].astype(np.float64)
    exponents = bits[:, 0, 3]
    step = np.stack([2.0 ** (((exponents >> (8 * a)) & 255).astype(np.float64) - 127) for a in range(3)], -1)

    def corners(q):
        steps = np.stack([(q >> (8 * a)) & 255 for a in range(3)], -1).astype(np.float64)
        # rounded once to float32, as origin + q * step is on the device (the product is exact)
        return (origin[:, None] + steps * step[:, None]).astype(np.float32)

    return corners(bits[:, 1]), corners(bits[:, 2]), step, bits[:, 3].copy(), wide.sources.numpy().reshape(-1, WIDTH)


def binary_edge_box(tree_host, edge):
    lo, hi = tree_host.child_boxes()
    return lo[edge // 2, edge % 2], hi[edge // 2, edge % 2]


def check_wide(tree, wide):
    """Every binary leaf reached once, through nodes reached once, with boxes equal to the binary ones."""
    box_lo, box_hi, step, codes, sources = wide_arrays(wide)
    host = tree.to_host()
    binary_leaves = sorted({(first, count) for _, _, first, count in host.leaves()})  # a one-primitive tree lists its leaf twice
    reached, stack, visits = [], [0], np.zeros(len(codes), int)
    depth_of = {0: 1}
    while stack:
        w = stack.pop()
        visits[w] += 1
        assert 1 <= (codes[w] != EMPTY_CHILD).sum() <= WIDTH
        for k in range(WIDTH):
            c = int(codes[w, k])
            if c == EMPTY_CHILD:
                continue
            lo, hi = binary_edge_box(host, int(sources[w, k]))
            lo, hi = lo.astype(np.float32), hi.astype(np.float32)
            assert (box_lo[w, k] <= lo).all() and (box_hi[w, k] >= hi).all(), (w, k)  # conservative
            slack = 1.0 + 1e-6  # one step per side, and the rounding of the decode
            assert (lo - box_lo[w, k] <= step[w] * slack + 1e-30).all(), (w, k)
            assert (box_hi[w, k] - hi <= step[w] * slack + 1e-30).all(), (w, k)
            if c >= 0:
                depth_of[c] = depth_of[w] + 1
                stack.append(c)
            else:
                code = ~c
                reached.append((code >> 4, (code & 15) + 1))
    assert (visits == 1).all(), "every wide node reached exactly once"
    assert sorted(reached) == binary_leaves
    assert wide.depth == max(depth_of.values())


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("builder", ["lbvh", "lbvh4", "hlbvh2", "hlbvh2_4", "grid_sah", "grid_sah_4"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_wide_tree_reaches_every_leaf_once_with_the_binary_boxes(device, builder, case, rng):
    positions, triangles = CASES[case](rng)
    *_, tree = build_on(device, positions, triangles, builder)
    check_wide(tree, collapse_to_wide(tree))


@pytest.mark.parametrize("device", devices())
def test_refresh_after_refit_copies_the_refit_boxes(device, rng):
    positions, triangles = CASES["random_5000"](rng)
    pos, tri, lo, hi, tree = build_on(device, positions, triangles, "hlbvh2")
    wide = collapse_to_wide(tree)
    moved = positions + 0.05 * rng.standard_normal(positions.shape).astype(np.float32)
    pos.assign(moved)
    refit_bottom_up(tree, *triangle_bounds(pos, tri))
    before = wide_arrays(wide)[0].copy()  # on the CPU, numpy() views the same memory
    refresh_wide(tree, wide)
    assert not np.array_equal(before, wide_arrays(wide)[0])
    check_wide(tree, wide)
