"""Bottom-up box propagation: the last step of every build and, on its own, the refit of a tree whose
primitives moved but kept their topology.

One thread per child slot that holds a leaf (slots of nodes no ray reaches are skipped) computes the leaf's
box, stores it in that slot, then bumps the node's arrival counter; the second thread to arrive unions both
slots and climbs on, so every node is written exactly once (Karras 2012, sec. 4). A device-wide fence before
each arrival and reads of the sibling's slot that bypass L1 (``ld.global.cg``) make the sibling's box visible
across SMs; each slot is one 16-byte and one 8-byte access.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..intrinsics import load_float2_from_l2, load_float4_from_l2, store_float2, store_float4, thread_fence
from .layout import LEAF_COUNT_BITS, LEAF_COUNT_MASK, SAH_INTERSECTION_COST, SAH_TRAVERSAL_COST, Bvh2

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)


@wp.func
def store_child_box(bounds: wp.array(dtype=float), node: int, side: int, lo: wp.vec3, hi: wp.vec3):
    """One 16-byte store of the slot's x and y row, one 8-byte store of its half of the z row."""
    store_float4(bounds, node * 12 + side * 4, wp.vec4(lo[0], hi[0], lo[1], hi[1]))
    store_float2(bounds, node * 12 + 8 + side * 2, lo[2], hi[2])


@wp.func
def child_box(bounds: wp.array(dtype=float), node: int, side: int):
    """lo, hi of a slot with plain loads (what an earlier launch wrote)."""
    base = node * 12 + side * 4
    lo = wp.vec3(bounds[base + 0], bounds[base + 2], bounds[node * 12 + 8 + side * 2])
    hi = wp.vec3(bounds[base + 1], bounds[base + 3], bounds[node * 12 + 9 + side * 2])
    return lo, hi


@wp.func
def load_child_box_coherent(bounds: wp.array(dtype=float), node: int, side: int):
    """Read a slot another thread wrote, through L2, never a stale L1 line (two vector loads)."""
    xy = load_float4_from_l2(bounds, node * 12 + side * 4)
    z = load_float2_from_l2(bounds, node * 12 + 8 + side * 2)
    return wp.vec3(xy[0], xy[2], z[0]), wp.vec3(xy[1], xy[3], z[1])


@wp.func
def reachable_leaf_slot(children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int), slot: int) -> bool:
    """Child slot ``slot`` (node * 2 + side) holds a leaf of a node a ray can reach."""
    node = slot >> 1
    if children[node, slot & 1] >= 0:
        return False
    return node == 0 or node_parent[node] >= 0


@wp.func
def leaf_in_slot(children: wp.array2d(dtype=int), slot: int):
    """(node, side, first, count) of the leaf held in child slot ``slot`` (node * 2 + side)."""
    node = slot >> 1
    side = slot & 1
    code = ~children[node, side]
    return node, side, code >> LEAF_COUNT_BITS, (code & LEAF_COUNT_MASK) + 1


@wp.kernel
def propagate_bounds(children: wp.array2d(dtype=int), prim_order: wp.array(dtype=int),
                     prim_lo: wp.array(dtype=wp.vec3), prim_hi: wp.array(dtype=wp.vec3),
                     node_parent: wp.array(dtype=int), arrivals: wp.array(dtype=int), bounds: wp.array(dtype=float),
                     root_box: wp.array(dtype=wp.vec3)):
    slot = wp.tid()
    if not reachable_leaf_slot(children, node_parent, slot):
        return
    node, side, first, count = leaf_in_slot(children, slot)
    lo = prim_lo[prim_order[first]]
    hi = prim_hi[prim_order[first]]
    for k in range(1, count):
        lo = wp.min(lo, prim_lo[prim_order[first + k]])
        hi = wp.max(hi, prim_hi[prim_order[first + k]])
    while True:
        store_child_box(bounds, node, side, lo, hi)
        thread_fence()
        if wp.atomic_add(arrivals, node, 1) == 0:
            return
        thread_fence()
        other_lo, other_hi = load_child_box_coherent(bounds, node, 1 - side)
        lo = wp.min(lo, other_lo)
        hi = wp.max(hi, other_hi)
        link = node_parent[node]
        if link < 0:
            root_box[0] = lo
            root_box[1] = hi
            return
        node = link >> 1
        side = link & 1


@wp.kernel
def compute_triangle_bounds(positions: wp.array(dtype=wp.vec3), triangles: wp.array2d(dtype=wp.int32),
                            prim_lo: wp.array(dtype=wp.vec3), prim_hi: wp.array(dtype=wp.vec3)):
    t = wp.tid()
    a = positions[triangles[t, 0]]
    b = positions[triangles[t, 1]]
    c = positions[triangles[t, 2]]
    prim_lo[t] = wp.min(wp.min(a, b), c)
    prim_hi[t] = wp.max(wp.max(a, b), c)


def refit_bottom_up(tree: Bvh2, prim_lo: wp.array, prim_hi: wp.array, arrivals: wp.array | None = None,
                    leaf_order: wp.array | None = None) -> None:
    """Recompute every box of ``tree`` from primitive boxes; topology and prim_order stay. ``leaf_order``
    (default ``prim_order``): which box each leaf slot takes (a split tree's references, not its triangles)."""
    device = tree.children.device
    if leaf_order is None:
        leaf_order = tree.prim_order
    if arrivals is None:
        arrivals = wp.zeros(tree.node_count, dtype=int, device=device)
    else:
        arrivals.zero_()
    wp.launch(propagate_bounds, dim=2 * tree.node_count, device=device,
              inputs=[tree.children, leaf_order, prim_lo, prim_hi, tree.node_parent, arrivals,
                      tree.bounds.flatten(), tree.root_box])


@wp.kernel
def measure_leaf_depths(children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int),
                        deepest: wp.array(dtype=int)):
    """Internal nodes from each leaf up to the root (the traversal stack never holds more than this)."""
    slot = wp.tid()
    if not reachable_leaf_slot(children, node_parent, slot):
        return
    depth = int(0)
    node = slot >> 1
    while node >= 0:
        depth += 1
        link = node_parent[node]
        node = wp.where(link < 0, -1, link >> 1)
    wp.atomic_max(deepest, 0, depth)


def tree_depth(tree: Bvh2) -> int:
    """Internal nodes on the longest root-to-leaf path."""
    deepest = wp.zeros(1, dtype=int, device=tree.children.device)
    wp.launch(measure_leaf_depths, dim=2 * tree.node_count, inputs=[tree.children, tree.node_parent, deepest],
              device=tree.children.device)
    return int(deepest.numpy()[0])


@wp.func
def box_area(lo: wp.vec3, hi: wp.vec3) -> float:
    d = wp.max(hi - lo, wp.vec3(0.0))
    return 2.0 * (d[0] * d[1] + d[1] * d[2] + d[2] * d[0])


# Threads of the SAH sum: each sums its share of the nodes (grid-stride, so neighbouring threads read
# neighbouring nodes) and adds it with one atomic. One float64 atomic per node onto the one total serialised
# 871K adds on the dragon: 1.60 ms of a 6.6 ms refit frame on the H100 (session 8).
SAH_SUM_THREADS = 1 << 15


@wp.func
def node_sah(node: int, bounds: wp.array(dtype=float), children: wp.array2d(dtype=int)) -> float:
    """Internal node's two slots: area times their cost (traversal, or the leaf's primitives)."""
    cost = float(0.0)
    for side in range(2):
        base = node * 12 + side * 4
        lo = wp.vec3(bounds[base + 0], bounds[base + 2], bounds[node * 12 + 8 + side * 2])
        hi = wp.vec3(bounds[base + 1], bounds[base + 3], bounds[node * 12 + 9 + side * 2])
        child = children[node, side]
        weight = float(SAH_TRAVERSAL_COST)
        if child < 0:
            weight = SAH_INTERSECTION_COST * float(((~child) & LEAF_COUNT_MASK) + 1)
        cost += box_area(lo, hi) * weight
    return cost


@wp.func
def leaf_surface(node: int, bounds: wp.array(dtype=float), children: wp.array2d(dtype=int)) -> float:
    """Surface area of the node's slots that hold leaves (``local_rebuild``'s Λ)."""
    surface = float(0.0)
    for side in range(2):
        if children[node, side] < 0:
            base = node * 12 + side * 4
            lo = wp.vec3(bounds[base + 0], bounds[base + 2], bounds[node * 12 + 8 + side * 2])
            hi = wp.vec3(bounds[base + 1], bounds[base + 3], bounds[node * 12 + 9 + side * 2])
            surface += box_area(lo, hi)
    return surface


@wp.kernel
def accumulate_sah(bounds: wp.array(dtype=float), children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int),
                   total: wp.array(dtype=wp.float64), index: int, node_count: int, threads: int,
                   leaf_total: wp.array(dtype=wp.float64)):
    """Every reachable internal node's ``node_sah`` into ``total[index]`` (node 0 and every node with a
    parent link are reachable; nodes inside collapsed leaves keep -1), and where ``leaf_total`` is not empty
    its leaves' surface into ``leaf_total[index]``."""
    leaves = leaf_total.shape[0] > 0
    cost = wp.float64(0.0)
    surface = wp.float64(0.0)
    for node in range(wp.tid(), node_count, threads):
        if node == 0 or node_parent[node] >= 0:
            cost += wp.float64(node_sah(node, bounds, children))
            if leaves:
                surface += wp.float64(leaf_surface(node, bounds, children))
    wp.atomic_add(total, index, cost)
    if leaves:
        wp.atomic_add(leaf_total, index, surface)


def queue_sah_total(tree: Bvh2, totals: wp.array, index: int, leaf_totals: wp.array | None = None) -> None:
    """Add the tree's unnormalised SAH sum into ``totals[index]`` (float64, zeroed by the caller) without
    waiting for it: a caller with many trees reads all of them back at once (``sah_from_total``); with
    ``leaf_totals``, the leaves' surface area into ``leaf_totals[index]`` too (the root's K and Λ of
    ``local_rebuild``)."""
    device = tree.children.device
    threads = max(1, min(tree.node_count, SAH_SUM_THREADS))
    if leaf_totals is None:
        leaf_totals = wp.empty(0, dtype=wp.float64, device=device)
    wp.launch(accumulate_sah, dim=threads, device=device,
              inputs=[tree.bounds.flatten(), tree.children, tree.node_parent, totals, index, tree.node_count, threads,
                      leaf_totals])


def sah_from_total(total: float, root_box, prim_count: int) -> float:
    """The SAH cost from ``queue_sah_total``'s sum and the root box ([2, 3], host): normalised by the root's
    area (a flat root, all primitives in one leaf's worth of cost)."""
    root = np.asarray(root_box, dtype=np.float64)
    d = (root[1] - root[0]).clip(min=0.0)
    root_area = 2.0 * (d[0] * d[1] + d[1] * d[2] + d[2] * d[0])
    if root_area <= 0.0:
        return float(SAH_TRAVERSAL_COST + SAH_INTERSECTION_COST * prim_count)
    return float(SAH_TRAVERSAL_COST + float(total) / root_area)


def sah_cost_on_device(tree: Bvh2) -> float:
    """``layout.sah_cost`` without copying the tree to the host: one kernel and two small read-backs."""
    totals = wp.zeros(1, dtype=wp.float64, device=tree.children.device)
    queue_sah_total(tree, totals, 0)
    return sah_from_total(totals.numpy()[0], tree.root_box.numpy(), tree.prim_count)
