"""HLBVH2: Garanzha, Pantaleoni and McAllister, "Simpler and Faster HLBVH with Work Queues" (HPG 2011),
as Warp kernels for CPU and CUDA, emitting the shared ``Bvh2`` layout.

Steps (each a named launch, see ``build_hlbvh2``):
1. Morton codes of primitive centroids and one radix sort (shared with ``lbvh``).
2. Clusters: runs of primitives whose codes share the top ``CLUSTER_BITS`` bits (the paper's 15-bit
   clusters, a few thousand per scene), found by a head flag and a prefix sum. Each cluster's range is one
   node of the radix tree (a shared prefix is a subtree): its root. At most 2^15 of them, so every cluster
   array is sized without reading the count back.
3. Bottom levels: the hierarchy that splits every sorted range at its highest differing Morton bit (the
   radix tree). The paper builds it top down from a work queue, one level per round (``radix_queue``,
   builder "hlbvh2_queue"). By default, with one-primitive leaves, one climb from the leaves builds the
   same nodes with their boxes up to the cluster roots and yields the cluster boxes, with no rounds
   (``climb.climb_radix_tree``); with bigger leaves, Karras' emit builds it all at once, leaving the nodes
   that span clusters unlinked (``lbvh.emit_hierarchy``), and the cluster boxes come from atomics.
4. Top levels over clusters, by binned SAH as in the paper, each cluster weighted by its primitive count:
   the grid-binned SAH builder over the cluster boxes as one launch of one 1024-thread block
   (``grid_one_block.build_in_one_block``) down to nodes of a few clusters, which a second launch finishes one
   thread each; both read the cluster count on the device: nothing in a build with one-primitive leaves
   waits for a read-back.
5. Graft: the top tree's leaves point at the cluster roots. One-primitive leaves: the top tree, boxed on its
   own, moves into the node slots of the splits between clusters (which the climb never uses) and the root
   into node 0 (``graft_into_boundaries``, ``climb.move_root_to_node_zero``). Bigger leaves: the top tree
   goes after the radix nodes, the unreachable nodes are dropped (``compact``) and the boxes propagated last
   (``refit.propagate_bounds``).
"""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from ..intrinsics import aggregated_grow_box
from .compact import compact_nodes
from . import grid_sah
from .grid_sah import grid_sah_hierarchy
from .layout import NO_PARENT, Bvh2, buffer_bytes, check_build_inputs, encode_leaf, leaf_first
from .lbvh import SORT_PEAK_BYTES_PER_PRIM, build_lbvh, emit_hierarchy, karras_node, sorted_morton_codes
from .climb import climb_radix_tree, move_root_to_node_zero
from .radix_queue import build_bottom_levels_by_queue
from .refit import refit_bottom_up, tree_depth
from .scratch import scratch_for

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile

MORTON_BITS = 30
CLUSTER_BITS = 15
# The cluster bits a build takes when its caller names none, read at the call (so benchmarks can time whole
# builds, captured ones too, at other widths): the paper's 15. At 11 the dragon built in 2.26 against 3.92
# ms wall on the H200 (session 9, host-bound there) for +2.8% SAH (H100, session 8).
DEFAULT_CLUSTER_BITS = CLUSTER_BITS
# How the top levels over the clusters are built when the caller names none (read at the call, as the
# cluster bits): "one_block" (one SM, one launch) or "level_loop" (every SM, a round of launches per level,
# which a captured build replays without the host). Direct builds with the level loop record a graph each.
DEFAULT_TOP_LEVELS = "one_block"
# ... and in a captured build (bvh/captured.py), which replays the level loop's rounds without the host:
# there the level loop is the faster (H200, session 10, replayed: dragon 1.49 against 2.52 ms, 12.7M
# triangles 4.58 against 7.45; a frame rebuilt every time 8.54 against 11.30 ms), while direct builds keep
# the one block (dragon 3.55 against 6.34 ms direct: the loop's rounds cost the host). Read at the capture.
CAPTURED_TOP_LEVELS = "level_loop"
CLUSTER_SHIFT = MORTON_BITS - CLUSTER_BITS
CLUSTER_BOX_CHUNK = 16  # sorted primitives per thread when boxing the clusters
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
def accumulate_cluster_boxes(cluster_of: wp.array(dtype=int), order: wp.array(dtype=int),
                             prim_lo: wp.array(dtype=wp.vec3), prim_hi: wp.array(dtype=wp.vec3),
                             cluster_lo: wp.array(dtype=wp.vec3), cluster_hi: wp.array(dtype=wp.vec3)):
    """Each thread folds CLUSTER_BOX_CHUNK consecutive sorted primitives and merges one box per cluster it
    saw (warp-aggregated): with one atomic per primitive, a cluster's hundreds of primitives serialised on
    its box."""
    n = order.shape[0]
    start = wp.tid() * CLUSTER_BOX_CHUNK
    end = wp.min(start + CLUSTER_BOX_CHUNK, n)
    c = cluster_of[start] - 1
    lo = wp.vec3(BIG)
    hi = wp.vec3(-BIG)
    for i in range(start, end):
        ci = cluster_of[i] - 1
        if ci != c:
            aggregated_grow_box(cluster_lo, cluster_hi, c, lo, hi)
            c = ci
            lo = wp.vec3(BIG)
            hi = wp.vec3(-BIG)
        p = order[i]
        lo = wp.min(lo, prim_lo[p])
        hi = wp.max(hi, prim_hi[p])
    aggregated_grow_box(cluster_lo, cluster_hi, c, lo, hi)


@wp.kernel
def find_cluster_roots(keys: wp.array(dtype=int), n: int, max_leaf_size: int, cluster_count: wp.array(dtype=int),
                       cluster_first: wp.array(dtype=int), cluster_last: wp.array(dtype=int),
                       roots: wp.array(dtype=int)):
    """The radix-tree node (or leaf code) whose range is exactly cluster c: one of the nodes at its ends."""
    c = wp.tid()
    if c >= cluster_count[0]:
        return
    a = cluster_first[c]
    b = cluster_last[c]
    size = b - a + 1
    if size <= max_leaf_size:
        roots[c] = encode_leaf(a, size)
        return
    first, last, gamma = karras_node(keys, n, a)
    if first == a and last == b:
        roots[c] = a
    else:
        roots[c] = b


@wp.func
def grafted_index(t: int, base: int) -> int:
    """Where top-tree node t lands: its root on node 0 (the radix tree's root, unreachable now), the others
    after the radix tree's nodes."""
    if t == 0:
        return 0
    return base + t - 1


@wp.kernel
def graft_top_levels(top_children: wp.array2d(dtype=int), top_order: wp.array(dtype=int), roots: wp.array(dtype=int),
                     cluster_count: wp.array(dtype=int), base: int, children: wp.array2d(dtype=int),
                     node_parent: wp.array(dtype=int)):
    """Top-tree node t (of cluster_count - 1) into the tree; the node slots the top tree did not need get
    empty children (unreachable: their parent links stay -1)."""
    t = wp.tid()
    node = grafted_index(t, base)
    if t == 0:
        node_parent[0] = NO_PARENT
    if t >= cluster_count[0] - 1:
        if t > 0:
            children[node, 0] = -1
            children[node, 1] = -1
        return
    for side in range(2):
        code = top_children[t, side]
        child = int(0)
        if code >= 0:
            child = grafted_index(code, base)
        else:
            child = roots[top_order[leaf_first(code)]]  # a top leaf holds one cluster
        children[node, side] = child
        if child >= 0:
            node_parent[child] = node * 2 + side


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


def build_hlbvh2(prim_lo: wp.array, prim_hi: wp.array, max_leaf_size: int = 1,
                 report: list | None = None, small_task_refs: int | None = None,
                 bottom: str = "climb", top_levels: str | None = None, cluster_bits: int | None = None) -> Bvh2:
    """A Bvh2 over primitive boxes (vec3 [P]); appends a BuildReport to ``report`` when given one.
    ``small_task_refs``: the top levels' hand-over to one thread per node (None:
    ``grid_sah.CLUSTER_SMALL_TASK_REFS``, read at the call). ``bottom``: how the
    levels below the clusters are built with one-primitive leaves, "climb" or the paper's "queue" (same tree;
    see ``_one_primitive_leaves``). ``top_levels``: the grid SAH over the clusters as "one_block" (one launch of
    one thread block, then its small nodes over the GPU, nothing read back: 2.6 of the dragon's 3.0 kernel ms
    on an H100, session 7) or by the "level_loop" over the whole GPU (nothing read back either way; None:
    ``DEFAULT_TOP_LEVELS``); same tree. ``cluster_bits``: the Morton bits a cluster shares (the paper's 15, at most 15: the one
    block's limit; None: ``DEFAULT_CLUSTER_BITS``); fewer bits, fewer clusters: less SAH work on top, more of
    the tree by Morton splits."""
    device = prim_lo.device
    n = int(prim_lo.shape[0])
    check_build_inputs("build_hlbvh2", n, max_leaf_size)
    if cluster_bits is None:
        cluster_bits = DEFAULT_CLUSTER_BITS
    if top_levels is None:
        top_levels = DEFAULT_TOP_LEVELS
    if small_task_refs is None:
        small_task_refs = grid_sah.CLUSTER_SMALL_TASK_REFS
    if bottom not in ("climb", "queue") or (bottom == "queue" and max_leaf_size != 1):
        raise ValueError(f"build_hlbvh2: bottom='{bottom}' with max_leaf_size={max_leaf_size}; "
                         "'climb' or, with one-primitive leaves, 'queue'")
    if top_levels not in ("one_block", "level_loop"):
        raise ValueError(f"build_hlbvh2: top_levels='{top_levels}'; 'one_block' or 'level_loop'")
    if not 1 <= cluster_bits <= CLUSTER_BITS:
        raise ValueError(f"build_hlbvh2: cluster_bits={cluster_bits}; 1 to {CLUSTER_BITS}")
    if n <= max_leaf_size or n == 1:
        return build_lbvh(prim_lo, prim_hi, max_leaf_size)
    shift = MORTON_BITS - cluster_bits

    # 1. Morton codes, sorted with primitive ids.
    keys, order = sorted_morton_codes(prim_lo, prim_hi)

    # 2. Clusters of equal top bits: at most 2^CLUSTER_BITS, so their arrays are sized without reading the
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

    if max_leaf_size == 1:
        sorted_inputs = [keys, cluster_of]  # freed by the callee as soon as the bottom levels are built
        del heads, keys, cluster_of
        tree, peak = _one_primitive_leaves(prim_lo, prim_hi, sorted_inputs, order, cluster_capacity, cluster_count,
                                           cluster_first, cluster_last, cluster_lo, cluster_hi, small_task_refs,
                                           bottom, top_levels)
        if report is not None:
            report.append(BuildReport(max(SORT_PEAK_BYTES_PER_PRIM * n, clusters_phase, peak), tree.nbytes,
                                      int(cluster_count.numpy()[0]), tree_depth(tree)))
        return tree
    # Multi-primitive leaves: Karras' radix tree emitted all at once, compacted later; the compaction reads
    # back anyway, so the cluster count is read here and the top levels are sized for it exactly.
    wp.launch(accumulate_cluster_boxes, dim=(n + CLUSTER_BOX_CHUNK - 1) // CLUSTER_BOX_CHUNK,
              inputs=[cluster_of, order, prim_lo, prim_hi, cluster_lo, cluster_hi], device=device)
    del heads, cluster_of
    clusters = int(cluster_count.numpy()[0])

    # 3. Bottom levels: the whole radix tree, one thread per node; room after it for the top levels.
    radix_nodes = n - 1
    capacity = radix_nodes + max(clusters - 2, 0)
    children = wp.empty((capacity, 2), dtype=int, device=device)
    node_parent = wp.full(capacity, NO_PARENT, dtype=int, device=device)
    wp.launch(emit_hierarchy, dim=radix_nodes, inputs=[keys, n, max_leaf_size, shift, children, node_parent],
              device=device)

    # 4-5. SAH over the clusters, weighted by their sizes, grafted onto the cluster roots (one cluster: the
    # radix tree's root is its root, and nothing is grafted).
    top_phase = 0
    if clusters > 1:
        roots = wp.empty(clusters, dtype=int, device=device)
        wp.launch(find_cluster_roots, dim=clusters, device=device,
                  inputs=[keys, n, max_leaf_size, cluster_count, cluster_first, cluster_last, roots])
        weights = wp.empty(clusters, dtype=int, device=device)
        wp.launch(cluster_sizes, dim=clusters, inputs=[cluster_count, cluster_first, cluster_last, weights],
                  device=device)
        top = grid_sah_hierarchy(cluster_lo[:clusters], cluster_hi[:clusters], weights=weights,
                                 small_task_refs=small_task_refs, one_block=top_levels == "one_block")
        wp.launch(graft_top_levels, dim=clusters - 1, device=device,
                  inputs=[top.children, top.prim_order, roots, cluster_count, radix_nodes, children, node_parent])
        top_phase = buffer_bytes(roots, weights, cluster_count) + top.nbytes + top.temporary_bytes
        del top, roots, weights
    levels_phase = buffer_bytes(keys, order, cluster_first, cluster_last, cluster_lo, cluster_hi, children,
                          node_parent) + top_phase
    del keys
    prim_order = order  # the sorted primitive ids are the leaf order
    compact_phase = 0
    if max_leaf_size > 1:  # most radix-tree nodes lie inside leaves now: keep only the reachable ones
        compact_report = []
        parts = [children, node_parent]
        del children, node_parent
        children, node_parent = compact_nodes(parts, compact_report)
        compact_phase = compact_report[0] + buffer_bytes(prim_order, cluster_first, cluster_last, cluster_lo,
                                                         cluster_hi)
    node_count = int(children.shape[0])
    bounds = wp.empty((3 * node_count, 4), dtype=float, device=device)
    name = "hlbvh2" if max_leaf_size == 1 else f"hlbvh2_{max_leaf_size}"
    tree = Bvh2(bounds, children, prim_order, node_parent, wp.empty(2, dtype=wp.vec3, device=device),
                name, n)
    refit_bottom_up(tree, prim_lo, prim_hi)
    if report is not None:
        # Peak over the build's phases of everything alive besides the inputs: the sort; clustering; the
        # levels; compaction; the finished tree while its boxes are propagated (one arrival counter per node).
        # (The radix sort's own temporary storage inside Warp is not counted.)
        boxes_phase = tree.nbytes + 4 * node_count + buffer_bytes(cluster_first, cluster_last, cluster_lo, cluster_hi)
        sort_phase = SORT_PEAK_BYTES_PER_PRIM * n
        report.append(BuildReport(max(sort_phase, clusters_phase, levels_phase, compact_phase, boxes_phase),
                                  tree.nbytes, int(cluster_count.numpy()[0]), tree_depth(tree)))
    return tree


def _one_primitive_leaves(prim_lo: wp.array, prim_hi: wp.array, sorted_inputs: list, order: wp.array,
                          cluster_capacity: int, cluster_count: wp.array, cluster_first: wp.array,
                          cluster_last: wp.array, cluster_lo: wp.array, cluster_hi: wp.array, small_task_refs: int,
                          bottom: str, top_levels: str) -> tuple[Bvh2, int]:
    """HLBVH2 with one-primitive leaves in the n - 1 node slots of the radix tree numbered by split (no room
    beyond them is needed): the bottom levels up to the cluster roots, then the top levels over the clusters
    (``top_levels``, see ``build_hlbvh2``), grafted into the splits between clusters, the root moved to node 0.
    ``bottom``:
    - "climb": the bottom levels with their boxes and the cluster boxes in one pass (``climb_radix_tree``);
      no read-back;
    - "queue": the paper's level-by-level work queue (``radix_queue``), cluster boxes by atomics, every box by
      a refit at the end.
    ``sorted_inputs`` = [sorted codes, 1-based cluster ids] is emptied once they are no longer needed. Returns
    the tree and the bytes held at the peak of these steps (inputs and the sort's outputs included)."""
    keys, cluster_of = sorted_inputs
    sorted_inputs.clear()
    device = prim_lo.device
    n = int(prim_lo.shape[0])
    children = wp.empty((n - 1, 2), dtype=int, device=device)
    node_parent = wp.full(n - 1, NO_PARENT, dtype=int, device=device)
    bounds = wp.empty((3 * (n - 1), 4), dtype=float, device=device)
    rows = bounds.view(wp.vec4)
    scratch = scratch_for(device, "hlbvh2 clusters", (cluster_capacity,))  # the caller's set (build_hlbvh2)
    roots = scratch.empty("roots", cluster_capacity, int)
    held = buffer_bytes(keys, order, cluster_of, cluster_first, cluster_last, cluster_lo, cluster_hi, children,
                        node_parent, bounds, roots, cluster_count)
    if bottom == "climb":
        other_end = wp.full(n - 1, -1, dtype=int, device=device)
        wp.launch(climb_radix_tree, dim=n, device=device,
                  inputs=[keys, n, cluster_of, order, prim_lo, prim_hi, other_end, children, node_parent,
                          bounds.flatten(), roots, cluster_lo, cluster_hi])
        bottom_phase = held + other_end.capacity
        del other_end
    else:
        wp.launch(accumulate_cluster_boxes, dim=(n + CLUSTER_BOX_CHUNK - 1) // CLUSTER_BOX_CHUNK,
                  inputs=[cluster_of, order, prim_lo, prim_hi, cluster_lo, cluster_hi], device=device)
        bottom_phase = held + build_bottom_levels_by_queue(keys, cluster_count, cluster_first, cluster_last, children,
                                                           node_parent, roots)
    held -= buffer_bytes(keys, cluster_of)
    del keys, cluster_of
    weights = scratch.empty("weights", cluster_capacity, int)
    wp.launch(cluster_sizes, dim=cluster_capacity, inputs=[cluster_count, cluster_first, cluster_last, weights],
              device=device)
    # Either way the cluster count stays on the device (one cluster: no top-level node split), so the whole
    # build can be recorded in a CUDA graph (bvh/captured.py): the level loop then replays as a conditional
    # node, its launches over the whole GPU without the host.
    top = grid_sah_hierarchy(cluster_lo, cluster_hi, weights=weights, small_task_refs=small_task_refs,
                             one_block=top_levels == "one_block", count=cluster_count)
    top_tree = Bvh2(scratch.empty("top bounds", (3 * top.node_count, 4), float), top.children,
                    top.prim_order, top.node_parent, scratch.empty("top root box", 2, wp.vec3), "hlbvh2 top levels",
                    cluster_capacity)
    refit_bottom_up(top_tree, cluster_lo, cluster_hi)
    wp.launch(graft_into_boundaries, dim=top.node_count, device=device,
              inputs=[top.children, top.prim_order, top_tree.bounds.view(wp.vec4), roots, cluster_count, cluster_last,
                      children, node_parent, rows])
    root_box = wp.empty(2, dtype=wp.vec3, device=device)
    wp.launch(move_root_to_node_zero, dim=1, device=device,
              inputs=[roots, cluster_count, cluster_last, cluster_lo, cluster_hi, top_tree.root_box, children,
                      node_parent, rows, root_box])
    top_phase = held + weights.capacity + top.nbytes + top.temporary_bytes + top_tree.nbytes + top.node_count * 4
    name = "hlbvh2" if bottom == "climb" else "hlbvh2_queue"
    tree = Bvh2(bounds, children, order, node_parent, root_box, name, n)
    boxes_phase = 0
    if bottom != "climb":  # the queue built no boxes below the cluster roots
        del top, top_tree, weights
        refit_bottom_up(tree, prim_lo, prim_hi)
        boxes_phase = held + 4 * tree.node_count
    return tree, max(bottom_phase, top_phase, boxes_phase)


@wp.kernel
def cluster_sizes(cluster_count: wp.array(dtype=int), cluster_first: wp.array(dtype=int),
                  cluster_last: wp.array(dtype=int), out: wp.array(dtype=int)):
    c = wp.tid()
    if c < cluster_count[0]:
        out[c] = cluster_last[c] - cluster_first[c] + 1
