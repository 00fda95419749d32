"""Restructuring a refit tree in place by tree rotations (Kopta, Ize, Spjut, Brunvand, Davis and Kensler,
"Fast, Effective BVH Updates for Animated Scenes", I3D 2012): subtrees move to where they lower the SAH,
with no rebuild and no new nodes.

Why: a deforming mesh keeps its connectivity, so most of its tree stays good; what degrades is where parts
slid past each other. A rotation at node N swaps one of N's children with a grandchild on the other side
(or two grandchildren across N's children). Every box in the tree keeps its area except the one child of N
whose contents changed, so a rotation's SAH change is exactly that child's area change (times the traversal
cost): a rotation is taken only where it lowers the cost, and the whole tree's SAH can only fall.

A sweep runs bottom up, one launch per depth: a rotation at depth d rewrites rows of N (depth d) and one
child (depth d + 1) and reads two levels down, so nodes of one depth never touch each other's rows, and by the
time depth d runs everything below it has rotated. Node boxes stay exact: N's own box is the union of the
same grandchildren before and after.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .layout import Bvh2, half_area
from .refit import store_child_box

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile

# A rotation must lower the changed child's area by this fraction of N's area: float noise never churns.
MIN_RELATIVE_GAIN = 1e-4
UNREACHABLE_DEPTH = 1 << 30  # sort key of nodes no ray reaches: after every real depth


@wp.func
def child_box(bounds: wp.array(dtype=float), node: int, side: int):
    base = node * 12 + side * 4
    lo = wp.vec3(bounds[base + 0], bounds[base + 2], bounds[node * 12 + 8 + side * 2])
    hi = wp.vec3(bounds[base + 1], bounds[base + 3], bounds[node * 12 + 9 + side * 2])
    return lo, hi


@wp.kernel
def measure_node_depths(children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int),
                        depth: wp.array(dtype=int), histogram: wp.array(dtype=int), order: wp.array(dtype=int)):
    """Each reachable node's depth (root 0), the per-depth counts, and the node ids to be sorted by depth."""
    node = wp.tid()
    order[node] = node
    if node != 0 and node_parent[node] < 0:
        depth[node] = UNREACHABLE_DEPTH
        return
    d = int(0)
    link = node_parent[node]
    while link >= 0 and node != 0:
        d += 1
        node = link >> 1
        link = node_parent[node]
    depth[wp.tid()] = d
    wp.atomic_add(histogram, d, 1)


@wp.func
def set_parent(node_parent: wp.array(dtype=int), child: int, node: int, side: int):
    if child >= 0:
        node_parent[child] = node * 2 + side


@wp.kernel
def rotate_depth(children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int), bounds: wp.array(dtype=float),
                 order: wp.array(dtype=int), first: int, reference: wp.array(dtype=float),
                 rotations: wp.array(dtype=int)):
    """The best of N's six rotations, if it lowers the SAH (module docstring). A child whose primitives
    changed takes N's ``reference`` (``local_rebuild``'s quality at build time; empty: none kept)."""
    node = order[first + wp.tid()]
    l = children[node, 0]
    r = children[node, 1]
    l_lo, l_hi = child_box(bounds, node, 0)
    r_lo, r_hi = child_box(bounds, node, 1)
    node_area = half_area(wp.min(l_lo, r_lo), wp.max(l_hi, r_hi))
    best = float(MIN_RELATIVE_GAIN) * node_area
    choice = int(-1)
    k_best = int(0)
    new_a_lo = wp.vec3(0.0)
    new_a_hi = wp.vec3(0.0)
    new_b_lo = wp.vec3(0.0)
    new_b_hi = wp.vec3(0.0)
    for k in range(2):
        if r >= 0:  # choice 0: L <-> R's child k; R becomes L + R's other child
            o_lo, o_hi = child_box(bounds, r, 1 - k)
            u_lo = wp.min(l_lo, o_lo)
            u_hi = wp.max(l_hi, o_hi)
            gain = half_area(r_lo, r_hi) - half_area(u_lo, u_hi)
            if gain > best:
                best, choice, k_best, new_a_lo, new_a_hi = gain, 0, k, u_lo, u_hi
        if l >= 0:  # choice 1: R <-> L's child k; L becomes R + L's other child
            o_lo, o_hi = child_box(bounds, l, 1 - k)
            u_lo = wp.min(r_lo, o_lo)
            u_hi = wp.max(r_hi, o_hi)
            gain = half_area(l_lo, l_hi) - half_area(u_lo, u_hi)
            if gain > best:
                best, choice, k_best, new_a_lo, new_a_hi = gain, 1, k, u_lo, u_hi
        if l >= 0 and r >= 0:  # choice 2: L's child 0 <-> R's child k
            a_lo, a_hi = child_box(bounds, l, 0)
            a1_lo, a1_hi = child_box(bounds, l, 1)
            b_lo, b_hi = child_box(bounds, r, k)
            b1_lo, b1_hi = child_box(bounds, r, 1 - k)
            nl_lo = wp.min(b_lo, a1_lo)
            nl_hi = wp.max(b_hi, a1_hi)
            nr_lo = wp.min(a_lo, b1_lo)
            nr_hi = wp.max(a_hi, b1_hi)
            gain = (half_area(l_lo, l_hi) + half_area(r_lo, r_hi)) - (half_area(nl_lo, nl_hi)
                                                                       + half_area(nr_lo, nr_hi))
            if gain > best:
                best, choice, k_best = gain, 2, k
                new_a_lo, new_a_hi, new_b_lo, new_b_hi = nl_lo, nl_hi, nr_lo, nr_hi
    if choice < 0:
        return
    k = k_best
    if choice == 0:
        g = children[r, k]
        g_lo, g_hi = child_box(bounds, r, k)
        children[node, 0] = g
        store_child_box(bounds, node, 0, g_lo, g_hi)
        children[r, k] = l
        store_child_box(bounds, r, k, l_lo, l_hi)
        store_child_box(bounds, node, 1, new_a_lo, new_a_hi)
        set_parent(node_parent, g, node, 0)
        set_parent(node_parent, l, r, k)
        if reference.shape[0] > 0:
            reference[r] = reference[node]
    elif choice == 1:
        g = children[l, k]
        g_lo, g_hi = child_box(bounds, l, k)
        children[node, 1] = g
        store_child_box(bounds, node, 1, g_lo, g_hi)
        children[l, k] = r
        store_child_box(bounds, l, k, r_lo, r_hi)
        store_child_box(bounds, node, 0, new_a_lo, new_a_hi)
        set_parent(node_parent, g, node, 1)
        set_parent(node_parent, r, l, k)
        if reference.shape[0] > 0:
            reference[l] = reference[node]
    else:
        a = children[l, 0]
        b = children[r, k]
        a_lo, a_hi = child_box(bounds, l, 0)
        b_lo, b_hi = child_box(bounds, r, k)
        children[l, 0] = b
        store_child_box(bounds, l, 0, b_lo, b_hi)
        children[r, k] = a
        store_child_box(bounds, r, k, a_lo, a_hi)
        store_child_box(bounds, node, 0, new_a_lo, new_a_hi)
        store_child_box(bounds, node, 1, new_b_lo, new_b_hi)
        set_parent(node_parent, b, l, 0)
        set_parent(node_parent, a, r, k)
        if reference.shape[0] > 0:
            reference[l] = reference[node]
            reference[r] = reference[node]
    wp.atomic_add(rotations, 0, 1)


def rotate_tree(tree: Bvh2, sweeps: int = 1, reference: wp.array | None = None) -> int:
    """Rotate ``tree`` (its binary ``bounds`` present, as after a refit) in place, ``sweeps`` bottom-up
    passes; returns the rotations made. prim_order, leaves and the root box are untouched; ``reference``
    (per node, ``local_rebuild``) follows the nodes whose primitives changed."""
    device = tree.children.device
    if reference is None:
        reference = wp.empty(0, dtype=float, device=device)
    n = tree.node_count
    if n < 2 or tree.bounds is None:
        return 0
    bounds = tree.bounds.flatten()
    rotations = wp.zeros(1, dtype=int, device=device)
    for _ in range(sweeps):
        depth = wp.empty(2 * n, dtype=int, device=device)  # (radix sort's scratch: twice the keys)
        order = wp.empty(2 * n, dtype=int, device=device)
        histogram = wp.zeros(n, dtype=int, device=device)
        wp.launch(measure_node_depths, dim=n, inputs=[tree.children, tree.node_parent, depth, histogram, order],
                  device=device)
        wp.utils.radix_sort_pairs(depth, order, n)
        counts = histogram.numpy()
        deepest = int(np.flatnonzero(counts)[-1])
        starts = np.concatenate([[0], np.cumsum(counts)])
        before = int(rotations.numpy()[0])
        for d in range(deepest - 1, -1, -1):  # a node of the deepest level has only leaves below it
            if counts[d]:
                wp.launch(rotate_depth, dim=int(counts[d]), device=device,
                          inputs=[tree.children, tree.node_parent, bounds, order, int(starts[d]), reference,
                                  rotations])
        if int(rotations.numpy()[0]) == before:
            break
    return int(rotations.numpy()[0])

