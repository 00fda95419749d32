"""Eight-wide trees (bvh/wide8.py): every primitive reachable once, every slot's box around its subtree in
float64, the octant order of the slots, the SAH choice against the greedy one, and refreshed boxes after a
refit."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from native.bvh import build_triangle_bvh, refit_bottom_up, triangle_bounds
from native.bvh.layout import LEAF_COUNT_BITS
from native.bvh.wide import EMPTY_CHILD, EMPTY_SLOT_BOUND
from native.bvh.wide8 import (CODES_ROW, MAX_WIDE8_LEAF, NODE_ROWS, WIDTH, Wide8Choice, collapse_to_wide8,
                              refresh_wide8, wide8_child_codes)
from tests.conftest import devices

from .test_builders import CASES


def slot_boxes(wide) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) float64 [W, 8, 3] of every slot, from the node rows."""
    rows = wide.nodes.numpy().reshape(-1, NODE_ROWS, 4).astype(np.float64)
    lo = np.stack([np.concatenate([rows[:, 4 * a + 0], rows[:, 4 * a + 1]], 1) for a in range(3)], 2)
    hi = np.stack([np.concatenate([rows[:, 4 * a + 2], rows[:, 4 * a + 3]], 1) for a in range(3)], 2)
    return lo, hi


def leaf_range(code: int) -> tuple[int, int]:
    packed = ~int(code)
    return packed >> LEAF_COUNT_BITS, (packed & ((1 << LEAF_COUNT_BITS) - 1)) + 1


def check_wide8(wide, prim_order: np.ndarray, tri_lo: np.ndarray, tri_hi: np.ndarray, max_leaf: int) -> None:
    """Walk from the root: each slot's box (float32, compared in float64) holds its subtree's primitives;
    every leaf slot of the binary tree's leaf order is reached exactly once; empty slots hold the empty box
    and nothing else; every wide node is reached once."""
    codes = wide8_child_codes(wide)
    lo, hi = slot_boxes(wide)
    seen_slots = np.zeros(len(prim_order), np.int32)
    seen_nodes = np.zeros(len(codes), np.int32)

    def subtree_box(w: int) -> tuple[np.ndarray, np.ndarray]:
        seen_nodes[w] += 1
        box_lo, box_hi = np.full(3, np.inf), np.full(3, -np.inf)
        for s in range(WIDTH):
            code = int(codes[w, s])
            if code == EMPTY_CHILD:
                assert (lo[w, s] == np.float32(EMPTY_SLOT_BOUND)).all() and (hi[w, s] == -np.float32(EMPTY_SLOT_BOUND)).all()
                continue
            if code >= 0:
                c_lo, c_hi = subtree_box(code)
            else:
                first, count = leaf_range(code)
                assert count <= max_leaf, (w, s, count)
                seen_slots[first:first + count] += 1
                prims = prim_order[first:first + count]
                c_lo, c_hi = tri_lo[prims].min(0), tri_hi[prims].max(0)
            assert (lo[w, s] <= c_lo).all() and (c_hi <= hi[w, s]).all(), (w, s, lo[w, s], c_lo, hi[w, s], c_hi)
            box_lo, box_hi = np.minimum(box_lo, c_lo), np.maximum(box_hi, c_hi)
        return box_lo, box_hi

    subtree_box(0)
    assert (seen_slots == 1).all(), f"{int((seen_slots != 1).sum())} leaf slots reached {set(seen_slots.tolist())} times"
    assert (seen_nodes == 1).all()


def float64_triangle_boxes(positions: np.ndarray, triangles: np.ndarray):
    corners = positions.astype(np.float64)[triangles]
    return corners.min(1), corners.max(1)


def tree_on(device, positions, triangles, builder):
    pos = wp.array(positions, dtype=wp.vec3, device=device)
    tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
    return pos, tri, build_triangle_bvh(pos, tri, builder)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("method", ["sah", "greedy"])
@pytest.mark.parametrize("builder", ["lbvh", "hlbvh2_4", "grid_sah"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_every_primitive_once_and_every_box_around_its_subtree(device, method, builder, case, rng):
    positions, triangles = CASES[case](rng)
    _, _, tree = tree_on(device, positions, triangles, builder)
    wide = collapse_to_wide8(tree, method)
    tri_lo, tri_hi = float64_triangle_boxes(positions, triangles)
    binary_leaf = 4 if builder.endswith("_4") else 1
    check_wide8(wide, tree.prim_order.numpy(), tri_lo, tri_hi,
                max(binary_leaf, MAX_WIDE8_LEAF if method == "sah" else 1))
    assert wide.nodes.shape[0] == NODE_ROWS * wide.node_count


@pytest.mark.parametrize("device", devices())
def test_slots_follow_the_octants(device):
    """Eight small triangles at the corners of a cube: the root's slot s holds the one at the corner rays of
    octant s (direction signs -1 on the axes whose bit is set) reach first, the corner opposite their
    direction."""
    corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], np.float64) * 10.0
    tri = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]])
    positions = np.concatenate([c + tri for c in corners]).astype(np.float32)
    triangles = np.arange(24, dtype=np.uint32).reshape(8, 3)
    _, _, tree = tree_on(device, positions, triangles, "grid_sah")
    wide = collapse_to_wide8(tree)
    codes = wide8_child_codes(wide)
    prim_order = tree.prim_order.numpy()
    assert wide.node_count == 1
    for s in range(WIDTH):
        first, count = leaf_range(codes[0, s])
        assert count == 1
        signs = np.array([-1.0 if s & (1 << k) else 1.0 for k in range(3)])
        expected = np.where(signs > 0, 0.0, 10.0)  # the corner a ray along signs enters first
        assert np.array_equal(corners[prim_order[first]], expected), (s, corners[prim_order[first]])


@pytest.mark.parametrize("device", devices())
def test_the_sah_choice_costs_no_more_than_the_greedy_tree(device, rng):
    """The SAH-optimal eight-wide tree's cost (wide-node visits and triangle tests weighted by area, the DP's
    own measure) is at most the greedy collapse's, computed in float64 from the filled nodes; and its nodes
    are fuller."""
    positions, triangles = CASES["random_5000"](rng)
    _, _, tree = tree_on(device, positions, triangles, "grid_sah")
    chosen = Wide8Choice(tree)
    costs = {}
    for method in ("sah", "greedy"):
        wide = collapse_to_wide8(tree, method)
        codes = wide8_child_codes(wide)
        lo, hi = slot_boxes(wide)
        area = lambda a, b: ((b - a)[..., 0] * (b - a)[..., 1] + (b - a)[..., 1] * (b - a)[..., 2]
                             + (b - a)[..., 2] * (b - a)[..., 0])
        root_lo, root_hi = lo[0][codes[0] != EMPTY_CHILD].min(0), hi[0][codes[0] != EMPTY_CHILD].max(0)
        total = area(root_lo, root_hi)  # the root's visit
        for w in range(len(codes)):
            for s in range(WIDTH):
                code = int(codes[w, s])
                if code == EMPTY_CHILD:
                    continue
                weight = 1.0 if code >= 0 else float(leaf_range(code)[1])
                total += weight * area(lo[w, s], hi[w, s])
        costs[method] = total
        used = (codes != EMPTY_CHILD).sum(1).mean()
        costs[method + " fill"] = used
    assert costs["sah"] <= costs["greedy"] * (1 + 1e-5), costs
    assert costs["sah"] == pytest.approx(float(chosen.root_cost.numpy()[0]), rel=1e-3)
    assert costs["sah fill"] > costs["greedy fill"], costs


@pytest.mark.parametrize("device", devices())
def test_refreshed_boxes_hold_the_moved_triangles(device, rng):
    positions, triangles = CASES["grid"](rng)
    pos, tri, tree = tree_on(device, positions, triangles, "grid_sah")
    wide = collapse_to_wide8(tree)
    moved = (positions + 0.3 * rng.standard_normal(positions.shape)).astype(np.float32)
    pos.assign(moved)
    lo, hi = triangle_bounds(pos, tri)
    refit_bottom_up(tree, lo, hi)
    refresh_wide8(tree, wide)
    tri_lo, tri_hi = float64_triangle_boxes(moved, triangles)
    check_wide8(wide, tree.prim_order.numpy(), tri_lo, tri_hi, MAX_WIDE8_LEAF)


def test_unknown_collapse_method_is_refused():
    lo = wp.array(np.zeros((2, 3), np.float32), dtype=wp.vec3, device="cpu")
    from native.bvh import build_bvh

    with pytest.raises(ValueError, match="unknown method"):
        collapse_to_wide8(build_bvh(lo, lo), "nearest")
    assert CODES_ROW == 12 and NODE_ROWS == 14
