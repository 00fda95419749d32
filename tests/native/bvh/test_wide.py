"""The four-wide collapse (bvh/wide.py): same leaves as the binary tree, each reached once, at most four
children per node, each slot's box exactly its binary edge's (float32 copies), also after a refit's refresh.
The rows are read back with numpy here, independently of the kernels."""

from __future__ import annotations

import numpy as np
import pytest

from native.bvh import refit_bottom_up, triangle_bounds
from native.bvh.wide import EMPTY_CHILD, EMPTY_SLOT_BOUND, NODE_ROWS, WIDTH, collapse_to_wide, refresh_wide
from native.bvh.wide_sah import MAX_WIDE_LEAF, NODE_COST, PRIM_COST, WideChoice
from tests.conftest import devices

from .test_builders import CASES, build_on


def wide_arrays(wide):
    """(child lo [W, 4, 3], hi [W, 4, 3], codes [W, 4], sources [W, 4]) from the rows (one child per
    component: lo.x, hi.x, lo.y, hi.y, lo.z, hi.z, codes)."""
    rows = wide.nodes.numpy().reshape(-1, NODE_ROWS, 4)
    bits = rows.copy().view(np.int32)
    lo = np.stack([rows[:, 0], rows[:, 2], rows[:, 4]], -1)
    hi = np.stack([rows[:, 1], rows[:, 3], rows[:, 5]], -1)
    return lo, hi, bits[:, 6].copy(), wide.sources.numpy().reshape(-1, WIDTH)


def binary_edge_box(tree_host, edge):
    lo, hi = tree_host.child_boxes()
    return lo[edge // 2, edge % 2], hi[edge // 2, edge % 2]


def subtree_slots(host, edge):
    """The leaf slots (of prim_order) under binary edge ``edge`` (node * 2 + side)."""
    out, stack = [], [int(host.children[edge // 2, edge % 2])]
    while stack:
        c = stack.pop()
        if c < 0:
            first, count = (~c) >> 4, ((~c) & 15) + 1
            out.extend(range(first, first + count))
        else:
            stack.extend(int(x) for x in host.children[c])
    return sorted(out)


def check_wide(tree, wide, max_merged_leaf=1):
    """Every primitive slot of the binary leaves reached once, through wide nodes reached once, each slot's box
    that of its binary edge; a leaf is its edge's binary leaf or, merged (at most ``max_merged_leaf``
    primitives), exactly the contiguous slots of its edge's subtree."""
    box_lo, box_hi, codes, sources = wide_arrays(wide)
    host = tree.to_host()
    binary_slots = sorted({s for _, _, first, count in host.leaves() for s in range(first, first + count)})
    reached, stack, visits = [], [0], np.zeros(len(codes), int)
    depth_of = {0: 1}
    while stack:
        w = stack.pop()
        visits[w] += 1
        assert 1 <= (codes[w] != EMPTY_CHILD).sum() <= WIDTH
        for k in range(WIDTH):
            c = int(codes[w, k])
            if c == EMPTY_CHILD:  # the box every ray misses (traversal tests no codes)
                assert (box_lo[w, k] == EMPTY_SLOT_BOUND).all() and (box_hi[w, k] == -EMPTY_SLOT_BOUND).all()
                continue
            lo, hi = binary_edge_box(host, int(sources[w, k]))
            lo, hi = lo.astype(np.float32), hi.astype(np.float32)
            assert np.array_equal(box_lo[w, k], lo) and np.array_equal(box_hi[w, k], hi), (w, k)
            if c >= 0:
                depth_of[c] = depth_of[w] + 1
                stack.append(c)
            else:
                code = ~c
                first, count = code >> 4, (code & 15) + 1
                edge = int(sources[w, k])
                if c != host.children[edge // 2, edge % 2]:
                    assert count <= max_merged_leaf, (w, k, count)
                    assert subtree_slots(host, edge) == list(range(first, first + count)), (w, k)
                reached.extend(range(first, first + count))
    assert (visits == 1).all(), "every wide node reached exactly once"
    assert sorted(reached) == binary_slots
    assert wide.depth == max(depth_of.values())


def wide_cost(tree, wide):
    """The collapse's cost model evaluated on a finished wide tree in float64 (half areas of the float binary
    boxes its slots come from; the root's box is the union of the root's two children)."""
    host = tree.to_host()
    lo, hi = host.child_boxes()
    half_area = lambda l, h: float(np.prod(np.maximum(h - l, 0)[[0, 1]]) + np.prod(np.maximum(h - l, 0)[[1, 2]])
                                   + np.prod(np.maximum(h - l, 0)[[2, 0]]))
    _, _, codes, sources = wide_arrays(wide)
    total = NODE_COST * half_area(lo[0].min(axis=0), hi[0].max(axis=0))
    for w in range(len(codes)):
        for k in range(WIDTH):
            c, e = int(codes[w, k]), int(sources[w, k])
            if c == EMPTY_CHILD:
                continue
            a = half_area(lo[e // 2, e % 2], hi[e // 2, e % 2])
            total += a * (NODE_COST if c >= 0 else PRIM_COST * (((~c) & 15) + 1))
    return total


def optimal_cost(tree, max_leaf):
    """``wide_sah``'s recurrence, written out in float64 python over the host tree: the reference optimum."""
    host = tree.to_host()
    lo, hi = host.child_boxes()
    area = lambda l, h: float(np.prod(np.maximum(h - l, 0)[[0, 1]]) + np.prod(np.maximum(h - l, 0)[[1, 2]])
                              + np.prod(np.maximum(h - l, 0)[[2, 0]]))
    memo = {}

    def edge(node, side):
        """(cost(., 1..4), sorted slots) of the child in (node, side)."""
        c = int(host.children[node, side])
        a = area(lo[node, side], hi[node, side])
        if c < 0:
            first, count = (~c) >> 4, ((~c) & 15) + 1
            return [a * PRIM_COST * count] * 4, list(range(first, first + count))
        if c not in memo:
            memo[c] = internal(c, a)
        return memo[c]

    def spread(node):
        (l, ls), (r, rs) = edge(node, 0), edge(node, 1)
        dist = {i: min(l[k - 1] + r[i - k - 1] for k in range(1, i)) for i in (2, 3, 4)}
        return dist, sorted(ls + rs)

    def internal(node, a):
        dist, slots = spread(node)
        leaf = a * PRIM_COST * len(slots) if len(slots) <= max_leaf and slots == list(
            range(slots[0], slots[0] + len(slots))) else np.inf
        c = [min(leaf, a * NODE_COST + dist[4])]
        for i in (2, 3, 4):
            c.append(min(c[-1], dist[i]))
        return c, slots

    import sys
    sys.setrecursionlimit(100000)
    dist, _ = spread(0)
    return NODE_COST * area(lo[0].min(axis=0), hi[0].max(axis=0)) + dist[4]


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("builder", ["lbvh", "hlbvh2", "grid_sah"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_wide_tree_reaches_every_leaf_once_with_the_binary_boxes(device, builder, case, rng):
    positions, triangles = CASES[case](rng)
    *_, tree = build_on(device, positions, triangles, builder)
    check_wide(tree, collapse_to_wide(tree), MAX_WIDE_LEAF)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("builder", ["lbvh", "hlbvh2", "grid_sah"])
@pytest.mark.parametrize("case", ["random_5000", "grid", "huge_coordinates", "two_triangles", "zero_area"])
@pytest.mark.parametrize("max_leaf", [1, 4, 8])
def test_sah_collapse_finds_the_optimum_of_its_cost_model(device, builder, case, max_leaf, rng):
    """The kernels' optimum equals the float64 recurrence's, and the tree built from their choices costs that
    much."""
    positions, triangles = CASES[case](rng)
    *_, tree = build_on(device, positions, triangles, builder)
    reference = optimal_cost(tree, max_leaf)
    found = float(WideChoice(tree, max_leaf).root_cost.numpy()[0])
    wide = collapse_to_wide(tree, max_leaf)
    check_wide(tree, wide, max_leaf)
    built = wide_cost(tree, wide)
    tol = 1e-5 * max(reference, 1e-30)
    assert abs(found - reference) <= 10 * tol, (found, reference)
    assert abs(built - reference) <= 10 * tol, (built, reference)


def comb_tree(device, leaves: int):
    """A binary tree of one leaf and one subtree per node, ``leaves`` - 1 deep: node i holds leaf i and node
    i + 1 on a random side (the last node two leaves), primitives along x at growing distances, boxes by a
    refit."""
    import warp as wp

    from native.bvh.layout import NO_PARENT, Bvh2, encode_leaf

    nodes = leaves - 1
    side = np.random.default_rng(leaves).integers(0, 2, nodes)  # the side each node's subtree hangs on
    children = np.array([[encode_leaf(i, 1), i + 1][::1 if s else -1] for i, s in enumerate(side)], np.int32)
    children[-1] = [encode_leaf(leaves - 2, 1), encode_leaf(leaves - 1, 1)]
    parent = np.concatenate([[NO_PARENT], 2 * np.arange(nodes - 1) + side[:-1]]).astype(np.int32)
    x = np.cumsum(1.0 + np.arange(leaves)).astype(np.float32)
    lo = np.stack([x, np.zeros(leaves), np.zeros(leaves)], 1).astype(np.float32)
    arrays = lambda a, dtype=wp.int32: wp.array(a, dtype=dtype, device=device)
    tree = Bvh2(wp.empty((3 * nodes, 4), dtype=float, device=device), arrays(children),
                arrays(np.arange(leaves, dtype=np.int32)), arrays(parent),
                wp.empty(2, dtype=wp.vec3, device=device), "comb", leaves)
    refit_bottom_up(tree, arrays(lo, wp.vec3), arrays(lo + 0.5, wp.vec3))
    return tree


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("leaves", [40, 250])
def test_deep_chains_collapse_to_the_optimum(device, leaves):
    """A comb of ``leaves`` - 1 binary levels (one leaf beside one subtree at every node): a level a launch,
    the wide tree valid and as cheap as the float64 optimum."""
    tree = comb_tree(device, leaves)
    wide = collapse_to_wide(tree)
    check_wide(tree, wide, MAX_WIDE_LEAF)
    reference = optimal_cost(tree, MAX_WIDE_LEAF)
    assert wide_cost(tree, wide) == pytest.approx(reference, rel=1e-5)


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
    check_wide(tree, wide, MAX_WIDE_LEAF)
