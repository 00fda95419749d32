"""The grid-SAH levels over a few thousand references (HLBVH2's clusters, small meshes) as one thread block
in one launch: where the level loop spends a round of launches per level on a handful of nodes, this spends
four barriers. Small nodes are handed to the one-thread builder (``grid_small_nodes``) over the whole GPU.
"""

from __future__ import annotations

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..intrinsics import aggregated_grow_box, block_barrier
from .grid_cells import BIG, GRID_CELLS, NO_TASK, assign_cell
from .grid_node_steps import (MAX_BINS, GridSahHierarchy, LevelBins, SmallTasks, TaskLevel, bin_arrays,
                              level_bins, small_tasks, task_level, add_to_bins, choose_split, clear_bin,
                              level_task_capacity, partition_reference)
from .grid_small_nodes import build_small_nodes, small_builder_threads
from .layout import NO_PARENT, buffer_bytes, struct_arrays
from .scratch import scratch_for

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

# Builds over at most this many references (HLBVH2's clusters: 2^15 at most) run as one block of
# ONE_BLOCK_THREADS threads in one launch (``build_in_one_block``), compiled for blocks of up to
# ONE_BLOCK_MAX_THREADS. The block is latency-bound (Nsight Compute, session 7: 0.16 eligible warps per
# scheduler at 256 threads), so the widest block wins: HLBVH2 on the dragon 3.94 ms wall with 1024
# threads, 4.31 with 512, 5.49 with 256 (H100, same run).
ONE_BLOCK_REFS = 1 << 15
ONE_BLOCK_THREADS = 1024
ONE_BLOCK_MAX_THREADS = 1024  # the kernel's launch bounds: registers kept low enough for a block this wide


@wp.func
def read_reference(pos: int, n: int, cur: TaskLevel, ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                   ref_weight: wp.array(dtype=int)):
    """What binning the reference at ``pos`` reads: (task or NO_TASK, cell, box, weight, task's cells)."""
    t = int(NO_TASK)
    if pos < n:
        t = cur.task[pos]
    if t == NO_TASK:
        return t, int(0), wp.vec3(0.0), wp.vec3(0.0), int(0), wp.vec3i(0), wp.vec3i(0)
    r = cur.order[pos]
    weight = int(0)
    if ref_weight.shape[0] > 0:
        weight = ref_weight[r]
    return t, cur.cell[pos], ref_lo[r], ref_hi[r], weight, cur.cell_lo[t], cur.cell_hi[t]


@wp.func
def bin_reference_pairs(tid: int, threads: int, n: int, cur: TaskLevel, bins: LevelBins,
                        ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                        ref_weight: wp.array(dtype=int)):
    """The one block's binning, two references a thread at a time, both read before either is added: the
    loads of the second do not wait behind the first's atomics (which may alias them for all the compiler
    knows), so one SM keeps twice the reads in flight (binning was 1287 of the block's microseconds on the
    dragon at 15 cluster bits, H200 session 9)."""
    weighted = ref_weight.shape[0] > 0
    for first in range(tid, n, 2 * threads):
        ta, cell_a, lo_a, hi_a, w_a, cl_a, ch_a = read_reference(first, n, cur, ref_lo, ref_hi, ref_weight)
        tb, cell_b, lo_b, hi_b, w_b, cl_b, ch_b = read_reference(first + threads, n, cur, ref_lo, ref_hi,
                                                                 ref_weight)
        if ta != NO_TASK:
            add_to_bins(ta, cell_a, lo_a, hi_a, w_a, cl_a, ch_a, weighted, bins.count, bins.weight, bins.lo, bins.hi)
        if tb != NO_TASK:
            add_to_bins(tb, cell_b, lo_b, hi_b, w_b, cl_b, ch_b, weighted, bins.count, bins.weight, bins.lo, bins.hi)


@wp.func
def one_block_level(tid: int, threads: int, n: int, level: int, level_counts: wp.array(dtype=int), cur: TaskLevel,
                    nxt: TaskLevel, bins: LevelBins, ref_lo: wp.array(dtype=wp.vec3),
                    ref_hi: wp.array(dtype=wp.vec3), ref_weight: wp.array(dtype=int),
                    children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int),
                    node_counter: wp.array(dtype=int), small: SmallTasks, small_task_refs: int):
    """One level's round (clear bins, bin, choose splits, partition into ``nxt``) by the block's threads,
    with a barrier after each step: the four launches of the level loop, in one launch."""
    tasks = level_counts[level]
    for i in range(tid, tasks * 3 * MAX_BINS, threads):
        clear_bin(i, bins.count, bins.weight, bins.lo, bins.hi)
    block_barrier()
    bin_reference_pairs(tid, threads, n, cur, bins, ref_lo, ref_hi, ref_weight)
    block_barrier()
    for t in range(tid, tasks, threads):
        choose_split(t, cur.node, cur.first, cur.last, cur.cell_lo, cur.cell_hi, bins.count, bins.weight, bins.lo,
                     bins.hi, children, node_parent, node_counter, cur.split_axis, cur.split_bin, cur.split_left,
                     cur.child_task, cur.cursor, level_counts, level + 1, nxt.node, nxt.first, nxt.last, nxt.cell_lo,
                     nxt.cell_hi, small, small_task_refs)
    block_barrier()
    for pos in range(tid, n, threads):
        partition_reference(pos, cur.task, cur.order, cur.cell, cur.first, cur.cell_lo, cur.cell_hi, cur.split_axis,
                            cur.split_bin, cur.split_left, cur.child_task, cur.cursor, nxt.task, nxt.order, nxt.cell)
    block_barrier()


@wp.kernel(launch_bounds=ONE_BLOCK_MAX_THREADS)
def build_in_one_block(threads: int, ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                       ref_weight: wp.array(dtype=int), small_task_refs: int,
                       centroid_lo: wp.array(dtype=wp.vec3), centroid_hi: wp.array(dtype=wp.vec3),
                       level_a: TaskLevel, level_b: TaskLevel, bins: LevelBins,
                       level_counts: wp.array(dtype=int), children: wp.array2d(dtype=int),
                       node_parent: wp.array(dtype=int), node_counter: wp.array(dtype=int), small: SmallTasks,
                       ref_count: wp.array(dtype=int)):
    """The grid-SAH levels over a few thousand references as one block of threads, one launch: centroid
    bounds, cells, every level down to the small nodes, which ``build_small_subtrees`` then finishes over the
    whole GPU (in this kernel their thread-local scratch took it to 250 registers, which kept the block at 256
    threads: session 7's Nsight Compute). It fills ``children``, ``node_parent`` and ``level_counts`` itself
    (no memset launches); the order ends in ``level_a.order``. With ``ref_count`` ([1], on the device) only
    that many of the references exist (none of the arrays is read beyond it), and fewer than two build
    nothing: node 0 then holds the one reference's leaf twice, as a one-primitive tree does."""
    tid = wp.tid()
    n = ref_lo.shape[0]
    if ref_count.shape[0] > 0:
        n = ref_count[0]
    if tid == 0:
        centroid_lo[0] = wp.vec3(BIG)
        centroid_hi[0] = wp.vec3(-BIG)
        level_a.order[0] = 0  # a one-reference "tree" (both slots of node 0 its leaf) reads a valid reference
        small.count[0] = 0  # read by the small-node launch after this one, built or not
    for i in range(tid, children.shape[0], threads):  # as the level loop's fills: nodes never split read so
        children[i, 0] = -1
        children[i, 1] = -1
        node_parent[i] = NO_PARENT
    for i in range(tid, level_counts.shape[0], threads):
        level_counts[i] = 0
    block_barrier()
    if n < 2:
        return
    lo = wp.vec3(BIG)
    hi = wp.vec3(-BIG)
    for i in range(tid, n, threads):
        c = 0.5 * (ref_lo[i] + ref_hi[i])
        lo = wp.min(lo, c)
        hi = wp.max(hi, c)
    aggregated_grow_box(centroid_lo, centroid_hi, 0, lo, hi)
    if tid == 0:
        level_counts[0] = 1
        node_counter[0] = 1
        level_a.node[0] = 0
        level_a.first[0] = 0
        level_a.last[0] = n - 1
        level_a.cell_lo[0] = wp.vec3i(0, 0, 0)
        level_a.cell_hi[0] = wp.vec3i(GRID_CELLS - 1, GRID_CELLS - 1, GRID_CELLS - 1)
    block_barrier()
    for i in range(tid, n, threads):
        assign_cell(i, ref_lo, ref_hi, centroid_lo[0], centroid_hi[0], level_a.cell, level_a.order, level_a.task)
    block_barrier()
    level = int(0)
    while level_counts[level] > 0:  # the same value in every thread: written before the last barrier
        if level % 2 == 0:
            one_block_level(tid, threads, n, level, level_counts, level_a, level_b, bins, ref_lo, ref_hi, ref_weight,
                            children, node_parent, node_counter, small, small_task_refs)
        else:
            one_block_level(tid, threads, n, level, level_counts, level_b, level_a, bins, ref_lo, ref_hi, ref_weight,
                            children, node_parent, node_counter, small, small_task_refs)
        level += 1
    if level % 2 == 1:  # the last round wrote buffer b
        for pos in range(tid, n, threads):
            level_a.order[pos] = level_b.order[pos]
            level_a.cell[pos] = level_b.cell[pos]


def hierarchy_in_one_block(prim_lo: wp.array, prim_hi: wp.array, weights: wp.array, small_task_refs: int,
                           count: wp.array | None) -> GridSahHierarchy:
    """``grid_sah_hierarchy`` over at most ONE_BLOCK_REFS references in one launch (then the small nodes)."""
    device = prim_lo.device
    n = int(prim_lo.shape[0])  # with ``count``, a capacity: arrays are sized for it
    capacity = level_task_capacity(n, small_task_refs)
    unweighted = weights.shape[0] == 0
    # Every temporary here is sized by n (HLBVH2: the cluster capacity, the same for every mesh of 2^15
    # triangles or more): kept from build to build (bvh/scratch.py), they cost no host time after the first.
    scratch = scratch_for(device, "grid SAH one block", (n, capacity, unweighted))
    level_a = scratch.get("level a", lambda: task_level(capacity, n, device))
    level_a.order = wp.empty(n, dtype=int, device=device)  # the tree's leaf order: the caller keeps it
    level_b = scratch.get("level b", lambda: task_level(capacity, n, device))
    bins = scratch.get("bins", lambda: level_bins(capacity, device, unweighted))
    small = scratch.get("small", lambda: small_tasks(n, device))
    children = wp.empty((n - 1, 2), dtype=int, device=device)  # these three filled by the kernel
    node_parent = wp.empty(n - 1, dtype=int, device=device)
    level_counts = scratch.empty("level counts", n + 1, int)  # a level per depth: at most n - 1 of them
    node_counter = scratch.empty("node counter", 1, int)
    centroid_lo, centroid_hi = scratch.empty("centroid lo", 1, wp.vec3), scratch.empty("centroid hi", 1, wp.vec3)
    threads = 1 if device.is_cpu else ONE_BLOCK_THREADS
    wp.launch(build_in_one_block, dim=threads, block_dim=threads, device=device,
              inputs=[threads, prim_lo, prim_hi, weights, small_task_refs, centroid_lo, centroid_hi, level_a,
                      level_b, bins, level_counts, children, node_parent, node_counter, small,
                      count if count is not None else scratch.empty("no count", 0, int)])
    # The small nodes, one thread each over the whole GPU; the count stays on the device (a build of fewer
    # than two references leaves it at zero).
    build_small_nodes(small, small_builder_threads(device, n), level_a.order, level_a.cell, prim_lo, prim_hi,
                      weights, children, node_parent, node_counter, small_task_refs)
    temporary = buffer_bytes(centroid_lo, centroid_hi, small, level_counts, node_counter, level_b.order,
                             *struct_arrays(level_a, exclude=("order",)), *struct_arrays(level_b, exclude=("order",)),
                             *bin_arrays(bins))
    return GridSahHierarchy(children, level_a.order, node_parent, n - 1, temporary)
