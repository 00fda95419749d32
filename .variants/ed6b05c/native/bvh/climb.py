"""The radix tree over sorted Morton codes built bottom up with its boxes in one pass (Apetrei, "Fast and
Simple Agglomerative LBVH Construction", 2014), up to cluster roots (HLBVH2) or to the root (LBVH).

Why: Karras' top-down emit (one thread per node, binary searches for its range and split) followed by a
separate bottom-up pass for the boxes reads every code and box twice; climbing from the leaves decides each
node's parent from two neighbouring codes and carries its box along. Internal node s is the node that
splits after sorted position s, so nodes are numbered by split and the root is wherever the top split is:
``move_root_to_node_zero`` puts it where the layout wants it.
"""

from __future__ import annotations

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..intrinsics import count_leading_zeros, thread_fence
from .layout import NO_PARENT, encode_leaf
from .refit import load_child_box_coherent, store_child_box

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)


@wp.func
def common_prefix(keys: wp.array(dtype=int), n: int, i: int, j: int) -> int:
    """Karras' delta: shared leading bits of codes i and j, ties broken by index; -1 outside [0, n)."""
    if j < 0 or j >= n:
        return -1
    a = keys[i]
    b = keys[j]
    if a == b:
        return 32 + count_leading_zeros(i ^ j)
    return count_leading_zeros(a ^ b)


@wp.kernel
def climb_radix_tree(keys: wp.array(dtype=int), n: int, cluster_of: wp.array(dtype=int), order: wp.array(dtype=int),
                      prim_lo: wp.array(dtype=wp.vec3), prim_hi: wp.array(dtype=wp.vec3),
                      other_end: wp.array(dtype=int), children: wp.array2d(dtype=int),
                      node_parent: wp.array(dtype=int), bounds: wp.array(dtype=float), roots: wp.array(dtype=int),
                      cluster_lo: wp.array(dtype=wp.vec3), cluster_hi: wp.array(dtype=wp.vec3)):
    """The bottom levels and their boxes in one pass (Apetrei, "Fast and Simple Agglomerative LBVH
    Construction", 2014): one thread per sorted primitive climbs the radix tree. A node [l, r] is the left
    child of internal node r or the right child of internal node l - 1, whichever split has the longer common
    prefix; the first child to arrive leaves its far end in ``other_end`` and stops, the second joins the
    ranges and boxes and climbs on. Internal node s is the one that splits after sorted position s, so the
    splits between clusters are never used here: they are the top levels' slots. A node whose range is a
    whole cluster is that cluster's root: its code and box go to ``roots`` and the cluster's box. Without
    clusters (``cluster_of`` empty) the one cluster is everything: the climb ends at the root."""
    i = wp.tid()
    clustered = cluster_of.shape[0] > 0
    l = i
    r = i
    p = order[i]
    lo = prim_lo[p]
    hi = prim_hi[p]
    code = encode_leaf(i, 1)
    while True:
        first_of_cluster = l == 0 or (clustered and cluster_of[l - 1] != cluster_of[l])
        last_of_cluster = r == n - 1 or (clustered and cluster_of[r + 1] != cluster_of[r])
        if first_of_cluster and last_of_cluster:
            c = int(0)
            if clustered:
                c = cluster_of[l] - 1
            roots[c] = code
            cluster_lo[c] = lo
            cluster_hi[c] = hi
            return
        # A range at its cluster's edge grows inwards: keys need not order clusters among themselves
        # (topology clusters' keys are Morton codes inside each cluster's own box, ``clusters``).
        go_right = first_of_cluster or (not last_of_cluster
                                        and common_prefix(keys, n, r, r + 1) > common_prefix(keys, n, l - 1, l))
        parent = wp.where(go_right, r, l - 1)
        side = wp.where(go_right, 0, 1)
        store_child_box(bounds, parent, side, lo, hi)
        children[parent, side] = code
        if code >= 0:
            node_parent[code] = parent * 2 + side
        thread_fence()
        other = wp.atomic_exch(other_end, parent, wp.where(go_right, l, r))
        if other < 0:
            return
        thread_fence()
        if go_right:
            r = other
        else:
            l = other
        other_lo, other_hi = load_child_box_coherent(bounds, parent, 1 - side)
        lo = wp.min(lo, other_lo)
        hi = wp.max(hi, other_hi)
        code = parent


@wp.kernel
def move_root_to_node_zero(roots: wp.array(dtype=int), cluster_count: wp.array(dtype=int),
                           cluster_last: wp.array(dtype=int), cluster_lo: wp.array(dtype=wp.vec3),
                           cluster_hi: wp.array(dtype=wp.vec3), top_root_box: wp.array(dtype=wp.vec3),
                           children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int),
                           bounds: wp.array(dtype=wp.vec4), root_box: wp.array(dtype=wp.vec3)):
    """One thread: the layout's root is node 0. The root (the one cluster's root, or the top tree's, in slot
    cluster_last[0]) swaps places with whatever node 0 holds, links mended on both sides."""
    root = int(0)
    if cluster_count[0] == 1:
        root = roots[0]
        root_box[0] = cluster_lo[0]
        root_box[1] = cluster_hi[0]
    else:
        root = cluster_last[0]
        root_box[0] = top_root_box[0]
        root_box[1] = top_root_box[1]
    if root == 0:
        node_parent[0] = NO_PARENT
        return
    zero_link = node_parent[0]  # the parent of what node 0 holds now (-1: nothing reaches it)
    zero_children = wp.vec2i(children[0, 0], children[0, 1])
    for row in range(3):
        keep = bounds[row]
        bounds[row] = bounds[3 * root + row]
        bounds[3 * root + row] = keep
    for side in range(2):
        c = children[root, side]
        if c == 0:  # the root's child was node 0, which moves to the root's old slot
            c = root
        children[0, side] = c
        if c >= 0:
            node_parent[c] = side
        moved = zero_children[side]
        children[root, side] = moved
        if moved >= 0:
            node_parent[moved] = root * 2 + side
    node_parent[0] = NO_PARENT
    if zero_link >= 0 and (zero_link >> 1) != root:
        children[zero_link >> 1, zero_link & 1] = root
        node_parent[root] = zero_link
    elif zero_link >= 0:  # node 0 was a child of the root: now of node 0
        node_parent[root] = zero_link & 1
    else:
        node_parent[root] = NO_PARENT
