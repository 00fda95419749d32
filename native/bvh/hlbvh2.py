"""HLBVH2: Garanzha, Pantaleoni and McAllister, "Simpler and Faster HLBVH with Work Queues" (HPG 2011),
as Warp kernels for CPU and CUDA, emitting the shared ``Bvh2`` layout.

Steps (each a named launch, see ``build_hlbvh2``):
1. Morton codes of primitive centroids and one radix sort (shared with ``lbvh``).
2. Clusters: runs of primitives whose codes share the top ``CLUSTER_BITS`` bits (the paper's 15-bit
   clusters, a few thousand per scene), found by a head flag and a prefix sum; their boxes by atomics.
3. Top levels over clusters, by binned SAH as in the paper: a task bins its clusters' centroids
   (``CLUSTER_BINS`` per axis, weighted by primitive count), picks the cheapest plane and partitions its
   clusters in place (one thread per task: there are a few thousand clusters).
4. Bottom levels inside each cluster: a task splits its sorted range at the highest differing Morton bit,
   found by binary search (a median split when all codes are equal).
Steps 3 and 4 share one work queue: every launch takes the queue of one level, and appends the children
that need splitting to the next queue through an atomic counter; node ids come from another atomic
counter. Boxes are propagated bottom-up last (``refit.propagate_bounds``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from ..intrinsics import count_leading_zeros
from .layout import NO_PARENT, Bvh2, check_build_inputs, encode_leaf, half_area
from .lbvh import build_lbvh, sorted_morton_codes
from .refit import refit_bottom_up

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile

MORTON_BITS = 30
CLUSTER_BITS = 15
CLUSTER_SHIFT = MORTON_BITS - CLUSTER_BITS
TASK_TOP = 0  # a run of clusters, split by SAH
TASK_BOTTOM = 1  # a range of sorted primitives, split at the highest differing Morton bit
CLUSTER_BINS = 16
CLUSTER_BIN_SLOTS = 3 * CLUSTER_BINS  # one set of bins per axis
MAX_PRIMS = 1 << 30
MAX_LEVELS = 1024  # a tree of 2^30 primitives split at Morton bits and by SAH stays far below
LEVEL_LAUNCH_THREADS = 1 << 18  # fixed size of each level's launch (grid-stride beyond it)
LEVELS_PER_CHECK = 6
BIG = 1.0e30


@dataclass
class BuildReport:
    """Memory figures as the paper reports them (bytes), and the shape of the result."""

    peak_temporary_bytes: int
    tree_bytes: int
    clusters: int
    levels: int


@wp.kernel
def mark_cluster_heads(keys: wp.array(dtype=int), heads: wp.array(dtype=int)):
    i = wp.tid()
    head = 1
    if i > 0:
        if (keys[i] >> CLUSTER_SHIFT) == (keys[i - 1] >> CLUSTER_SHIFT):
            head = 0
    heads[i] = head


@wp.kernel
def record_clusters(heads: wp.array(dtype=int), cluster_of: wp.array(dtype=int), n: int,
                    cluster_first: wp.array(dtype=int), cluster_last: wp.array(dtype=int)):
    i = wp.tid()
    c = cluster_of[i] - 1  # inclusive scan of heads: 1-based cluster ids
    if heads[i] == 1:
        cluster_first[c] = i
    if i == n - 1 or heads[i + 1] == 1:
        cluster_last[c] = i


@wp.kernel
def accumulate_cluster_boxes(cluster_of: wp.array(dtype=int), order: wp.array(dtype=int),
                             prim_lo: wp.array(dtype=wp.vec3), prim_hi: wp.array(dtype=wp.vec3),
                             cluster_lo: wp.array(dtype=wp.vec3), cluster_hi: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    c = cluster_of[i] - 1
    p = order[i]
    wp.atomic_min(cluster_lo, c, prim_lo[p])
    wp.atomic_max(cluster_hi, c, prim_hi[p])


@wp.func
def highest_bit_split(keys: wp.array(dtype=int), first: int, last: int) -> int:
    """Last index of the left half: where the highest differing bit of the range flips (Karras' findSplit)."""
    a = keys[first]
    b = keys[last]
    if a == b:
        return (first + last) >> 1
    prefix = count_leading_zeros(a ^ b)
    split = int(first)
    step = int(last - first)
    while step > 1:
        step = (step + 1) >> 1
        probe = split + step
        if probe < last:
            if count_leading_zeros(a ^ keys[probe]) > prefix:
                split = probe
    return split


@wp.func
def binned_cluster_split(first: int, last: int, perm: wp.array(dtype=int), cluster_lo: wp.array(dtype=wp.vec3),
                         cluster_hi: wp.array(dtype=wp.vec3), cluster_first: wp.array(dtype=int),
                         cluster_last: wp.array(dtype=int)) -> int:
    """Binned SAH over the task's clusters (``perm[first..last]``): centroids in CLUSTER_BINS bins per axis,
    each weighted by its primitive count; the clusters are partitioned in place and the last position of the
    left part is returned (the middle when every centroid falls in one bin)."""
    c_lo = wp.vec3(BIG)
    c_hi = wp.vec3(-BIG)
    for k in range(first, last + 1):
        c = perm[k]
        centre = 0.5 * (cluster_lo[c] + cluster_hi[c])
        c_lo = wp.min(c_lo, centre)
        c_hi = wp.max(c_hi, centre)
    counts = wp.zeros(shape=CLUSTER_BIN_SLOTS, dtype=int)
    lows = wp.zeros(shape=CLUSTER_BIN_SLOTS, dtype=wp.vec3)
    highs = wp.zeros(shape=CLUSTER_BIN_SLOTS, dtype=wp.vec3)
    for b in range(CLUSTER_BIN_SLOTS):
        lows[b] = wp.vec3(BIG)
        highs[b] = wp.vec3(-BIG)
    for k in range(first, last + 1):
        c = perm[k]
        centre = 0.5 * (cluster_lo[c] + cluster_hi[c])
        weight = cluster_last[c] - cluster_first[c] + 1
        for axis in range(3):
            b = cluster_bin(centre, c_lo, c_hi, axis)
            slot = axis * CLUSTER_BINS + b
            counts[slot] = counts[slot] + weight
            lows[slot] = wp.min(lows[slot], cluster_lo[c])
            highs[slot] = wp.max(highs[slot], cluster_hi[c])
    best = float(BIG)
    best_axis = int(-1)
    best_bin = int(0)
    for axis in range(3):
        for split_bin in range(CLUSTER_BINS - 1):
            l_lo = wp.vec3(BIG)
            l_hi = wp.vec3(-BIG)
            r_lo = wp.vec3(BIG)
            r_hi = wp.vec3(-BIG)
            n_left = int(0)
            n_right = int(0)
            for b in range(CLUSTER_BINS):
                slot = axis * CLUSTER_BINS + b
                if b <= split_bin:
                    n_left += counts[slot]
                    l_lo = wp.min(l_lo, lows[slot])
                    l_hi = wp.max(l_hi, highs[slot])
                else:
                    n_right += counts[slot]
                    r_lo = wp.min(r_lo, lows[slot])
                    r_hi = wp.max(r_hi, highs[slot])
            if n_left > 0 and n_right > 0:
                cost = half_area(l_lo, l_hi) * float(n_left) + half_area(r_lo, r_hi) * float(n_right)
                if cost < best:
                    best = cost
                    best_axis = axis
                    best_bin = split_bin
    if best_axis < 0:
        return (first + last) >> 1
    i = int(first)
    j = int(last)
    while i <= j:  # in-place partition: left bins to the front
        c = perm[i]
        if cluster_bin(0.5 * (cluster_lo[c] + cluster_hi[c]), c_lo, c_hi, best_axis) <= best_bin:
            i += 1
        else:
            perm[i] = perm[j]
            perm[j] = c
            j -= 1
    return wp.clamp(i - 1, first, last - 1)


@wp.func
def cluster_bin(centre: wp.vec3, lo: wp.vec3, hi: wp.vec3, axis: int) -> int:
    extent = hi[axis] - lo[axis]
    if extent <= 0.0:
        return 0
    return wp.clamp(int((centre[axis] - lo[axis]) / extent * float(CLUSTER_BINS)), 0, CLUSTER_BINS - 1)


@wp.func
def emit_child(node: int, side: int, kind: int, first: int, last: int, prim_first: int, prim_last: int,
               max_leaf_size: int, children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int),
               leaf_parent: wp.array(dtype=int), node_counter: wp.array(dtype=int),
               out_node: wp.array(dtype=int), out_first: wp.array(dtype=int), out_last: wp.array(dtype=int),
               out_kind: wp.array(dtype=int), level_counts: wp.array(dtype=int), out_level: int):
    """A child covering clusters [first, last] (kind top) or primitives [first, last] (kind bottom)."""
    size = prim_last - prim_first + 1
    if size <= max_leaf_size:
        children[node, side] = encode_leaf(prim_first, size)
        leaf_parent[prim_first] = node * 2 + side
        return
    child = wp.atomic_add(node_counter, 0, 1)
    children[node, side] = child
    node_parent[child] = node * 2 + side
    slot = wp.atomic_add(level_counts, out_level, 1)
    out_node[slot] = child
    if kind == TASK_TOP and first == last:
        # One cluster left: its primitives are split by Morton bits from here on.
        out_first[slot] = prim_first
        out_last[slot] = prim_last
        out_kind[slot] = TASK_BOTTOM
    else:
        out_first[slot] = first
        out_last[slot] = last
        out_kind[slot] = kind


@wp.func
def split_task(keys: wp.array(dtype=int), node: int, first: int, last: int, kind: int,
               cluster_perm: wp.array(dtype=int), cluster_lo: wp.array(dtype=wp.vec3),
               cluster_hi: wp.array(dtype=wp.vec3), cluster_first: wp.array(dtype=int),
               cluster_last: wp.array(dtype=int), max_leaf_size: int, children: wp.array2d(dtype=int),
               node_parent: wp.array(dtype=int), leaf_parent: wp.array(dtype=int), node_counter: wp.array(dtype=int),
               out_node: wp.array(dtype=int), out_first: wp.array(dtype=int), out_last: wp.array(dtype=int),
               out_kind: wp.array(dtype=int), level_counts: wp.array(dtype=int), out_level: int):
    """Split one task's node in two; children that need splitting go to the next level's queue."""
    if kind == TASK_TOP:
        split = binned_cluster_split(first, last, cluster_perm, cluster_lo, cluster_hi, cluster_first, cluster_last)
        for side in range(2):
            a = wp.where(side == 0, first, split + 1)
            b = wp.where(side == 0, split, last)
            # A run of several clusters is not contiguous in primitive order: it stays a top-level task.
            prim_first = int(0)
            prim_last = int(MAX_PRIMS)
            if a == b:
                prim_first = cluster_first[cluster_perm[a]]
                prim_last = cluster_last[cluster_perm[a]]
            emit_child(node, side, kind, a, b, prim_first, prim_last, max_leaf_size, children, node_parent,
                       leaf_parent, node_counter, out_node, out_first, out_last, out_kind, level_counts, out_level)
    else:
        split = highest_bit_split(keys, first, last)
        emit_child(node, 0, kind, first, split, first, split, max_leaf_size, children, node_parent, leaf_parent,
                   node_counter, out_node, out_first, out_last, out_kind, level_counts, out_level)
        emit_child(node, 1, kind, split + 1, last, split + 1, last, max_leaf_size, children, node_parent,
                   leaf_parent, node_counter, out_node, out_first, out_last, out_kind, level_counts, out_level)


@wp.kernel
def split_tasks(keys: wp.array(dtype=int), in_node: wp.array(dtype=int), in_first: wp.array(dtype=int),
                in_last: wp.array(dtype=int), in_kind: wp.array(dtype=int), cluster_perm: wp.array(dtype=int),
                cluster_lo: wp.array(dtype=wp.vec3), cluster_hi: wp.array(dtype=wp.vec3),
                cluster_first: wp.array(dtype=int), cluster_last: wp.array(dtype=int), max_leaf_size: int,
                children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int), leaf_parent: wp.array(dtype=int),
                node_counter: wp.array(dtype=int), out_node: wp.array(dtype=int), out_first: wp.array(dtype=int),
                out_last: wp.array(dtype=int), out_kind: wp.array(dtype=int), level_counts: wp.array(dtype=int),
                level: int, threads: int):
    # Grid-stride over this level's tasks: the launch has a fixed size and reads the task count on the
    # device, so one level follows the other without a read-back to the host.
    for task in range(wp.tid(), level_counts[level], threads):
        split_task(keys, in_node[task], in_first[task], in_last[task], in_kind[task], cluster_perm, cluster_lo,
                   cluster_hi, cluster_first, cluster_last, max_leaf_size, children, node_parent, leaf_parent,
                   node_counter, out_node, out_first, out_last, out_kind, level_counts, level + 1)


def _bytes(*arrays: wp.array) -> int:
    return sum(a.capacity for a in arrays)


class _Queue:
    def __init__(self, capacity: int, device):
        self.node, self.first, self.last, self.kind = (wp.empty(capacity, dtype=int, device=device) for _ in range(4))

    @property
    def nbytes(self) -> int:
        return 4 * self.node.capacity  # four int arrays of equal size


def build_hlbvh2(prim_lo: wp.array, prim_hi: wp.array, max_leaf_size: int = 1,
                 report: list | None = None) -> Bvh2:
    """A Bvh2 over primitive boxes (vec3 [P]); appends a BuildReport to ``report`` when given one."""
    device = prim_lo.device
    n = int(prim_lo.shape[0])
    check_build_inputs("build_hlbvh2", n, max_leaf_size)
    if n <= max_leaf_size or n == 1:
        return build_lbvh(prim_lo, prim_hi, max_leaf_size)

    # 1. Morton codes, sorted with primitive ids.
    keys, order = sorted_morton_codes(prim_lo, prim_hi)

    # 2. Clusters of equal top bits.
    heads = wp.empty(n, dtype=int, device=device)
    cluster_of = wp.empty(n, dtype=int, device=device)
    wp.launch(mark_cluster_heads, dim=n, inputs=[keys, heads], device=device)
    wp.utils.array_scan(heads, cluster_of, inclusive=True)
    clusters = int(cluster_of[n - 1:n].numpy()[0])
    cluster_first = wp.empty(clusters, dtype=int, device=device)
    cluster_last = wp.empty(clusters, dtype=int, device=device)
    cluster_lo = wp.full(clusters, wp.vec3(BIG), dtype=wp.vec3, device=device)
    cluster_hi = wp.full(clusters, wp.vec3(-BIG), dtype=wp.vec3, device=device)
    cluster_perm = wp.array(np.arange(clusters, dtype=np.int32), dtype=int, device=device)
    wp.launch(record_clusters, dim=n, inputs=[heads, cluster_of, n, cluster_first, cluster_last], device=device)
    wp.launch(accumulate_cluster_boxes, dim=n, inputs=[cluster_of, order, prim_lo, prim_hi, cluster_lo, cluster_hi],
              device=device)
    clusters_phase = _bytes(keys, order, heads, cluster_of, cluster_first, cluster_last, cluster_lo, cluster_hi,
                            cluster_perm)
    del heads, cluster_of  # not needed by the levels: their memory goes back to the pool before the queues

    # 3-4. Work queues, one launch per level.
    capacity = n // 2 + 1
    queues = [_Queue(capacity, device), _Queue(capacity, device)]
    node_capacity = n - 1
    children = wp.empty((node_capacity, 2), dtype=int, device=device)
    node_parent = wp.empty(node_capacity, dtype=int, device=device)
    leaf_parent = wp.full(n, NO_PARENT, dtype=int, device=device)
    node_counter = wp.array([1], dtype=int, device=device)  # node 0 is the root
    level_counts = wp.zeros(MAX_LEVELS + 1, dtype=int, device=device)
    level_counts[:1].fill_(1)
    root_kind = TASK_TOP if clusters > 1 else TASK_BOTTOM
    root_last = clusters - 1 if clusters > 1 else n - 1
    for a, v in ((queues[0].node, 0), (queues[0].first, 0), (queues[0].last, root_last), (queues[0].kind, root_kind)):
        a[:1].fill_(v)
    node_parent[:1].fill_(NO_PARENT)
    # The CPU backend runs a launch's threads one after another: one thread walks the whole queue.
    threads = 1 if device.is_cpu else min(capacity, LEVEL_LAUNCH_THREADS)
    launches = []
    for parity in range(2):
        src, dst = queues[parity], queues[1 - parity]
        launches.append(wp.launch(
            split_tasks, dim=threads, device=device, record_cmd=True,
            inputs=[keys, src.node, src.first, src.last, src.kind, cluster_perm, cluster_lo, cluster_hi, cluster_first,
                    cluster_last, max_leaf_size, children, node_parent, leaf_parent, node_counter, dst.node, dst.first,
                    dst.last, dst.kind, level_counts, 0, threads]))
    levels = 0
    while True:
        # Launch LEVELS_PER_CHECK levels, then look at the last one's queue once: levels past the end find
        # an empty queue and return at once, cheaper than a read-back per level.
        for _ in range(LEVELS_PER_CHECK):
            if levels == MAX_LEVELS:
                raise RuntimeError(f"build_hlbvh2: more than {MAX_LEVELS} levels")
            cmd = launches[levels % 2]
            cmd.set_param_by_name("level", levels)
            cmd.launch()
            levels += 1
        if int(level_counts[levels:levels + 1].numpy()[0]) == 0:
            break
    counts = level_counts.numpy()
    levels = int(np.flatnonzero(counts)[-1]) + 1

    node_count = int(node_counter.numpy()[0])
    # What the levels held is given back before the finished tree's boxes are allocated.
    levels_phase = (_bytes(keys, order, cluster_first, cluster_last, cluster_lo, cluster_hi, cluster_perm, children,
                           node_parent, leaf_parent, node_counter, level_counts) + sum(q.nbytes for q in queues))
    del launches, queues, keys
    prim_order = wp.clone(order[:n])
    del order
    if node_count < int(children.shape[0]):  # leaves of several primitives: fewer nodes than allocated
        children, node_parent = wp.clone(children[:node_count]), wp.clone(node_parent[:node_count])
    bounds = wp.empty((3 * node_count, 4), dtype=float, device=device)
    tree = Bvh2(bounds, children, prim_order, leaf_parent, node_parent, wp.empty(2, dtype=wp.vec3, device=device),
                "hlbvh2", n)
    refit_bottom_up(tree, prim_lo, prim_hi)
    if report is not None:
        # Peak over the build's phases of everything alive besides the inputs: clustering; the levels; the
        # finished tree while its boxes are propagated (one arrival counter per node).
        cluster_arrays = _bytes(cluster_first, cluster_last, cluster_lo, cluster_hi, cluster_perm)
        boxes_phase = tree.nbytes + 4 * node_count + cluster_arrays
        peak = max(clusters_phase, levels_phase, boxes_phase)
        report.append(BuildReport(peak, tree.nbytes, clusters, levels))
    return tree
