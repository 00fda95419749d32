"""Multi-primitive leaves chosen by the SAH: a finished binary tree (one primitive per leaf) has every
subtree of at most ``max_leaf_size`` primitives turned into one leaf where that is cheaper by the SAH than
keeping its nodes, then its unreachable nodes compacted away (``compact``).

Why: a leaf of a few primitives saves node visits and 48 bytes of boxes per node; a size threshold alone
(every range of at most four) also makes leaves where the primitives are far apart, so rays test more
triangles than they save boxes. The SAH decides per subtree, bottom up: with the shared constants
(``layout``), a node of box area A costs min(C_tri * count * A, C_trav * A + cost(left) + cost(right)), the
first only for subtrees of at most ``max_leaf_size`` primitives that sit contiguously in ``prim_order``
(true for every builder here below HLBVH2's cluster level).

Steps: ``choose_leaves`` (one thread per leaf slot, climbing with arrival counters as the refit does) writes
each node's cost, primitive range and choice; ``find_topmost_chosen`` finds the topmost chosen node above
each node; ``hang_new_leaves`` puts each topmost chosen node into its parent as a leaf and unlinks the nodes
under it; compaction and a refit follow.
"""

from __future__ import annotations

import warp as wp

from ..intrinsics import thread_fence
from .compact import compact_nodes
from .layout import NO_PARENT, SAH_INTERSECTION_COST, SAH_TRAVERSAL_COST, Bvh2, encode_leaf, half_area
from .refit import leaf_in_slot, reachable_leaf_slot, refit_bottom_up

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile

CHOSEN = 1  # in ``choice``, zero-initialised: nodes stay nodes unless the SAH chose a leaf


@wp.func
def slot_area(bounds: wp.array(dtype=wp.vec4), node: int, side: int) -> float:
    row = bounds[3 * node + side]
    z = bounds[3 * node + 2]
    return half_area(wp.vec3(row[0], row[2], z[2 * side]), wp.vec3(row[1], row[3], z[2 * side + 1]))


@wp.func
def node_area(bounds: wp.array(dtype=wp.vec4), node: int) -> float:
    l = bounds[3 * node + 0]
    r = bounds[3 * node + 1]
    z = bounds[3 * node + 2]
    lo = wp.vec3(wp.min(l[0], r[0]), wp.min(l[2], r[2]), wp.min(z[0], z[2]))
    hi = wp.vec3(wp.max(l[1], r[1]), wp.max(l[3], r[3]), wp.max(z[1], z[3]))
    return half_area(lo, hi)


@wp.kernel
def choose_leaves(children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int), bounds: wp.array(dtype=wp.vec4), max_leaf_size: int,
                  arrivals: wp.array(dtype=int), slot_cost: wp.array(dtype=float), slot_first: wp.array(dtype=int),
                  slot_count: wp.array(dtype=int), node_first: wp.array(dtype=int),
                  node_count: wp.array(dtype=int), choice: wp.array(dtype=int)):
    """Per node: the SAH's cheaper of (leaf, subtree), the range of its primitives, and whether it chose
    to be a leaf. Each slot (node * 2 + side) receives its child's cost and range from the child's thread."""
    slot = wp.tid()
    if not reachable_leaf_slot(children, node_parent, slot):
        return
    node, side, first, count = leaf_in_slot(children, slot)
    cost = SAH_INTERSECTION_COST * float(count) * slot_area(bounds, node, side)
    while True:
        slot_cost[2 * node + side] = cost
        slot_first[2 * node + side] = first
        slot_count[2 * node + side] = count
        thread_fence()
        if wp.atomic_add(arrivals, node, 1) == 0:
            return
        thread_fence()
        other = 2 * node + 1 - side
        other_cost = wp.atomic_add(slot_cost, other, 0.0)  # through L2: written by another thread
        other_first = wp.atomic_add(slot_first, other, 0)
        other_count = wp.atomic_add(slot_count, other, 0)
        area = node_area(bounds, node)
        split_cost = SAH_TRAVERSAL_COST * area + cost + other_cost
        contiguous = first + count == other_first or other_first + other_count == first
        first = wp.min(first, other_first)
        count += other_count
        node_first[node] = first
        node_count[node] = count
        cost = split_cost
        link = node_parent[node]
        if link < 0:
            return  # the root stays a node
        leaf_cost = SAH_INTERSECTION_COST * float(count) * area
        if contiguous and count <= max_leaf_size and leaf_cost <= split_cost:
            choice[node] = CHOSEN
            cost = leaf_cost
        node = link >> 1
        side = link & 1


@wp.func
def topmost_chosen(node: int, node_parent: wp.array(dtype=int), choice: wp.array(dtype=int)) -> int:
    """The highest node at or above ``node`` that chose to be a leaf, or -1."""
    found = int(-1)
    current = node
    while current >= 0:
        if choice[current] == CHOSEN:
            found = current
        link = node_parent[current]
        current = wp.where(link < 0, -1, link >> 1)
    return found


@wp.kernel
def find_topmost_chosen(node_parent: wp.array(dtype=int), choice: wp.array(dtype=int), inside: wp.array(dtype=int)):
    """Which topmost chosen node (if any) each node lies under or is."""
    node = wp.tid()
    inside[node] = topmost_chosen(node, node_parent, choice)


@wp.kernel
def hang_new_leaves(inside: wp.array(dtype=int), node_first: wp.array(dtype=int), node_count: wp.array(dtype=int),
                    children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int)):
    node = wp.tid()
    top = inside[node]
    if top < 0:
        return
    if top == node:  # a topmost chosen node: its parent holds it as a leaf now
        link = node_parent[node]
        children[link >> 1, link & 1] = encode_leaf(node_first[node], node_count[node])
    node_parent[node] = NO_PARENT  # each thread reads and clears only its own node's link


def collapse_leaves(tree: Bvh2, prim_lo: wp.array, prim_hi: wp.array, max_leaf_size: int) -> Bvh2:
    """``tree`` (boxes refit) with SAH-chosen leaves of up to ``max_leaf_size`` primitives, compacted and
    refit. The arrays of ``tree`` are consumed."""
    device = tree.children.device
    count = tree.node_count
    if count < 2 or max_leaf_size < 2:
        return tree
    bounds = tree.bounds.view(wp.vec4) if tree.bounds.ndim == 2 else tree.bounds
    ints = lambda size: wp.zeros(size, dtype=int, device=device)
    arrivals, choice, node_first, node_count = ints(count), ints(count), ints(count), ints(count)
    slot_cost = wp.zeros(2 * count, dtype=float, device=device)
    slot_first, slot_count = ints(2 * count), ints(2 * count)
    wp.launch(choose_leaves, dim=2 * count, device=device,
              inputs=[tree.children, tree.node_parent, bounds, max_leaf_size, arrivals, slot_cost,
                      slot_first, slot_count, node_first, node_count, choice])
    del arrivals, slot_cost, slot_first, slot_count
    inside = ints(count)
    wp.launch(find_topmost_chosen, dim=count, inputs=[tree.node_parent, choice, inside], device=device)
    wp.launch(hang_new_leaves, dim=count, device=device,
              inputs=[inside, node_first, node_count, tree.children, tree.node_parent])
    del inside, choice, node_first, node_count
    parts = [tree.children, tree.node_parent]
    tree.children = tree.node_parent = tree.bounds = None
    children, node_parent = compact_nodes(parts)
    out = Bvh2(wp.empty((3 * int(children.shape[0]), 4), dtype=float, device=device), children, tree.prim_order,
               node_parent, tree.root_box, f"{tree.builder}+sah{max_leaf_size}", tree.prim_count)
    refit_bottom_up(out, prim_lo, prim_hi)
    return out
