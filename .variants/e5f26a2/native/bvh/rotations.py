"""Restructuring a refit tree in place by tree rotations (Kopta, Ize, Spjut, Brunvand, Davis and Kensler,
"Fast, Effective BVH Updates for Animated Scenes", I3D 2012): subtrees move to where they lower the SAH,
with no rebuild and no new nodes.

Why: a deforming mesh keeps its connectivity, so most of its tree stays good; what degrades is where parts
slid past each other. A rotation at node N swaps one of N's children with a grandchild on the other side
(or two grandchildren across N's children). Every box in the tree keeps its area except those of N's
children whose contents changed, so a rotation's SAH change is exactly their area change (times the
traversal cost): a rotation is taken only where it lowers the cost, and the whole tree's SAH can only fall.

A sweep is one launch that climbs from the leaves as the refit does: the second child to arrive at a node
rotates it, then climbs on. By then everything below has rotated, and nothing else touches the rows a rotation
rewrites (N's and one or two of its children's): those below are done, those above wait for N. Rows other
threads wrote are read through L2. Node boxes stay exact: N's own box is the union of the same grandchildren
before and after. (A launch per depth over nodes sorted by depth did the same: H200, dragon 8.4 ms a sweep.)
"""

from __future__ import annotations

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..intrinsics import load_int_from_l2, thread_fence
from .layout import Bvh2, half_area
from .refit import load_child_box_coherent, store_child_box

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

# A rotation must lower the changed children's area by this fraction of N's area: float noise never churns.
MIN_RELATIVE_GAIN = 1e-4


@wp.func
def set_parent(node_parent: wp.array(dtype=int), child: int, node: int, side: int):
    if child >= 0:
        node_parent[child] = node * 2 + side


@wp.func
def swap_with_nephew(node: int, side: int, k: int, children: wp.array(dtype=int), node_parent: wp.array(dtype=int),
                     bounds: wp.array(dtype=float), reference: wp.array(dtype=float), mine: int, other: int,
                     mine_lo: wp.vec3, mine_hi: wp.vec3, other_lo: wp.vec3, other_hi: wp.vec3):
    """Rotations 0 and 1: N's child ``side`` (``mine``) trades places with child k of N's other child; the other
    child's new box (``other_lo``, ``other_hi``) holds mine and its remaining child."""
    g = load_int_from_l2(children, 2 * other + k)
    g_lo, g_hi = load_child_box_coherent(bounds, other, k)
    children[2 * node + side] = g
    store_child_box(bounds, node, side, g_lo, g_hi)
    children[2 * other + k] = mine
    store_child_box(bounds, other, k, mine_lo, mine_hi)
    store_child_box(bounds, node, 1 - side, other_lo, other_hi)
    set_parent(node_parent, g, node, side)
    set_parent(node_parent, mine, other, k)
    if reference.shape[0] > 0:
        reference[2 * other] = -1.0


@wp.func
def rotate_node(node: int, children: wp.array(dtype=int), node_parent: wp.array(dtype=int),
                bounds: wp.array(dtype=float), reference: wp.array(dtype=float)) -> int:
    """The best of N's six rotations, if it lowers the SAH (module docstring); 1 if one was made. ``children``
    flat (node * 2 + side). A child whose primitives changed loses its ``reference`` (``local_rebuild``'s
    (K, Λ) at build time, a pair a node; empty: none kept): it was never built with those primitives."""
    l = load_int_from_l2(children, 2 * node)
    r = load_int_from_l2(children, 2 * node + 1)
    l_lo, l_hi = load_child_box_coherent(bounds, node, 0)
    r_lo, r_hi = load_child_box_coherent(bounds, node, 1)
    best = float(MIN_RELATIVE_GAIN) * half_area(wp.min(l_lo, r_lo), wp.max(l_hi, r_hi))
    choice = int(-1)
    k_best = int(0)
    new_a_lo = wp.vec3(0.0)
    new_a_hi = wp.vec3(0.0)
    new_b_lo = wp.vec3(0.0)
    new_b_hi = wp.vec3(0.0)
    for k in range(2):
        for side in range(2):  # choice side: child side <-> the other child's child k
            mine_lo = wp.where(side == 0, l_lo, r_lo)
            mine_hi = wp.where(side == 0, l_hi, r_hi)
            other = wp.where(side == 0, r, l)
            if other >= 0:  # the other child becomes mine + its child 1 - k
                o_lo, o_hi = load_child_box_coherent(bounds, other, 1 - k)
                u_lo = wp.min(mine_lo, o_lo)
                u_hi = wp.max(mine_hi, o_hi)
                gain = half_area(wp.where(side == 0, r_lo, l_lo), wp.where(side == 0, r_hi, l_hi)) - \
                    half_area(u_lo, u_hi)
                if gain > best:
                    best, choice, k_best, new_a_lo, new_a_hi = gain, side, k, u_lo, u_hi
        if l >= 0 and r >= 0:  # choice 2: L's child 0 <-> R's child k
            a_lo, a_hi = load_child_box_coherent(bounds, l, 0)
            a1_lo, a1_hi = load_child_box_coherent(bounds, l, 1)
            b_lo, b_hi = load_child_box_coherent(bounds, r, k)
            b1_lo, b1_hi = load_child_box_coherent(bounds, r, 1 - k)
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
        return 0
    k = k_best
    if choice < 2:
        swap_with_nephew(node, choice, k, children, node_parent, bounds, reference,
                         wp.where(choice == 0, l, r), wp.where(choice == 0, r, l),
                         wp.where(choice == 0, l_lo, r_lo), wp.where(choice == 0, l_hi, r_hi), new_a_lo, new_a_hi)
    else:
        a = load_int_from_l2(children, 2 * l)
        b = load_int_from_l2(children, 2 * r + k)
        a_lo, a_hi = load_child_box_coherent(bounds, l, 0)
        b_lo, b_hi = load_child_box_coherent(bounds, r, k)
        children[2 * l] = b
        store_child_box(bounds, l, 0, b_lo, b_hi)
        children[2 * r + k] = a
        store_child_box(bounds, r, k, a_lo, a_hi)
        store_child_box(bounds, node, 0, new_a_lo, new_a_hi)
        store_child_box(bounds, node, 1, new_b_lo, new_b_hi)
        set_parent(node_parent, b, l, 0)
        set_parent(node_parent, a, r, k)
        if reference.shape[0] > 0:
            reference[2 * l] = -1.0
            reference[2 * r] = -1.0
    return 1


@wp.kernel
def rotate_climbing(children: wp.array(dtype=int), node_parent: wp.array(dtype=int), bounds: wp.array(dtype=float),
                    arrivals: wp.array(dtype=int), reference: wp.array(dtype=float), rotations: wp.array(dtype=int)):
    """One thread per child slot that holds a leaf; the second to arrive at a node rotates it and climbs."""
    slot = wp.tid()
    node = slot >> 1
    if children[slot] >= 0 or (node != 0 and node_parent[node] < 0):
        return
    made = int(0)
    while True:
        thread_fence()
        if wp.atomic_add(arrivals, node, 1) == 0:
            break
        thread_fence()
        made += rotate_node(node, children, node_parent, bounds, reference)
        link = node_parent[node]
        if link < 0:
            break
        node = link >> 1
    if made > 0:
        wp.atomic_add(rotations, 0, made)


def rotate_tree(tree: Bvh2, sweeps: int = 1, reference: wp.array | None = None) -> wp.array:
    """Rotate ``tree`` (its binary ``bounds`` present, as after a refit) in place, ``sweeps`` bottom-up
    passes; returns the count of rotations made, on the device (read it only when needed: a read-back is a
    synchronisation). prim_order, leaves and the root box are untouched; ``reference`` (per node,
    ``local_rebuild``) follows the nodes whose primitives changed."""
    device = tree.children.device
    rotations = wp.zeros(1, dtype=int, device=device)
    n = tree.node_count
    if n < 2 or tree.bounds is None:
        return rotations
    if reference is None:
        reference = wp.empty(0, dtype=float, device=device)
    arrivals = wp.empty(n, dtype=int, device=device)
    for _ in range(sweeps):
        arrivals.zero_()
        wp.launch(rotate_climbing, dim=2 * n, device=device,
                  inputs=[tree.children.flatten(), tree.node_parent, tree.bounds.flatten(), arrivals, reference,
                          rotations])
    return rotations
