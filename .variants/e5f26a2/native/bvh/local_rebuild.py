"""Finding the subtrees of a refit tree that "exploded" and rebuilding only those, spliced back in place
(after Garanzha, "Efficient Clustered BVH Update Algorithm for Highly-Dynamic Models", IEEE/EG Symposium on
Interactive Ray Tracing 2008).

Why: when some parts of a mesh fly apart and the rest holds (an arm swept through a body, one wall of fragments
blown off), a full rebuild redoes the whole mesh to fix a part of it, and a refit keeps subtrees whose
triangles are now far apart. K(N) is the sum of node_sah over N's subtree (the unnormalised SAH: the
expected node visits and primitive tests of a ray that enters N's box, times N's area) and Λ(N) the surface
area of the leaves under it. Each node keeps (K, Λ) from when its subtree was last built (``reference``).
After a refit, a subtree's excess

    excess(N) = K_now(N) - K_ref(N) x Λ_now(N) / Λ_ref(N)

is the part of the tree's SAH a rebuild of that subtree alone is forecast to remove: a fresh subtree's cost
is forecast to scale with its leaves' surface, so pieces that flew apart but kept their size are forecast to
cost what they did when grouped, and a stretched region more (optimistic where pieces spread far: a fresh
tree's upper nodes then span the gaps; scaling K by the subtree's box instead was measured too pessimistic,
wall_breach's blown-out bricks were never rebuilt). Which disjoint subtrees to rebuild is a
knapsack over the tree, solved exactly bottom up: a subtree is worth

    value(N) = excess(N) x seconds_per_excess - seconds_per_prim x prims(N) - seconds_per_subtree

(its trace time saved over the frame's samples less its build), best(N) = max(value(N), best(L) + best(R), 0),
and the chosen subtrees are the topmost nodes whose own value is their best. Sizes are bounded: at least
``MIN_SUBTREE_PRIMS``, at most ``max_share`` of the tree (a larger one is the policy's full rebuild), at most
``max_subtrees`` of them (the most valuable) a frame.

A rebuilt subtree over n primitives has n - 1 internal nodes, one primitive a leaf, exactly as the one it
replaces (every builder here emits one primitive per leaf): its nodes are written into the old subtree's
node ids and its leaves into the old leaves' prim_order positions, so nothing outside moves and ancestors'
boxes (same primitives) stay exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..intrinsics import load_float4_from_l2, store_float4, thread_fence
from .builders import build_bvh
from .layout import Bvh2, encode_leaf, half_area, leaf_count, leaf_first
from .refit import child_box, node_sah, reachable_leaf_slot

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

MIN_SUBTREE_PRIMS = 8  # smaller subtrees are not worth a build's launches


@wp.func
def subtree_excess(reference: wp.array(dtype=float), node: int, cost: float, leaves: float) -> float:
    """K_now - K_ref x Λ_now / Λ_ref (module docstring); 0 for a node without a reference (rotated in)."""
    k_ref = reference[2 * node]
    leaves_ref = reference[2 * node + 1]
    if k_ref <= 0.0 or leaves_ref <= 0.0:
        return 0.0
    return cost - k_ref * leaves / leaves_ref


@wp.kernel
def climb_costs(children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int), bounds: wp.array(dtype=float),
                reference: wp.array(dtype=float), seconds_per_excess: float, seconds_per_prim: float,
                seconds_per_subtree: float, min_prims: float, max_prims: float, arrivals: wp.array(dtype=int),
                rows: wp.array(dtype=float), own: wp.array(dtype=int)):
    """One climb from the leaves (the second child to arrive at a node goes on, reading its sibling's row
    through L2 as the refit does) fills each node's row (K(N), primitives, best(N), Λ(N)) and, where a
    ``reference`` is given, the knapsack: ``own`` is 1 where N's value is its best (module docstring)."""
    slot = wp.tid()
    if not reachable_leaf_slot(children, node_parent, slot):
        return
    knapsack = reference.shape[0] > 0
    node = slot >> 1
    while True:
        thread_fence()
        if wp.atomic_add(arrivals, node, 1) == 0:
            return
        thread_fence()
        cost = node_sah(node, bounds, children)
        count = float(0.0)
        split = float(0.0)
        leaves = float(0.0)
        for side in range(2):
            c = children[node, side]
            if c >= 0:
                row = load_float4_from_l2(rows, 4 * c)
                cost += row[0]
                count += row[1]
                split += row[2]
                leaves += row[3]
            else:
                count += float(leaf_count(c))
                lo, hi = child_box(bounds, node, side)
                leaves += 2.0 * half_area(lo, hi)
        best = float(0.0)
        if knapsack:
            excess = subtree_excess(reference, node, cost, leaves)
            best = wp.max(split, 0.0)
            if count >= min_prims and count <= max_prims:
                value = excess * seconds_per_excess - seconds_per_prim * count - seconds_per_subtree
                if value > 0.0 and value >= split:
                    own[node] = 1
                    best = value
        store_float4(rows, 4 * node, wp.vec4(cost, count, best, leaves))
        link = node_parent[node]
        if link < 0:
            return
        node = link >> 1


@wp.kernel
def reference_rows(node_parent: wp.array(dtype=int), rows: wp.array(dtype=float), out: wp.array(dtype=float)):
    node = wp.tid()
    if node != 0 and node_parent[node] < 0:
        return
    out[2 * node] = rows[4 * node]
    out[2 * node + 1] = rows[4 * node + 3]


@wp.kernel
def collect_chosen(node_parent: wp.array(dtype=int), own: wp.array(dtype=int), rows: wp.array(dtype=float),
                   reference: wp.array(dtype=float), seconds_per_excess: float, seconds_per_prim: float,
                   seconds_per_subtree: float, count: wp.array(dtype=int), chosen: wp.array2d(dtype=float)):
    """The knapsack's subtrees, the topmost nodes that take their own value, appended as (node, primitives,
    excess, value) rows (up to the array's capacity; ``count`` may pass it)."""
    node = wp.tid()
    if own[node] == 0:
        return
    link = node_parent[node]
    while link >= 0:
        if own[link >> 1] != 0:
            return
        link = node_parent[link >> 1]
    k = wp.atomic_add(count, 0, 1)
    if k < chosen.shape[0]:
        prims = rows[4 * node + 1]
        excess = subtree_excess(reference, node, rows[4 * node], rows[4 * node + 3])
        chosen[k, 0] = float(node)
        chosen[k, 1] = prims
        chosen[k, 2] = excess
        chosen[k, 3] = excess * seconds_per_excess - seconds_per_prim * prims - seconds_per_subtree


@wp.kernel
def find_segments(children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int), root_segment: wp.array(dtype=int),
                  segment: wp.array(dtype=int)):
    """Each reachable node's rebuilt subtree (the nearest selected ancestor, itself included), or -1."""
    node = wp.tid()
    segment[node] = -1
    if node != 0 and node_parent[node] < 0:
        return
    n = node
    while True:
        if root_segment[n] >= 0:
            segment[node] = root_segment[n]
            return
        link = node_parent[n]
        if link < 0:
            return
        n = link >> 1


@wp.kernel
def gather_segments(children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int), segment: wp.array(dtype=int),
                    root_segment: wp.array(dtype=int), leaf_start: wp.array(dtype=int),
                    node_start: wp.array(dtype=int), leaf_fill: wp.array(dtype=int), node_fill: wp.array(dtype=int),
                    leaf_positions: wp.array(dtype=int), node_ids: wp.array(dtype=int),
                    bad_leaves: wp.array(dtype=int)):
    """Per node: its id into its segment's node list (the root first) and its leaves' prim_order positions
    into the segment's leaf list."""
    node = wp.tid()
    s = segment[node]
    if s < 0:
        return
    if root_segment[node] == s:
        node_ids[node_start[s]] = node
    else:
        node_ids[node_start[s] + 1 + wp.atomic_add(node_fill, s, 1)] = node
    for side in range(2):
        c = children[node, side]
        if c < 0:
            if leaf_count(c) != 1:
                wp.atomic_add(bad_leaves, 0, 1)
            leaf_positions[leaf_start[s] + wp.atomic_add(leaf_fill, s, 1)] = leaf_first(c)


@wp.kernel
def gather_leaf_boxes(leaf_positions: wp.array(dtype=int), leaf_order: wp.array(dtype=int),
                      prim_order: wp.array(dtype=int), prim_lo: wp.array(dtype=wp.vec3),
                      prim_hi: wp.array(dtype=wp.vec3), lo: wp.array(dtype=wp.vec3), hi: wp.array(dtype=wp.vec3),
                      saved_prims: wp.array(dtype=int), saved_leaf_order: wp.array(dtype=int)):
    j = wp.tid()
    position = leaf_positions[j]
    box = leaf_order[position]
    lo[j] = prim_lo[box]
    hi[j] = prim_hi[box]
    saved_prims[j] = prim_order[position]
    saved_leaf_order[j] = box


@wp.kernel
def map_new_nodes(new_parent: wp.array(dtype=int), node_ids: wp.array(dtype=int), start: int,
                  fill: wp.array(dtype=int), old_of_new: wp.array(dtype=int)):
    """Each reachable node of the new subtree takes one of the old subtree's ids; its root takes the old root's."""
    i = wp.tid()
    if i == 0:
        old_of_new[0] = node_ids[start]
    elif new_parent[i] >= 0:
        old_of_new[i] = node_ids[start + 1 + wp.atomic_add(fill, 0, 1)]


@wp.kernel
def splice_subtree(new_children: wp.array2d(dtype=int), new_parent: wp.array(dtype=int),
                   new_bounds: wp.array(dtype=float), new_prims: wp.array(dtype=int), old_of_new: wp.array(dtype=int),
                   leaf_positions: wp.array(dtype=int), leaf_start: int, saved_prims: wp.array(dtype=int),
                   saved_leaf_order: wp.array(dtype=int), children: wp.array2d(dtype=int),
                   node_parent: wp.array(dtype=int), bounds: wp.array(dtype=float), prim_order: wp.array(dtype=int),
                   leaf_order: wp.array(dtype=int), split: int, bad_leaves: wp.array(dtype=int)):
    """One new node into its old id: its rows, its children's parent links, and its leaves' primitives
    into the old leaves' prim_order positions (in the new tree's leaf order)."""
    i = wp.tid()
    if i != 0 and new_parent[i] < 0:
        return
    old = old_of_new[i]
    for side in range(2):
        c = new_children[i, side]
        lo, hi = child_box(new_bounds, i, side)
        base = old * 12 + side * 4
        bounds[base + 0] = lo[0]
        bounds[base + 1] = hi[0]
        bounds[base + 2] = lo[1]
        bounds[base + 3] = hi[1]
        bounds[old * 12 + 8 + side * 2] = lo[2]
        bounds[old * 12 + 9 + side * 2] = hi[2]
        if c >= 0:
            children[old, side] = old_of_new[c]
            node_parent[old_of_new[c]] = old * 2 + side
        else:
            if leaf_count(c) != 1:
                wp.atomic_add(bad_leaves, 0, 1)
            f = leaf_first(c)
            position = leaf_positions[leaf_start + f]
            local = new_prims[f]
            children[old, side] = encode_leaf(position, 1)
            prim_order[position] = saved_prims[leaf_start + local]
            if split != 0:
                leaf_order[position] = saved_leaf_order[leaf_start + local]


@wp.kernel
def take_rebuilt_references(segment: wp.array(dtype=int), fresh: wp.array(dtype=float),
                            reference: wp.array(dtype=float)):
    node = wp.tid()
    if segment[node] >= 0:
        reference[2 * node] = fresh[2 * node]
        reference[2 * node + 1] = fresh[2 * node + 1]


@dataclass
class ExplodedSubtrees:
    """What ``find_exploded`` chose, with the forecast the update policy weighs."""

    roots: np.ndarray  # node ids, largest excess first
    prims: np.ndarray  # primitives under each
    excess: np.ndarray  # each one's forecast saving, unnormalised SAH

    @property
    def primitives(self) -> int:
        return int(self.prims.sum())

    def sah_saving(self, root_box) -> float:
        """The tree's SAH the rebuilds are forecast to remove (``root_box`` [2, 3] host: the SAH's
        normaliser, as ``refit.sah_from_total``: node_sah sums full surface areas)."""
        d = np.maximum(np.asarray(root_box, np.float64)[1] - np.asarray(root_box, np.float64)[0], 0.0)
        area = 2.0 * (d[0] * d[1] + d[1] * d[2] + d[2] * d[0])
        return float(self.excess.sum()) / area if area > 0 else 0.0


def subtree_costs(tree: Bvh2, reference: wp.array | None = None, knapsack: tuple = (0.0, 0.0, 0.0, 0.0, 0.0),
                  own: wp.array | None = None) -> wp.array:
    """float [4I]: (K(N), primitives under N, best(N), Λ(N)) of every reachable node (``tree.bounds``
    present); with a ``reference``, ``knapsack`` = (seconds per excess, per primitive, per subtree, least and
    most primitives) and ``own`` filled as ``climb_costs`` says."""
    device = tree.children.device
    n = tree.node_count
    rows = wp.zeros(4 * n, dtype=float, device=device)
    reference = wp.empty(0, dtype=float, device=device) if reference is None else reference
    own = wp.zeros(n, dtype=int, device=device) if own is None else own
    wp.launch(climb_costs, dim=2 * n, device=device,
              inputs=[tree.children, tree.node_parent, tree.bounds.flatten(), reference, *[float(x) for x in knapsack],
                      wp.zeros(n, dtype=int, device=device), rows, own])
    return rows


def subtree_references(tree: Bvh2) -> wp.array:
    """float [2I]: (K(N), Λ(N)) of every reachable node, the reference a freshly built subtree records."""
    rows = subtree_costs(tree)
    out = wp.zeros(2 * tree.node_count, dtype=float, device=tree.children.device)
    wp.launch(reference_rows, dim=tree.node_count, inputs=[tree.node_parent, rows, out], device=tree.children.device)
    return out


MAX_CHOSEN = 4096  # subtrees one search reports (the most valuable ``max_subtrees`` of them are rebuilt)


def find_exploded(tree: Bvh2, reference: wp.array, seconds_per_excess: float, seconds_per_prim: float,
                  seconds_per_subtree: float, max_share: float = 0.5, max_subtrees: int = 16) -> ExplodedSubtrees:
    """The subtrees worth rebuilding alone (module docstring): ``seconds_per_excess`` is the trace time one
    unit of unnormalised SAH costs over the frame, the others a local build's. One climb, one kernel that
    lists the chosen subtrees, two small read-backs."""
    device = tree.children.device
    n = tree.node_count
    own = wp.zeros(n, dtype=int, device=device)
    knapsack = (seconds_per_excess, seconds_per_prim, seconds_per_subtree, MIN_SUBTREE_PRIMS,
                max_share * tree.prim_count)
    rows = subtree_costs(tree, reference, knapsack, own)
    count = wp.zeros(1, dtype=int, device=device)
    chosen = wp.empty((min(n, MAX_CHOSEN), 4), dtype=float, device=device)
    wp.launch(collect_chosen, dim=n, device=device,
              inputs=[tree.node_parent, own, rows, reference, seconds_per_excess, seconds_per_prim, seconds_per_subtree,
                      count, chosen])
    found = min(int(count.numpy()[0]), chosen.shape[0])
    table = chosen.numpy()[:found].astype(np.float64) if found else np.zeros((0, 4))
    keep = np.argsort(-table[:, 3], kind="stable")[:max_subtrees]
    return ExplodedSubtrees(table[keep, 0].round().astype(np.int64), table[keep, 1].round().astype(np.int64),
                            table[keep, 2])


def value_of_excess(seconds_per_sah: float, root_box) -> float:
    """``find_exploded``'s seconds_per_excess from the trace time of one unit of the tree's SAH (the SAH
    divides the unnormalised sum by the root's full surface area, ``refit.sah_from_total``)."""
    d = np.maximum(np.asarray(root_box, np.float64)[1] - np.asarray(root_box, np.float64)[0], 0.0)
    area = 2.0 * (d[0] * d[1] + d[1] * d[2] + d[2] * d[0])
    return seconds_per_sah / area if area > 0 else 0.0


def rebuild_subtrees(tree: Bvh2, subtrees: ExplodedSubtrees, prim_lo: wp.array, prim_hi: wp.array,
                     builder: str, leaf_order: wp.array | None = None) -> wp.array:
    """Rebuild each chosen subtree with ``builder`` over its leaves' boxes and splice it in place (module
    docstring). ``leaf_order`` as in ``refit_bottom_up`` (a split tree's references; permuted with prim_order).
    ``tree.bounds`` must be present. Returns the node -> rebuilt subtree map (-1 elsewhere)."""
    device = tree.children.device
    n = tree.node_count
    count = len(subtrees.roots)
    split = leaf_order is not None
    leaf_order = tree.prim_order if leaf_order is None else leaf_order
    root_segment_host = np.full(n, -1, np.int32)
    root_segment_host[subtrees.roots] = np.arange(count, dtype=np.int32)
    root_segment = wp.array(root_segment_host, dtype=int, device=device)
    segment = wp.empty(n, dtype=int, device=device)
    wp.launch(find_segments, dim=n, inputs=[tree.children, tree.node_parent, root_segment, segment], device=device)
    prims = subtrees.prims.astype(np.int64)
    leaf_start = np.concatenate([[0], np.cumsum(prims)]).astype(np.int32)
    node_start = np.concatenate([[0], np.cumsum(prims - 1)]).astype(np.int32)
    total = int(leaf_start[-1])
    leaf_positions = wp.empty(total, dtype=int, device=device)
    node_ids = wp.empty(int(node_start[-1]), dtype=int, device=device)
    bad_leaves = wp.zeros(1, dtype=int, device=device)
    wp.launch(gather_segments, dim=n, device=device,
              inputs=[tree.children, tree.node_parent, segment, root_segment,
                      wp.array(leaf_start[:-1], dtype=int, device=device),
                      wp.array(node_start[:-1], dtype=int, device=device), wp.zeros(count, dtype=int, device=device),
                      wp.zeros(count, dtype=int, device=device), leaf_positions, node_ids, bad_leaves])
    if int(bad_leaves.numpy()[0]):
        raise RuntimeError(f"local rebuild met {int(bad_leaves.numpy()[0])} leaves of more than one primitive: "
                           f"every builder must emit one primitive a leaf")
    lo = wp.empty(total, dtype=wp.vec3, device=device)
    hi = wp.empty(total, dtype=wp.vec3, device=device)
    saved_prims = wp.empty(total, dtype=int, device=device)
    saved_leaf_order = wp.empty(total, dtype=int, device=device)
    wp.launch(gather_leaf_boxes, dim=total, device=device,
              inputs=[leaf_positions, leaf_order, tree.prim_order, prim_lo, prim_hi, lo, hi, saved_prims,
                      saved_leaf_order])
    bounds = tree.bounds.flatten()
    for s in range(count):
        first, size = int(leaf_start[s]), int(prims[s])
        new = build_bvh(lo[first:first + size], hi[first:first + size], builder)
        old_of_new = wp.empty(new.node_count, dtype=int, device=device)
        wp.launch(map_new_nodes, dim=new.node_count, device=device,
                  inputs=[new.node_parent, node_ids, int(node_start[s]), wp.zeros(1, dtype=int, device=device),
                          old_of_new])
        wp.launch(splice_subtree, dim=new.node_count, device=device,
                  inputs=[new.children, new.node_parent, new.bounds.flatten(), new.prim_order, old_of_new,
                          leaf_positions, first, saved_prims, saved_leaf_order, tree.children, tree.node_parent,
                          bounds, tree.prim_order, leaf_order, int(split), bad_leaves])
        new.release()
    return segment


def refresh_references(tree: Bvh2, reference: wp.array, segment: wp.array) -> None:
    """After ``rebuild_subtrees``: the rebuilt nodes' reference becomes their new quality (the others keep
    theirs: their primitives did not change)."""
    fresh = subtree_references(tree)
    wp.launch(take_rebuilt_references, dim=tree.node_count, inputs=[segment, fresh, reference],
              device=tree.children.device)
