"""The grid-SAH levels over a few thousand references (HLBVH2's clusters) as one thread block in one
launch: where the level loop spends a round of launches per level on a handful of nodes, this spends
four barriers. Small nodes are handed to the one-thread builder (``grid_small_nodes``) over the whole GPU.
"""

from __future__ import annotations

import warp as wp

from ..intrinsics import aggregated_grow_box, block_barrier, device_clock
from .grid_cells import BIG, GRID_CELLS, NO_TASK, assign_cell
from .grid_node_steps import (MAX_BINS, GridSahHierarchy, LevelBins, SmallTasks, TaskLevel, bin_arrays,
                              level_bins, small_tasks, task_level, add_to_bins, choose_split, clear_bin,
                              level_task_capacity, partition_reference, sweep_task_axis)
from .grid_small_nodes import build_small_nodes, small_builder_threads
from .layout import NO_PARENT, buffer_bytes, struct_arrays
from .scratch import scratch_for

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile

# Builds over at most this many references (HLBVH2's clusters: 2^15 at most) run as one block of
# ONE_BLOCK_THREADS threads in one launch (``build_in_one_block``), compiled for blocks of up to
# ONE_BLOCK_MAX_THREADS. The block is latency-bound (Nsight Compute, session 7: 0.16 eligible warps per
# scheduler at 256 threads), so the widest block wins: HLBVH2 on the dragon 3.94 ms wall with 1024
# threads, 4.31 with 512, 5.49 with 256 (H100, same run).
ONE_BLOCK_REFS = 1 << 15
ONE_BLOCK_THREADS = 1024
ONE_BLOCK_MAX_THREADS = 1024  # the kernel's launch bounds: registers kept low enough for a block this wide
# The one block's levels sweep each node's three axes in three threads (``sweep_task_axis``), not one after
# another in one: the same splits (CPU test). Read at launch. Off until the GPU says (the one-block phases'
# "choose splits" share, bench.sweep_small_tasks --parallel-axes 0,1): written after session 7's last window.
PARALLEL_AXIS_SWEEPS = False
# Profiling only (bench.one_block_phases): an int64 [ONE_BLOCK_PHASES] array on the build's device into
# which every one-block build adds its cycles per phase and its level count; None in every other build.
ONE_BLOCK_PHASE_CYCLES = None
(PHASE_FILLS, PHASE_CENTROID_BOUNDS, PHASE_CELLS, PHASE_CLEAR_BINS, PHASE_BIN, PHASE_CHOOSE_SPLITS, PHASE_PARTITION,
 PHASE_LEVELS) = range(8)
ONE_BLOCK_PHASES = 8
ONE_BLOCK_PHASE_NAMES = ("fills", "centroid bounds", "cells", "clear bins", "bin references", "choose splits",
                         "partition", "levels (a count)")
# The one block (HLBVH2's top levels, one SM) bins two references a thread at a time, both read first
# (``one_block_bin_pairs``): binning was 1287 of its cycles' microseconds on the dragon at 15 cluster bits
# (H200, session 9), with 32 warps to hide the dependent reads (task, order, then box) behind. Read at
# launch (a kernel argument: the sweep alternates it in one process). Not yet timed on a GPU.
ONE_BLOCK_BIN_PAIRS = True
# The one block's bin adds each thread's own (``direct_bin_add``, ``direct_grow_box``: a dozen integer atomics
# per reference and axis that nothing waits for) instead of warp-aggregated (a match and eight reductions
# over the warp per axis first, then the leader's atomics). On one SM the block is short of issue slots,
# not of L2 atomics, except at its first levels where every reference shares a few bins. Launch argument;
# off until a GPU times it (bench.sweep_small_tasks --one-block-direct-bins 0,1).
ONE_BLOCK_DIRECT_BINS = False
BIN_PAIRS = 1  # bits of the one block's ``bin_options``
BIN_DIRECT = 2


def one_block_bin_options() -> int:
    """The one block's binning, as its launch passes it (read at each launch)."""
    return (BIN_PAIRS if ONE_BLOCK_BIN_PAIRS else 0) | (BIN_DIRECT if ONE_BLOCK_DIRECT_BINS else 0)
# (The one block, HLBVH2's top levels, bins and partitions one reference a thread: with runs its SASS
# spilled twice as much under the 64 registers of its 1024-thread launch bounds, 212 against 99 local
# stores, session 8, so they were taken out again before a GPU could time them.)


@wp.func
def mark_phase(phase_cycles: wp.array(dtype=wp.int64), tid: int, phase: int, since: wp.int64) -> wp.int64:
    """Add the cycles since ``since`` to ``phase`` (thread 0, right after a barrier: the whole block's time
    in that phase) and return the clock; nothing when ``phase_cycles`` is empty (every build but a
    profiling one: ``ONE_BLOCK_PHASE_CYCLES``)."""
    if phase_cycles.shape[0] == 0 or tid != 0:
        return since
    now = device_clock()
    phase_cycles[phase] = phase_cycles[phase] + (now - since)
    return now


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
def one_block_bin_pairs(tid: int, threads: int, n: int, cur: TaskLevel, bins: LevelBins,
                        ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                        ref_weight: wp.array(dtype=int), aggregated: bool):
    """The one block's binning two references a thread at a time, both read before either is added: the
    loads of the second do not wait behind the first's atomics (which may alias them for all the compiler
    knows), so one SM keeps twice the reads in flight (``ONE_BLOCK_BIN_PAIRS``)."""
    weighted = ref_weight.shape[0] > 0
    for first in range(tid, n, 2 * threads):
        ta, cell_a, lo_a, hi_a, w_a, cl_a, ch_a = read_reference(first, n, cur, ref_lo, ref_hi, ref_weight)
        tb, cell_b, lo_b, hi_b, w_b, cl_b, ch_b = read_reference(first + threads, n, cur, ref_lo, ref_hi,
                                                                 ref_weight)
        if ta != NO_TASK:
            add_to_bins(ta, cell_a, lo_a, hi_a, w_a, cl_a, ch_a, weighted, aggregated, bins.count, bins.weight,
                        bins.lo, bins.hi)
        if tb != NO_TASK:
            add_to_bins(tb, cell_b, lo_b, hi_b, w_b, cl_b, ch_b, weighted, aggregated, bins.count, bins.weight,
                        bins.lo, bins.hi)


@wp.func
def one_block_level(tid: int, threads: int, n: int, level: int, level_counts: wp.array(dtype=int), cur: TaskLevel,
                    nxt: TaskLevel, bins: LevelBins, ref_lo: wp.array(dtype=wp.vec3),
                    ref_hi: wp.array(dtype=wp.vec3), ref_weight: wp.array(dtype=int), max_leaf_size: int,
                    children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int),
                    node_counter: wp.array(dtype=int), small: SmallTasks, small_task_refs: int,
                    phase_cycles: wp.array(dtype=wp.int64), since: wp.int64, bin_options: int) -> wp.int64:
    """One level's round (clear bins, bin, choose splits, partition into ``nxt``) by the block's threads,
    with a barrier after each step: the four launches of the level loop, in one launch. Returns the clock
    of its end for ``mark_phase``."""
    tasks = level_counts[level]
    for i in range(tid, tasks * 3 * MAX_BINS, threads):
        clear_bin(i, bins.count, bins.weight, bins.lo, bins.hi)
    block_barrier()
    since = mark_phase(phase_cycles, tid, PHASE_CLEAR_BINS, since)
    aggregated = (bin_options & BIN_DIRECT) == 0
    if (bin_options & BIN_PAIRS) != 0:
        one_block_bin_pairs(tid, threads, n, cur, bins, ref_lo, ref_hi, ref_weight, aggregated)
    else:
        weighted = ref_weight.shape[0] > 0
        for pos in range(tid, n, threads):
            t, cell, lo, hi, weight, cl, ch = read_reference(pos, n, cur, ref_lo, ref_hi, ref_weight)
            if t != NO_TASK:
                add_to_bins(t, cell, lo, hi, weight, cl, ch, weighted, aggregated, bins.count, bins.weight, bins.lo,
                            bins.hi)
    block_barrier()
    since = mark_phase(phase_cycles, tid, PHASE_BIN, since)
    if bins.axis_cost.shape[0] > 0:  # the same in every thread: three sweeps per task first, then combined
        for k in range(tid, 3 * tasks, threads):
            sweep_task_axis(k, cur.first, cur.last, cur.cell_lo, cur.cell_hi, bins.count, bins.weight, bins.lo, bins.hi,
                            bins.axis_cost, bins.axis_bin, bins.axis_left)
        block_barrier()
    for t in range(tid, tasks, threads):
        choose_split(t, cur.node, cur.first, cur.last, cur.cell_lo, cur.cell_hi, bins.count, bins.weight, bins.lo,
                     bins.hi, max_leaf_size, children, node_parent, node_counter, cur.split_axis,
                     cur.split_bin, cur.split_left, cur.child_task, cur.cursor, level_counts, level + 1, nxt.node,
                     nxt.first, nxt.last, nxt.cell_lo, nxt.cell_hi, small, small_task_refs, bins.axis_cost,
                     bins.axis_bin, bins.axis_left)
    block_barrier()
    since = mark_phase(phase_cycles, tid, PHASE_CHOOSE_SPLITS, since)
    for pos in range(tid, n, threads):
        partition_reference(pos, cur.task, cur.order, cur.cell, cur.first, cur.cell_lo, cur.cell_hi, cur.split_axis,
                            cur.split_bin, cur.split_left, cur.child_task, cur.cursor, nxt.task, nxt.order, nxt.cell)
    block_barrier()
    return mark_phase(phase_cycles, tid, PHASE_PARTITION, since)


@wp.kernel(launch_bounds=ONE_BLOCK_MAX_THREADS)
def build_in_one_block(threads: int, ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                       ref_weight: wp.array(dtype=int), max_leaf_size: int, small_task_refs: int,
                       centroid_lo: wp.array(dtype=wp.vec3), centroid_hi: wp.array(dtype=wp.vec3),
                       level_a: TaskLevel, level_b: TaskLevel, bins: LevelBins,
                       level_counts: wp.array(dtype=int), children: wp.array2d(dtype=int),
                       node_parent: wp.array(dtype=int), node_counter: wp.array(dtype=int), small: SmallTasks,
                       ref_count: wp.array(dtype=int), phase_cycles: wp.array(dtype=wp.int64), bin_options: int):
    """The grid-SAH levels over a few thousand references (HLBVH2's clusters) as one block of threads, one
    launch: centroid bounds, cells, every level down to the small nodes, which ``build_small_subtrees``
    then finishes over the whole GPU (in this kernel their thread-local scratch took it to 250 registers,
    which kept the block at 256 threads: session 7's Nsight Compute). Where the level loop spends a round of
    launches per level on a handful of nodes, this spends four barriers. It fills ``children``,
    ``node_parent`` and ``level_counts`` itself (no memset launches); the order ends in ``level_a.order``.
    With ``ref_count`` ([1], on the device) only that many of the references exist (none of the arrays is
    read beyond it), and fewer than two build nothing: node 0 then holds the one reference's leaf twice, as a
    one-primitive tree does. ``phase_cycles`` (int64 [ONE_BLOCK_PHASES] or empty) accumulates the block's
    cycles per phase (the PHASE_* slots) and the levels it ran."""
    tid = wp.tid()
    since = device_clock()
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
    since = mark_phase(phase_cycles, tid, PHASE_FILLS, since)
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
    since = mark_phase(phase_cycles, tid, PHASE_CENTROID_BOUNDS, since)
    for i in range(tid, n, threads):
        assign_cell(i, ref_lo, ref_hi, centroid_lo[0], centroid_hi[0], level_a.cell, level_a.order, level_a.task)
    block_barrier()
    since = mark_phase(phase_cycles, tid, PHASE_CELLS, since)
    level = int(0)
    while level_counts[level] > 0:  # the same value in every thread: written before the last barrier
        if level % 2 == 0:
            since = one_block_level(tid, threads, n, level, level_counts, level_a, level_b, bins, ref_lo, ref_hi,
                                    ref_weight, max_leaf_size, children, node_parent, node_counter, small,
                                    small_task_refs, phase_cycles, since, bin_options)
        else:
            since = one_block_level(tid, threads, n, level, level_counts, level_b, level_a, bins, ref_lo, ref_hi,
                                    ref_weight, max_leaf_size, children, node_parent, node_counter, small,
                                    small_task_refs, phase_cycles, since, bin_options)
        level += 1
    if level % 2 == 1:  # the last round wrote buffer b
        for pos in range(tid, n, threads):
            level_a.order[pos] = level_b.order[pos]
            level_a.cell[pos] = level_b.cell[pos]
    if phase_cycles.shape[0] > 0 and tid == 0:
        phase_cycles[PHASE_LEVELS] = phase_cycles[PHASE_LEVELS] + wp.int64(level)


def hierarchy_in_one_block(prim_lo: wp.array, prim_hi: wp.array, max_leaf_size: int, weights: wp.array,
                            small_task_refs: int, count: wp.array | None) -> GridSahHierarchy:
    device = prim_lo.device
    n = int(prim_lo.shape[0])  # with ``count``, a capacity: arrays are sized for it
    capacity = level_task_capacity(n, small_task_refs)
    unweighted = weights.shape[0] == 0
    # Every temporary here is sized by n (HLBVH2: the cluster capacity, the same for every mesh of 2^15
    # triangles or more): kept from build to build (bvh/scratch.py), they cost no host time after the first.
    scratch = scratch_for(device, "grid SAH one block", (n, capacity, unweighted, PARALLEL_AXIS_SWEEPS))
    level_a = scratch.get("level a", lambda: task_level(capacity, n, device))
    level_a.order = wp.empty(n, dtype=int, device=device)  # the tree's leaf order: the caller keeps it
    level_b = scratch.get("level b", lambda: task_level(capacity, n, device))
    bins = scratch.get("bins", lambda: level_bins(capacity, device, unweighted, PARALLEL_AXIS_SWEEPS))
    small = scratch.get("small", lambda: small_tasks(n, device))
    children = wp.empty((n - 1, 2), dtype=int, device=device)  # these three filled by the kernel
    node_parent = wp.empty(n - 1, dtype=int, device=device)
    level_counts = scratch.empty("level counts", n + 1, int)  # a level per depth: at most n - 1 of them
    node_counter = scratch.empty("node counter", 1, int)
    centroid_lo, centroid_hi = scratch.empty("centroid lo", 1, wp.vec3), scratch.empty("centroid hi", 1, wp.vec3)
    threads = 1 if device.is_cpu else ONE_BLOCK_THREADS
    wp.launch(build_in_one_block, dim=threads, block_dim=threads, device=device,
              inputs=[threads, prim_lo, prim_hi, weights, max_leaf_size, small_task_refs, centroid_lo, centroid_hi,
                      level_a, level_b, bins, level_counts, children, node_parent, node_counter, small,
                      count if count is not None else scratch.empty("no count", 0, int),
                      ONE_BLOCK_PHASE_CYCLES if ONE_BLOCK_PHASE_CYCLES is not None
                      else scratch.empty("no phase clock", 0, wp.int64), one_block_bin_options()])
    # The small nodes, one thread each over the whole GPU; the count stays on the device (a build of fewer
    # than two references leaves it at zero).
    build_small_nodes(small, small_builder_threads(device, n, max_leaf_size), level_a.order, level_a.cell, prim_lo,
                      prim_hi, weights, max_leaf_size, children, node_parent, node_counter, small_task_refs)
    node_count = n - 1 if max_leaf_size == 1 or count is not None else int(node_counter.numpy()[0])
    temporary = buffer_bytes(centroid_lo, centroid_hi, small, level_counts, node_counter, level_b.order,
                             *struct_arrays(level_a, exclude=("order",)), *struct_arrays(level_b, exclude=("order",)),
                             *bin_arrays(bins))
    if node_count < n - 1:
        children = wp.clone(children[:node_count])
        node_parent = wp.clone(node_parent[:node_count])
    return GridSahHierarchy(children, level_a.order, node_parent, node_count, temporary, node_counter)
