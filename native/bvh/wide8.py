"""Eight-wide BVH for the tracer, its children in octant order (Ylitie, Karras and Laine, "Efficient
Incoherent Ray Traversal on GPUs Through Compressed Wide BVHs", HPG 2017, sec. 3.2 and 4), collapsed from any
builder's binary tree (``Bvh2``).

Why: the four-wide traversal is latency-bound (BENCHMARKS.md: about 260 SM cycles a diffuse ray on the
dragon, seven times what its instructions issue in; quantised nodes that halved its bytes were slower): a
ray waits for one node fetch after another. Eight children a node take a ray down in fewer dependent
steps. Ordering them costs no sort: each child's slot is chosen when the tree is built so that walking the
slots in the order ``i ^ octant`` (the ray's direction signs) visits them roughly near to far, and a node's
hit children are one 8-bit mask, pushed once with the node (a "node group") instead of one stack entry a
child. Boxes stay float32 (quantised ones cost more to decode than they save, session 6).

Collapse (top down, one launch per wide level in ``level_loop``, as ``wide.collapse_to_wide``): greedily, a
wide node starting from a binary node's two children and opening the internal child of largest surface
area until it has eight children or only leaves (Embree's rule); binary leaves stay as they are, so
``prim_order`` and the leaf-ordered triangle corners are shared with the binary tree. Slots: the children
are placed by the greedy auction of Ylitie et al.: cost(child c, slot s) = dot(centre(c) - centre(node),
d(s)), d(s) the diagonal of octant s (-1 where bit k of s is set, else +1, on axis k), the cheapest free
pair taken first, so slot s holds the child rays of octant s meet first.

Layout, per wide node w (``nodes`` vec4 [NODE_ROWS * W], 224 bytes a node): for axis a (x, y, z) rows
4a + 0, 4a + 1 hold lo.a of slots 0-3 and 4-7, rows 4a + 2, 4a + 3 hi.a of slots 0-3 and 4-7; rows 12, 13 the
child codes of slots 0-3 and 4-7 as float bits (>= 0 a wide node, < 0 a leaf code, EMPTY_CHILD an unused
slot, whose box is ``wide.EMPTY_SLOT_BOUND``'s inverted one that every ray misses). ``sources`` int [8 W]:
each slot's binary edge (node * 2 + side), so a refit of the binary tree refreshes the boxes in one launch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import warp as wp

from ..intrinsics import int_as_float, load_float4_from_l2, store_float4, thread_fence
from .layout import Bvh2, leaf_count, leaf_first
from .leaves import slot_area
from .level_loop import LEVEL
from .refit import reachable_leaf_slot
from .wide import (COLLAPSE_METHODS, EMPTY_CHILD, EMPTY_SLOT_BOUND, NO_SOURCE, WideBvh4, binary_child_box,
                   collapse_by_levels, edge_box, make_greedy_slots, queue_wide_child)
from .wide_sah import WideChoice, make_sah_slots, node_or_leaf

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile

WIDTH = 8
NODE_ROWS = 14
CODES_ROW = 12  # rows 12 and 13: slots 0-3 and 4-7
vec8i = wp.types.vector(length=WIDTH, dtype=int)
vec8f = wp.types.vector(length=WIDTH, dtype=float)
SlotCosts = wp.types.vector(length=WIDTH * WIDTH, dtype=float)  # the auction's table, child-major
TAKEN = 3.0e38  # a table entry of a placed child or a filled slot
BIG = 1.0e30
# Triangles a merged leaf may hold (the binary tree's own leaves stay whatever size): Ylitie et al.'s 3.
MAX_WIDE8_LEAF = 3
# ``choice`` bits per binary node (as ``wide_sah``'s, for eight slots): bit 0, cost(n, 1) is the leaf; three
# bits from 1 + 3 (i - 2) for i = 2..8, the k of dist(n, i) that cost(n, i) takes (0: it takes cost(n, i - 1));
# three bits from NODE_SPLIT_SHIFT, the k of dist(n, 8) for the wide node n becomes.
LEAF_BIT = 1
NODE_SPLIT_SHIFT = 22


@dataclass
class WideBvh8(WideBvh4):
    """The eight-wide tree: nodes vec4 [NODE_ROWS * W] (this module's layout), sources int32 [8 * W]."""

    width: ClassVar[int] = WIDTH


@wp.func
def octant_diagonal(s: int) -> wp.vec3:
    """d(s): -1 on axis k where bit k of s is set, else +1 (the direction signs of octant s's rays)."""
    return wp.vec3(wp.where((s & 1) != 0, -1.0, 1.0), wp.where((s & 2) != 0, -1.0, 1.0),
                   wp.where((s & 4) != 0, -1.0, 1.0))


greedy_children = make_greedy_slots(WIDTH, vec8i)


@wp.func
def slots_split(choice: int, slots: int) -> int:
    """The k (left child's share) with which cost(n, slots) spreads n, or 0 when it takes cost(n, slots - 1)."""
    return (choice >> (1 + 3 * (slots - 2))) & 7


@wp.func
def node_split(choice: int) -> int:
    """The left child's share of the eight children of the wide node made from n."""
    return (choice >> NODE_SPLIT_SHIFT) & 7


@wp.func
def child_costs(children: wp.array2d(dtype=int), bounds: wp.array(dtype=wp.vec4), cost: wp.array(dtype=float),
                span: wp.array(dtype=int), node: int, side: int, prim_cost: float):
    """cost(child, 1..8), first primitive slot and count (NOT_CONTIGUOUS or the count) of a node's child;
    an internal child's figures were written by another thread: read through L2."""
    c = children[node, side]
    if c < 0:
        v = slot_area(bounds, node, side) * prim_cost * float(leaf_count(c))
        return vec8f(v), leaf_first(c), leaf_count(c)
    lo = load_float4_from_l2(cost, 8 * c)
    hi = load_float4_from_l2(cost, 8 * c + 4)
    return (vec8f(lo[0], lo[1], lo[2], lo[3], hi[0], hi[1], hi[2], hi[3]), wp.atomic_add(span, 2 * c, 0),
            wp.atomic_add(span, 2 * c + 1, 0))


@wp.kernel
def choose_wide8_nodes(children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int),
                       bounds: wp.array(dtype=wp.vec4), max_leaf: int, node_cost: float, prim_cost: float,
                       arrivals: wp.array(dtype=int), cost: wp.array(dtype=float), span: wp.array(dtype=int),
                       choice: wp.array(dtype=int), root_cost: wp.array(dtype=float)):
    """``wide_sah.choose_wide_nodes`` for eight slots: one thread per child slot holding a leaf; the second
    thread to reach a node evaluates it and climbs on. For binary subtree n (half areas A):
        cost(n, 1) = min(leaf(n), A(n) NODE_COST + dist(n, 8)),  cost(n, i) = min(cost(n, i - 1), dist(n, i)),
        dist(n, i) = min over k = 1..i-1 of cost(left, k) + cost(right, i - k)."""
    slot = wp.tid()
    if not reachable_leaf_slot(children, node_parent, slot):
        return
    node = slot >> 1
    while True:
        thread_fence()
        if wp.atomic_add(arrivals, node, 1) == 0:
            return
        thread_fence()
        l, l_first, l_count = child_costs(children, bounds, cost, span, node, 0, prim_cost)
        r, r_first, r_count = child_costs(children, bounds, cost, span, node, 1, prim_cost)
        dist = vec8f(BIG)  # dist[i - 1] = dist(n, i)
        dist_k = vec8i(0)
        for i in range(2, WIDTH + 1):
            for k in range(1, WIDTH):
                if k < i:
                    c = l[k - 1] + r[i - k - 1]
                    if c < dist[i - 1]:  # strictly: ties keep the smaller k
                        dist[i - 1] = c
                        dist_k[i - 1] = k
        as_node, as_leaf, count = node_or_leaf(bounds, node, dist[WIDTH - 1], node_cost, prim_cost, max_leaf,
                                               l_first, l_count, r_first, r_count)
        bits = dist_k[WIDTH - 1] << NODE_SPLIT_SHIFT
        best = as_node
        if as_leaf <= as_node:
            best = as_leaf
            bits = bits | LEAF_BIT
        costs = vec8f(best)
        for i in range(2, WIDTH + 1):
            if dist[i - 1] < best:
                best = dist[i - 1]
                bits = bits | (dist_k[i - 1] << (1 + 3 * (i - 2)))
            costs[i - 1] = best
        choice[node] = bits
        span[2 * node] = wp.min(l_first, r_first)
        span[2 * node + 1] = count
        store_float4(cost, 8 * node, wp.vec4(costs[0], costs[1], costs[2], costs[3]))
        store_float4(cost, 8 * node + 4, wp.vec4(costs[4], costs[5], costs[6], costs[7]))
        link = node_parent[node]
        if link < 0:
            root_cost[0] = as_node
            return
        node = link >> 1


class Wide8Choice(WideChoice):
    """``choose_wide8_nodes``' result for one tree (as ``wide_sah.WideChoice``'s, eight costs a node)."""

    kernel = choose_wide8_nodes
    slots = WIDTH
    default_max_leaf = MAX_WIDE8_LEAF


sah_children = make_sah_slots(WIDTH, vec8i, node_split, slots_split, NO_SOURCE, EMPTY_CHILD)


@wp.func
def octant_slots(edges: vec8i, count: int, bounds: wp.array(dtype=wp.vec4)) -> vec8i:
    """Each of the ``count`` children's slot by the greedy auction (the cheapest child-slot pair of the
    table first, ties to the lower child, then the lower slot): slot s gets the child that rays of octant s
    reach first. Returns the child in each slot (its index in ``edges``, -1 where empty)."""
    node_lo = wp.vec3(EMPTY_SLOT_BOUND)
    node_hi = wp.vec3(-EMPTY_SLOT_BOUND)
    for c in range(WIDTH):
        if c < count:
            lo, hi = binary_child_box(bounds, edges[c] / 2, edges[c] % 2)
            node_lo = wp.min(node_lo, lo)
            node_hi = wp.max(node_hi, hi)
    centre = 0.5 * (node_lo + node_hi)
    cost = SlotCosts()
    for c in range(WIDTH):
        for s in range(WIDTH):
            cost[WIDTH * c + s] = TAKEN
        if c < count:
            lo, hi = binary_child_box(bounds, edges[c] / 2, edges[c] % 2)
            offset = 0.5 * (lo + hi) - centre
            for s in range(WIDTH):
                cost[WIDTH * c + s] = wp.dot(offset, octant_diagonal(s))
    slot_child = vec8i(-1)
    placed = vec8i(0)
    for pick in range(WIDTH):
        if pick < count:
            best = float(TAKEN)
            best_c = int(-1)
            best_s = int(-1)
            for c in range(WIDTH):
                for s in range(WIDTH):
                    if cost[WIDTH * c + s] < best:
                        best = cost[WIDTH * c + s]
                        best_c = c
                        best_s = s
            if best_c < 0:  # no finite cost left (a NaN box): the first child and slot still free
                for c in range(WIDTH):
                    if best_c < 0 and c < count and placed[c] == 0:
                        best_c = c
                for s in range(WIDTH):
                    if best_s < 0 and slot_child[s] < 0:
                        best_s = s
            slot_child[best_s] = best_c
            placed[best_c] = 1
            for k in range(WIDTH):
                cost[WIDTH * best_c + k] = TAKEN
                cost[WIDTH * k + best_s] = TAKEN
    return slot_child


@wp.func
def write_boxes(nodes: wp.array(dtype=wp.vec4), w: int, children: wp.array(dtype=wp.vec2i),
                bounds: wp.array(dtype=wp.vec4), slot_edge: vec8i):
    """Node w's twelve box rows from its slots' binary edges (``edge_box``: the empty box for NO_SOURCE)."""
    lo = vec8f()
    hi = vec8f()
    base = NODE_ROWS * w
    for axis in range(3):
        for s in range(WIDTH):
            b_lo, b_hi = edge_box(children, bounds, slot_edge[s])
            lo[s] = b_lo[axis]
            hi[s] = b_hi[axis]
        nodes[base + 4 * axis + 0] = wp.vec4(lo[0], lo[1], lo[2], lo[3])
        nodes[base + 4 * axis + 1] = wp.vec4(lo[4], lo[5], lo[6], lo[7])
        nodes[base + 4 * axis + 2] = wp.vec4(hi[0], hi[1], hi[2], hi[3])
        nodes[base + 4 * axis + 3] = wp.vec4(hi[4], hi[5], hi[6], hi[7])


@wp.func
def collapse_one(w: int, binary_node: int, children: wp.array(dtype=wp.vec2i), bounds: wp.array(dtype=wp.vec4),
                 choice: wp.array(dtype=int), span: wp.array(dtype=int), nodes: wp.array(dtype=wp.vec4),
                 sources: wp.array(dtype=int), wide_counter: wp.array(dtype=int), out_wide: wp.array(dtype=int),
                 out_binary: wp.array(dtype=int), level_counts: wp.array(dtype=int), out_level: int):
    """Fill wide node w from binary node ``binary_node`` (by the SAH choice, or greedily when ``choice`` is
    empty), its children in octant order; queue its internal children for the next level."""
    edges = vec8i(NO_SOURCE)
    child_codes = vec8i(EMPTY_CHILD)
    count = int(0)
    if choice.shape[0] > 0:
        edges, child_codes, count = sah_children(binary_node, children, choice, span)
    else:
        edges, child_codes, count = greedy_children(binary_node, children, bounds)
    slot_child = octant_slots(edges, count, bounds)
    slot_edge = vec8i(NO_SOURCE)
    codes = vec8i(EMPTY_CHILD)
    for s in range(WIDTH):
        c = slot_child[s]
        if c >= 0:
            slot_edge[s] = edges[c]
            codes[s] = queue_wide_child(child_codes[c], wide_counter, level_counts, out_level, out_wide, out_binary)
        sources[WIDTH * w + s] = slot_edge[s]
    write_boxes(nodes, w, children, bounds, slot_edge)
    base = NODE_ROWS * w
    nodes[base + CODES_ROW] = wp.vec4(int_as_float(codes[0]), int_as_float(codes[1]), int_as_float(codes[2]),
                                      int_as_float(codes[3]))
    nodes[base + CODES_ROW + 1] = wp.vec4(int_as_float(codes[4]), int_as_float(codes[5]), int_as_float(codes[6]),
                                          int_as_float(codes[7]))


@wp.kernel
def collapse_level(level_counts: wp.array(dtype=int), state: wp.array(dtype=int), threads: int,
                   in_wide: wp.array(dtype=int), in_binary: wp.array(dtype=int), children: wp.array(dtype=wp.vec2i),
                   bounds: wp.array(dtype=wp.vec4), choice: wp.array(dtype=int), span: wp.array(dtype=int),
                   nodes: wp.array(dtype=wp.vec4), sources: wp.array(dtype=int), wide_counter: wp.array(dtype=int),
                   out_wide: wp.array(dtype=int), out_binary: wp.array(dtype=int)):
    level = state[LEVEL]
    for task in range(wp.tid(), level_counts[level], threads):
        collapse_one(in_wide[task], in_binary[task], children, bounds, choice, span, nodes, sources, wide_counter,
                     out_wide, out_binary, level_counts, level + 1)


@wp.kernel
def refresh_boxes(sources: wp.array(dtype=int), children: wp.array(dtype=wp.vec2i), bounds: wp.array(dtype=wp.vec4),
                  nodes: wp.array(dtype=wp.vec4)):
    """After a refit of the binary tree: rewrite each wide node's boxes from its slots' binary edges (one
    thread per wide node, which owns its rows; the codes stay)."""
    w = wp.tid()
    slot_edge = vec8i()
    for s in range(WIDTH):
        slot_edge[s] = sources[WIDTH * w + s]
    write_boxes(nodes, w, children, bounds, slot_edge)


def collapse_to_wide8(tree: Bvh2, method: str = "sah", max_leaf: int = MAX_WIDE8_LEAF) -> WideBvh8:
    """The eight-wide tree over ``tree``'s primitives (same ``prim_order``), filled level by level: ``sah``
    chooses nodes and leaves of up to ``max_leaf`` primitives by the SAH (``choose_wide8_nodes``);
    ``greedy`` keeps the binary leaves and opens the largest child first."""
    if method not in COLLAPSE_METHODS:
        raise ValueError(f"collapse_to_wide8: unknown method '{method}'; choose one of {COLLAPSE_METHODS}")
    device = tree.children.device
    if method == "sah" and tree.node_count > 0:
        chosen = Wide8Choice(tree, max_leaf)
        choice, span = chosen.choice, chosen.span
    else:
        choice = span = wp.empty(0, dtype=int, device=device)
    return WideBvh8(*collapse_by_levels(tree, collapse_level, __name__, NODE_ROWS, WIDTH, choice, span,
                                        "collapse_to_wide8"))


def refresh_wide8(tree: Bvh2, wide: WideBvh8) -> None:
    """Copy refit boxes of ``tree`` into the eight-wide tree collapsed from it (same topology)."""
    bounds = tree.bounds.view(wp.vec4) if tree.bounds.ndim == 2 else tree.bounds
    children = tree.children.view(wp.vec2i) if tree.children.ndim == 2 else tree.children
    wp.launch(refresh_boxes, dim=wide.node_count, inputs=[wide.sources, children, bounds, wide.nodes],
              device=wide.nodes.device)


def wide8_child_codes(wide: WideBvh8):
    """Per wide node its eight child codes (numpy int32 [W, 8]): for tests and host-side checks."""
    rows = wide.nodes.numpy().reshape(-1, NODE_ROWS, 4)
    return rows[:, CODES_ROW:CODES_ROW + 2, :].reshape(-1, WIDTH).view("int32").copy()

