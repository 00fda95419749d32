"""HLBVH2: Garanzha, Pantaleoni and McAllister, "Simpler and Faster HLBVH with Work Queues" (HPG 2011),
as Warp kernels for CPU and CUDA, emitting the shared ``Bvh2`` layout.

Steps (each a named launch, see ``build_hlbvh2``):
1. Morton codes of primitive centroids and one radix sort (shared with ``lbvh``).
2. Clusters: runs of primitives whose codes share the top ``CLUSTER_BITS`` bits (the paper's 15-bit
   clusters, a few thousand per scene), found by a head flag and a prefix sum. Each cluster's range is one
   node of the radix tree (a shared prefix is a subtree): its root. At most 2^15 of them, so every cluster
   array is sized without reading the count back.
3. Bottom levels: the hierarchy that splits every sorted range at its highest differing Morton bit (the
   radix tree; the paper builds it top down from a work queue, one level per round). One climb from the
   leaves builds the same nodes with their boxes up to the cluster roots and yields the cluster boxes, with
   no rounds (``climb.climb_radix_tree``).
4. Top levels over clusters, by binned SAH as in the paper, each cluster weighted by its primitive count:
   the grid-binned SAH builder over the cluster boxes (``grid_sah.grid_sah_hierarchy``), which reads the
   cluster count on the device: nothing in the build waits for a read-back, so it can be recorded as a
   CUDA graph (``captured``). Built directly, it runs as one launch of one 1024-thread block; recorded, by
   the level loop over every SM, whose rounds a replay runs without the host (H200, session 10, replayed:
   dragon 1.49 against 2.52 ms, 12.7M triangles 4.58 against 7.45; direct, the one block 3.55 against 6.34).
5. Graft: the top tree, boxed on its own, moves into the node slots of the splits between clusters (which
   the climb never uses), its leaves pointing at the cluster roots, and the root into node 0
   (``graft_into_boundaries``, ``climb.move_root_to_node_zero``).
"""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from .grid_sah import grid_sah_hierarchy
from .layout import NO_PARENT, Bvh2, buffer_bytes, check_build_inputs, leaf_first
from .lbvh import SORT_PEAK_BYTES_PER_PRIM, build_lbvh, sorted_morton_codes
from .climb import climb_radix_tree, move_root_to_node_zero
from .refit import refit_bottom_up, tree_depth
from .scratch import scratch_for

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

MORTON_BITS = 30
# The paper's 15 bits a cluster shares, at most (the one block's limit: 2^15 references). At 11 the dragon
# built in 2.26 against 3.92 ms wall on the H200 (session 9, host-bound there) for +2.8% SAH (H100, session 8).
CLUSTER_BITS = 15
BIG = 1.0e30


@dataclass
class BuildReport:
    """Memory figures as the paper reports them (bytes), and the shape of the result."""

    peak_temporary_bytes: int
    tree_bytes: int
    clusters: int
    levels: int


@wp.kernel
def mark_cluster_heads(keys: wp.array(dtype=int), shift: int, heads: wp.array(dtype=int)):
    i = wp.tid()
    head = 1
    if i > 0:
        if (keys[i] >> shift) == (keys[i - 1] >> shift):
            head = 0
    heads[i] = head


@wp.kernel
def record_clusters(heads: wp.array(dtype=int), cluster_of: wp.array(dtype=int), n: int,
                    cluster_first: wp.array(dtype=int), cluster_last: wp.array(dtype=int),
                    cluster_lo: wp.array(dtype=wp.vec3), cluster_hi: wp.array(dtype=wp.vec3)):
    """Each cluster's range of sorted primitives, and its box emptied for ``accumulate_cluster_boxes``."""
    i = wp.tid()
    c = cluster_of[i] - 1  # inclusive scan of heads: 1-based cluster ids
    if heads[i] == 1:
        cluster_first[c] = i
        cluster_lo[c] = wp.vec3(BIG)
        cluster_hi[c] = wp.vec3(-BIG)
    if i == n - 1 or heads[i + 1] == 1:
        cluster_last[c] = i


@wp.kernel
def graft_into_boundaries(top_children: wp.array2d(dtype=int), top_order: wp.array(dtype=int),
                          top_bounds: wp.array(dtype=wp.vec4), roots: wp.array(dtype=int),
                          cluster_count: wp.array(dtype=int), cluster_last: wp.array(dtype=int),
                          children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int),
                          bounds: wp.array(dtype=wp.vec4)):
    """Top-tree node t moves into internal node slot cluster_last[t] (the split after cluster t, which the
    climb never used), with its boxes; its leaves point at the cluster roots."""
    t = wp.tid()
    if t >= cluster_count[0] - 1:
        return
    node = cluster_last[t]
    for row in range(3):
        bounds[3 * node + row] = top_bounds[3 * t + row]
    for side in range(2):
        code = top_children[t, side]
        child = int(0)
        if code >= 0:
            child = cluster_last[code]
        else:
            child = roots[top_order[leaf_first(code)]]  # a top leaf holds one cluster
        children[node, side] = child
        if child >= 0:
            node_parent[child] = node * 2 + side


def build_hlbvh2(prim_lo: wp.array, prim_hi: wp.array, report: list | None = None,
                 cluster_bits: int = CLUSTER_BITS) -> Bvh2:
    """A Bvh2 over primitive boxes (vec3 [P]); appends a BuildReport to ``report`` when given one.
    ``cluster_bits``: the Morton bits a cluster shares (the paper's 15, at most 15); fewer bits, fewer
    clusters: less SAH work on top, more of the tree by Morton splits."""
    device = prim_lo.device
    n = int(prim_lo.shape[0])
    check_build_inputs("build_hlbvh2", n)
    if not 1 <= cluster_bits <= CLUSTER_BITS:
        raise ValueError(f"build_hlbvh2: cluster_bits={cluster_bits}; 1 to {CLUSTER_BITS}")
    if n == 1:
        return build_lbvh(prim_lo, prim_hi)
    shift = MORTON_BITS - cluster_bits

    # 1. Morton codes, sorted with primitive ids.
    keys, order = sorted_morton_codes(prim_lo, prim_hi)

    # 2. Clusters of equal top bits: at most 2^cluster_bits, so their arrays are sized without reading the
    # count back (it stays on the device: ``cluster_count``), and the host queues the whole build unblocked.
    cluster_capacity = min(n, 1 << cluster_bits)
    heads = wp.empty(n, dtype=int, device=device)
    cluster_of = wp.empty(n, dtype=int, device=device)
    wp.launch(mark_cluster_heads, dim=n, inputs=[keys, shift, heads], device=device)
    wp.utils.array_scan(heads, cluster_of, inclusive=True)
    cluster_count = wp.clone(cluster_of[n - 1:n])
    # The cluster-sized temporaries are kept from build to build (bvh/scratch.py): the capacity is the same
    # for every mesh of 2^cluster_bits primitives or more, and no result refers to them.
    scratch = scratch_for(device, "hlbvh2 clusters", (cluster_capacity,))
    cluster_first = scratch.empty("first", cluster_capacity, int)
    cluster_last = scratch.empty("last", cluster_capacity, int)
    cluster_lo = scratch.empty("lo", cluster_capacity, wp.vec3)
    cluster_hi = scratch.empty("hi", cluster_capacity, wp.vec3)
    wp.launch(record_clusters, dim=n, inputs=[heads, cluster_of, n, cluster_first, cluster_last, cluster_lo,
                                              cluster_hi], device=device)
    clusters_phase = buffer_bytes(keys, order, heads, cluster_of, cluster_first, cluster_last, cluster_lo, cluster_hi)
    del heads

    # 3-5. Bottom levels, top levels over the clusters, graft (shared with the topology clusters).
    weights = scratch.empty("weights", cluster_capacity, int)
    wp.launch(cluster_sizes, dim=cluster_capacity, inputs=[cluster_count, cluster_first, cluster_last, weights],
              device=device)
    roots = scratch.empty("roots", cluster_capacity, int)
    tree, phases = tree_over_clusters(keys, cluster_of, order, prim_lo, prim_hi, cluster_first, cluster_last,
                                      cluster_count, cluster_capacity, cluster_lo, cluster_hi, roots, weights,
                                      scratch)
    del keys, cluster_of
    if report is not None:
        # Peak over the build's phases of everything alive besides the inputs: the sort; clustering; the
        # bottom levels; the top levels. (The radix sort's own temporary storage inside Warp is not counted.)
        report.append(BuildReport(max(SORT_PEAK_BYTES_PER_PRIM * n, clusters_phase, *phases), tree.nbytes,
                                  int(cluster_count.numpy()[0]), tree_depth(tree)))
    return tree


def tree_over_clusters(keys: wp.array, cluster_of: wp.array, order: wp.array, prim_lo: wp.array,
                       prim_hi: wp.array, cluster_first: wp.array, cluster_last: wp.array, cluster_count: wp.array,
                       cluster_capacity: int, cluster_lo: wp.array, cluster_hi: wp.array, roots: wp.array,
                       weights: wp.array, scratch=None) -> tuple[Bvh2, tuple[int, int]]:
    """Steps 3-5 over any clustering of sorted primitives (HLBVH2's Morton prefixes, or the topology clusters
    of ``clusters``): the radix trees inside the clusters with their boxes in one climb (which also writes
    ``cluster_lo``/``cluster_hi`` and the cluster ``roots``), grid SAH over the cluster boxes weighted by
    ``weights``, the top tree grafted into the splits between clusters and the root moved to node 0.
    Returns the tree and the bytes held in the bottom and top phases (HLBVH2's memory report)."""
    device = prim_lo.device
    n = int(prim_lo.shape[0])
    new = (lambda name, shape, dtype: wp.empty(shape, dtype=dtype, device=device)) if scratch is None \
        else (lambda name, shape, dtype: scratch.empty(name, shape, dtype))
    # 3. Bottom levels with their boxes, up to the cluster roots, in the n - 1 node slots of the radix tree
    # numbered by split (no room beyond them is needed).
    children = wp.empty((n - 1, 2), dtype=int, device=device)
    node_parent = wp.full(n - 1, NO_PARENT, dtype=int, device=device)
    bounds = wp.empty((3 * (n - 1), 4), dtype=float, device=device)
    rows = bounds.view(wp.vec4)
    other_end = wp.full(n - 1, -1, dtype=int, device=device)
    wp.launch(climb_radix_tree, dim=n, device=device,
              inputs=[keys, n, cluster_of, order, prim_lo, prim_hi, other_end, children, node_parent,
                      bounds.flatten(), roots, cluster_lo, cluster_hi])
    held = buffer_bytes(order, cluster_first, cluster_last, cluster_lo, cluster_hi, children, node_parent, bounds,
                        roots, cluster_count)
    bottom_phase = held + buffer_bytes(keys, cluster_of, other_end)
    del other_end

    # 4. Top levels: grid SAH over the cluster boxes, weighted by size, the count read on the device.
    top_root_box = new("top root box", 2, wp.vec3)
    top_phase = held
    if cluster_capacity >= 2:
        top = grid_sah_hierarchy(cluster_lo, cluster_hi, weights=weights, count=cluster_count)
        top_tree = Bvh2(new("top bounds", (3 * top.node_count, 4), float), top.children, top.prim_order,
                        top.node_parent, top_root_box, "top levels over clusters", cluster_capacity)
        refit_bottom_up(top_tree, cluster_lo, cluster_hi)
        top_phase += weights.capacity + top.nbytes + top.temporary_bytes + top_tree.nbytes + top.node_count * 4

        # 5. Graft the top tree into the splits between clusters.
        wp.launch(graft_into_boundaries, dim=top.node_count, device=device,
                  inputs=[top.children, top.prim_order, top_tree.bounds.view(wp.vec4), roots, cluster_count,
                          cluster_last, children, node_parent, rows])
    root_box = wp.empty(2, dtype=wp.vec3, device=device)
    wp.launch(move_root_to_node_zero, dim=1, device=device,
              inputs=[roots, cluster_count, cluster_last, cluster_lo, cluster_hi, top_root_box, children,
                      node_parent, rows, root_box])
    return Bvh2(bounds, children, order, node_parent, root_box, "hlbvh2", n), (bottom_phase, top_phase)


@wp.kernel
def cluster_sizes(cluster_count: wp.array(dtype=int), cluster_first: wp.array(dtype=int),
                  cluster_last: wp.array(dtype=int), out: wp.array(dtype=int)):
    c = wp.tid()
    if c < cluster_count[0]:
        out[c] = cluster_last[c] - cluster_first[c] + 1
