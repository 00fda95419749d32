"""The four-wide collapse (bvh/wide.py): same leaves as the binary tree, each reached once, boxes copied
exactly from the binary children, at most four children per node, also after a refit's refresh."""

from __future__ import annotations

import numpy as np
import pytest

from native.bvh import refit_bottom_up, triangle_bounds
from native.bvh.wide import EMPTY_CHILD, NODE_ROWS, WIDTH, collapse_to_wide, refresh_wide
from tests.conftest import devices

from .test_builders import CASES, build_on


def wide_arrays(wide):
    nodes = wide.nodes.numpy().reshape(-1, NODE_ROWS, 4)
    return nodes[:, :6], nodes[:, 6].copy().view(np.int32), wide.sources.numpy().reshape(-1, WIDTH)


def binary_edge_box(tree_host, edge):
    lo, hi = tree_host.child_boxes()
    return lo[edge // 2, edge % 2], hi[edge // 2, edge % 2]


def check_wide(tree, wide):
    """Every binary leaf reached once, through nodes reached once, with boxes equal to the binary ones."""
    boxes, codes, sources = wide_arrays(wide)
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
            np.testing.assert_array_equal(boxes[w, 0::2, k], lo.astype(np.float32))
            np.testing.assert_array_equal(boxes[w, 1::2, k], hi.astype(np.float32))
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
