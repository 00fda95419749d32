"""Which binary nodes become four-wide nodes and which subtrees become leaves: the SAH-optimal choice over a
fixed binary tree, by dynamic programming bottom up (Ylitie, Karras and Laine, "Efficient Incoherent Ray
Traversal on GPUs Through Compressed Wide BVHs", HPG 2017, sec. 3.1, for four children).

Why: the greedy collapse (open the largest child until four) keeps every binary leaf as it is and never
weighs a node visit against triangle tests, so one-primitive trees stay one-primitive wide trees and
trees with bigger leaves keep leaves where their triangles lie far apart. Here, for binary subtree n of
box area A(n) (half areas; with the costs below):

    cost(n, 1) = min(leaf(n), A(n) * NODE_COST + dist(n, 4))     n as one child: a leaf or a wide node
    cost(n, i) = min(cost(n, i - 1), dist(n, i))  for i = 2..4   n spread over at most i children
    dist(n, i) = min over k = 1..i-1 of cost(left, k) + cost(right, i - k)
    leaf(n)    = A(n) * PRIM_COST * |n| for subtrees of at most ``max_leaf`` primitives that are contiguous
                 in ``prim_order`` (a leaf is a range of it), else infinite

and a binary leaf costs A * PRIM_COST * count whatever i. The root is a wide node: A * NODE_COST +
dist(root, 4). The collapse (``wide.collapse_to_wide``) reads the argmins back top down.

Costs: one wide node visit (four box tests) against one triangle test, measured on an H100 from two trees
of the same builder with different leaf sizes (BENCHMARKS.md, session 4: their diffuse and camera rates
give a triangle test 0.86 and 1.0 node visits): equal costs.
"""

from __future__ import annotations

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..intrinsics import load_float4_from_l2, store_float4, thread_fence
from .layout import encode_leaf, half_area, leaf_count, leaf_first
from .refit import reachable_leaf_slot

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

NODE_COST = 1.0
PRIM_COST = 1.0
MAX_WIDE_LEAF = 4  # primitives a merged leaf may hold (the binary tree's own leaves stay whatever size)
BIG = 1.0e30
NOT_CONTIGUOUS = -1  # a subtree's count when its primitives are no range of prim_order

# ``choice`` bits per binary node: bit 0, cost(n, 1) is the leaf; bits 2i-3 and 2i-2 for i = 2..4, the
# k of dist(n, i) that cost(n, i) takes (0: it takes cost(n, i - 1)); bits 7-8, the k of dist(n, 4) for the
# wide node n becomes.
LEAF_BIT = 1
NODE_SPLIT_SHIFT = 7


@wp.func
def slot_area(bounds: wp.array(dtype=wp.vec4), node: int, side: int) -> float:
    """Half the area of the box in child slot ``side`` of binary node ``node`` (``layout``'s rows)."""
    row = bounds[3 * node + side]
    z = bounds[3 * node + 2]
    return half_area(wp.vec3(row[0], row[2], z[2 * side]), wp.vec3(row[1], row[3], z[2 * side + 1]))


@wp.func
def node_area(bounds: wp.array(dtype=wp.vec4), node: int) -> float:
    """Half the area of binary node ``node``'s box: the union of its two child slots."""
    l = bounds[3 * node + 0]
    r = bounds[3 * node + 1]
    z = bounds[3 * node + 2]
    lo = wp.vec3(wp.min(l[0], r[0]), wp.min(l[2], r[2]), wp.min(z[0], z[2]))
    hi = wp.vec3(wp.max(l[1], r[1]), wp.max(l[3], r[3]), wp.max(z[1], z[3]))
    return half_area(lo, hi)


@wp.func
def slots_split(choice: int, slots: int) -> int:
    """The k (left child's share) with which cost(n, slots) spreads n, or 0 when it takes cost(n, slots - 1)."""
    return (choice >> (2 * slots - 3)) & 3


@wp.func
def node_split(choice: int) -> int:
    """The left child's share of the four children of the wide node made from n."""
    return (choice >> NODE_SPLIT_SHIFT) & 3


@wp.func
def child_costs(children: wp.array2d(dtype=int), bounds: wp.array(dtype=wp.vec4), cost: wp.array(dtype=float),
                span: wp.array(dtype=int), node: int, side: int, prim_cost: float):
    """cost(child, 1..4), first primitive slot and count (NOT_CONTIGUOUS or the count) of a node's child.
    An internal child's figures were written by another thread: read through L2, never a stale L1 line."""
    c = children[node, side]
    if c < 0:
        v = slot_area(bounds, node, side) * prim_cost * float(leaf_count(c))
        return wp.vec4(v), leaf_first(c), leaf_count(c)
    return load_float4_from_l2(cost, 4 * c), wp.atomic_add(span, 2 * c, 0), wp.atomic_add(span, 2 * c + 1, 0)


@wp.func
def pick(best: float, best_k: int, candidate: float, k: int):
    if candidate < best:
        return candidate, k
    return best, best_k


@wp.func
def node_or_leaf(bounds: wp.array(dtype=wp.vec4), node: int, children_cost: float, node_cost: float,
                 prim_cost: float, max_leaf: int, l_first: int, l_count: int, r_first: int, r_count: int):
    """Binary subtree ``node`` as a wide node over its best ``children_cost`` or as one leaf (BIG where its
    primitives are no range of prim_order or more than ``max_leaf``): (as node, as leaf, its count or
    NOT_CONTIGUOUS). Both widths' choices."""
    area = node_area(bounds, node)
    count = NOT_CONTIGUOUS
    if l_count > 0 and r_count > 0 and (l_first + l_count == r_first or r_first + r_count == l_first):
        count = l_count + r_count
    as_leaf = float(BIG)
    if count > 0 and count <= max_leaf:
        as_leaf = area * prim_cost * float(count)
    return area * node_cost + children_cost, as_leaf, count


@wp.kernel
def choose_wide_nodes(children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int),
                      bounds: wp.array(dtype=wp.vec4), max_leaf: int, node_cost: float, prim_cost: float,
                      arrivals: wp.array(dtype=int), cost: wp.array(dtype=float), span: wp.array(dtype=int),
                      choice: wp.array(dtype=int), root_cost: wp.array(dtype=float)):
    """One thread per child slot that holds a leaf; the second thread to reach a node evaluates it (both
    children's figures are final then) and climbs on, as ``refit.propagate_bounds`` does."""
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
        d2 = l[0] + r[0]
        d3, k3 = pick(l[0] + r[1], 1, l[1] + r[0], 2)
        d4, k4 = pick(l[0] + r[2], 1, l[1] + r[1], 2)
        d4, k4 = pick(d4, k4, l[2] + r[0], 3)
        as_node, as_leaf, count = node_or_leaf(bounds, node, d4, node_cost, prim_cost, max_leaf, l_first, l_count,
                                               r_first, r_count)
        bits = k4 << NODE_SPLIT_SHIFT
        c1 = as_node
        if as_leaf <= as_node:
            c1 = as_leaf
            bits = bits | LEAF_BIT
        c2, s2 = pick(c1, 0, d2, 1)
        c3, s3 = pick(c2, 0, d3, k3)
        c4, s4 = pick(c3, 0, d4, k4)
        choice[node] = bits | (s2 << 1) | (s3 << 3) | (s4 << 5)
        span[2 * node] = wp.min(l_first, r_first)
        span[2 * node + 1] = count
        store_float4(cost, 4 * node, wp.vec4(c1, c2, c3, c4))
        link = node_parent[node]
        if link < 0:
            root_cost[0] = as_node
            return
        node = link >> 1


class WideChoice:
    """``choose_wide_nodes``' result for one tree: per binary node its choice bits and primitive range
    (``span``: first, count), and the optimum's cost (un-normalised half areas) for tests."""

    kernel = choose_wide_nodes
    slots = 4  # costs kept per binary node: cost(n, 1..slots)
    default_max_leaf = MAX_WIDE_LEAF

    def __init__(self, tree, max_leaf: int | None = None, node_cost: float = NODE_COST,
                 prim_cost: float = PRIM_COST):
        max_leaf = self.default_max_leaf if max_leaf is None else max_leaf
        device = tree.children.device
        count = tree.node_count
        bounds = tree.bounds.view(wp.vec4) if tree.bounds.ndim == 2 else tree.bounds
        children = tree.children.reshape((count, 2)) if tree.children.ndim == 1 else tree.children
        self.choice = wp.zeros(count, dtype=int, device=device)
        self.span = wp.zeros(2 * count, dtype=int, device=device)
        self.root_cost = wp.zeros(1, dtype=float, device=device)
        arrivals = wp.zeros(count, dtype=int, device=device)
        cost = wp.zeros(self.slots * count, dtype=float, device=device)
        wp.launch(self.kernel, dim=2 * count, device=device,
                  inputs=[children, tree.node_parent, bounds, max_leaf, node_cost, prim_cost, arrivals, cost,
                          self.span, self.choice, self.root_cost])


def make_sah_slots(width: int, vector, node_split, slots_split, no_source: int, empty_child: int):
    """The read-back of a wide SAH choice for ``width`` slots (``vector``: the int vector of that length;
    ``node_split`` and ``slots_split``: that width's choice bits; ``no_source`` and ``empty_child``: what an
    unused slot holds)."""

    @wp.func
    def sah_slots(binary_node: int, children: wp.array(dtype=wp.vec2i), choice: wp.array(dtype=int),
                  span: wp.array(dtype=int)):
        """The children of the wide node made from ``binary_node`` as the SAH chose them: each binary child
        spread over its share of the slots, down the argmins (a stack of at most ``width`` (edge, share)
        pairs). Subtrees chosen as leaves get leaf codes of their primitive range. (edges, codes, count)."""
        edges = vector(no_source)
        codes = vector(empty_child)
        pair = children[binary_node]
        if pair[0] == pair[1]:  # a one-primitive tree repeats its leaf in both slots
            edges[0] = binary_node * 2
            codes[0] = pair[0]
            return edges, codes, 1
        k = node_split(choice[binary_node])
        stack_edge = vector(0)
        stack_share = vector(0)
        stack_edge[0] = binary_node * 2 + 1  # popped from the end: left first
        stack_share[0] = width - k
        stack_edge[1] = binary_node * 2
        stack_share[1] = k
        sp = int(2)
        count = int(0)
        while sp > 0:
            sp -= 1
            e = stack_edge[sp]
            share = stack_share[sp]
            code = children[e / 2][e % 2]
            if code < 0 or share == 1:
                if code >= 0 and (choice[code] & LEAF_BIT) != 0:
                    code = encode_leaf(span[2 * code], span[2 * code + 1])
                edges[count] = e
                codes[count] = code
                count += 1
            else:
                split = slots_split(choice[code], share)
                if split == 0:
                    stack_share[sp] = share - 1
                    sp += 1
                else:
                    stack_edge[sp] = code * 2 + 1
                    stack_share[sp] = share - split
                    stack_edge[sp + 1] = code * 2
                    stack_share[sp + 1] = split
                    sp += 2
        return edges, codes, count

    return sah_slots
