"""The grid-SAH level loop: the tree built breadth first over the whole GPU, one round of launches per
level (clear bins → bin references → choose splits → partition references into the other buffer),
driven on the device (``level_loop``: one CUDA graph for the whole loop where the driver allows); nodes
of at most the hand-over size go to the one-thread builder (``grid_small_nodes``) afterwards.
"""

from __future__ import annotations

import warp as wp

from ..intrinsics import aggregated_bin_add, aggregated_grow_box, aggregated_reserve
from .grid_cells import BIG, GRID_CELLS, NO_TASK, cell_on_axis
from .grid_node_steps import (MAX_BINS, NO_TASK_RUN, GridSahHierarchy, SmallTasks, TaskLevel, bin_arrays, bin_of,
                              bin_reference, choose_split_unrolled, clear_bin, level_bins, level_task_capacity,
                              partition_key, partition_reference, small_tasks, task_level)
from .grid_small_nodes import build_small_nodes, small_builder_threads
from .layout import NO_PARENT, buffer_bytes, struct_arrays
from .level_loop import LEVEL, LevelLoop

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile

# A level per tree depth. A build over at most this many references cannot run out of levels (each level
# shrinks the largest node), so it needs no check on the host; a larger one checks once at its end.
MAX_LEVELS = 1 << 16
LEVEL_LAUNCH_THREADS = 1 << 18  # fixed size of the per-task launches (grid-stride beyond it)
# Copies of a level's bins that its references spread over, one per warp of consecutive references in turn,
# merged into the first before the splits are chosen: at the top levels every reference adds into the same
# few bins (a level of one node: 48 of them), and each bin's atomics queue behind each other in L2
# (privatised histograms). As many copies as fit BIN_COPY_SLOTS (what clearing and merging them may touch
# per level) and the bins' capacity, at most BIN_COPIES; the deep levels of many nodes get one. The sums
# are integers and the boxes minima and maxima, so every copy count gives the same bins and the same
# tree. 1: no copies. Not yet timed on a GPU (bench.sweep_small_tasks --bin-copies 1,64).
BIN_COPIES = 1
BIN_COPY_SLOTS = 1 << 18
BIN_COPY_LANES = 32  # consecutive references (a warp's) that add into the same copy
# The level loop's bin adds (one reference a thread) each thread's own instead of warp-aggregated, as
# ``ONE_BLOCK_DIRECT_BINS`` for the one block; with copies of the bins the few shared ones of the top levels
# contend less. Off until a GPU times it (bench.sweep_small_tasks --direct-bins 0,1).
LEVEL_DIRECT_BINS = False
# References one thread of the level loop bins, consecutive in the level's order: a node's references
# lie together and, within it, mostly in the partition's (spatially coherent) order, so runs of them share
# a bin on an axis, and a run is added to its bin once. On grid12m the H100 spent 46.7 of 82.8 kernel ms
# binning (session 8), the top levels' few hundred bins taking every reference. 1: one reference a thread, by
# its own kernel (``bin_each_reference``, no run registers). The H200 (session 9, same run) said 1: dragon
# 11.2-12.4 ms with 1, 14.0-14.3 with 8, 24.2 with 32; grid12m within noise (94-100 ms either way).
BIN_RUN_REFS = 1
# References one thread of the level loop moves into their children, consecutive in the level's order: a
# run of them bound for the same child takes its places with one reservation (in order, so the partition
# stays stable where threads run in order, as on the CPU), instead of one cursor increment each, which at
# the top levels every reference made on the same two cursors (partition: 9.0 of grid12m's 82.8 kernel ms
# on the H100, session 8). 1: one reference a thread, by its own kernel (``partition_each_reference``). The
# H200 (session 9, same run): dragon 13.0-14.3 ms with 1, 13.5-15.1 with 8; grid12m 93.7 against 93.0.
PARTITION_RUN_REFS = 1
NOT_A_RUN = -1


@wp.kernel
def seed_counted_root(ref_count: wp.array(dtype=int), level_counts: wp.array(dtype=int), node: wp.array(dtype=int),
                      first: wp.array(dtype=int), last: wp.array(dtype=int), cell_lo: wp.array(dtype=wp.vec3i),
                      cell_hi: wp.array(dtype=wp.vec3i)):
    """Level 0 of a build over ``ref_count[0]`` references: the root over them all and the whole grid, or no
    task at all below two references (the one-block build's result then: no node split)."""
    count = ref_count[0]
    level_counts[0] = wp.where(count >= 2, 1, 0)
    node[0] = 0
    first[0] = 0
    last[0] = wp.max(count - 1, 0)
    cell_lo[0] = wp.vec3i(0, 0, 0)
    cell_hi[0] = wp.vec3i(GRID_CELLS - 1, GRID_CELLS - 1, GRID_CELLS - 1)


def set_root(level: TaskLevel, n: int) -> None:
    """Level 0's one task: the root over all n references and the whole grid."""
    level.node[:1].fill_(0)
    level.first[:1].fill_(0)
    level.last[:1].fill_(n - 1)
    level.cell_lo[:1].fill_(wp.vec3i(0, 0, 0))
    level.cell_hi[:1].fill_(wp.vec3i(GRID_CELLS - 1, GRID_CELLS - 1, GRID_CELLS - 1))


@wp.func
def bin_copies(level_tasks: int, bin_slots: int, max_copies: int) -> int:
    """Copies of the bins for a level of ``level_tasks`` nodes (``bin_slots``: the bin arrays' length)."""
    if level_tasks <= 0 or max_copies <= 1:
        return 1
    per_copy = level_tasks * 3 * MAX_BINS
    return wp.max(1, wp.min(max_copies, wp.min(BIN_COPY_SLOTS // per_copy, bin_slots // per_copy)))


@wp.func
def clear_level_bins(tid: int, threads: int, level: int, level_counts: wp.array(dtype=int),
                     bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3),
                     bin_hi: wp.array(dtype=wp.vec3), max_copies: int):
    """Thread ``tid`` of ``threads`` clears its share of the bins (every copy) of ``level``'s tasks."""
    if level >= level_counts.shape[0]:  # past the parking level of an overflowed loop: no tasks
        return
    tasks = level_counts[level]
    copies = bin_copies(tasks, bin_count.shape[0], max_copies)
    for i in range(tid, copies * tasks * 3 * MAX_BINS, threads):
        clear_bin(i, bin_count, bin_weight, bin_lo, bin_hi)


@wp.kernel
def clear_bins(level_counts: wp.array(dtype=int), state: wp.array(dtype=int), threads: int,
               bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3),
               bin_hi: wp.array(dtype=wp.vec3), max_copies: int):
    """The first level's bins, before the loop: each round's partition clears the next level's."""
    clear_level_bins(wp.tid(), threads, state[LEVEL], level_counts, bin_count, bin_weight, bin_lo, bin_hi, max_copies)


@wp.kernel
def merge_bin_copies(level_counts: wp.array(dtype=int), state: wp.array(dtype=int), threads: int,
                     weighted: int, bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int),
                     bin_lo: wp.array(dtype=wp.vec3), bin_hi: wp.array(dtype=wp.vec3), max_copies: int):
    """Every copy of the level's bins added into the first (``BIN_COPIES``), which the split sweep reads."""
    tasks = level_counts[state[LEVEL]]
    copies = bin_copies(tasks, bin_count.shape[0], max_copies)
    if copies == 1:
        return
    stride = tasks * 3 * MAX_BINS
    for i in range(wp.tid(), stride, threads):
        count = bin_count[i]
        weight = bin_weight[i]
        lo = bin_lo[i]
        hi = bin_hi[i]
        for k in range(1, copies):
            j = i + k * stride
            count += bin_count[j]
            if weighted != 0:
                weight += bin_weight[j]
            lo = wp.min(lo, bin_lo[j])
            hi = wp.max(hi, bin_hi[j])
        bin_count[i] = count
        if weighted != 0:
            bin_weight[i] = weight
        bin_lo[i] = lo
        bin_hi[i] = hi


@wp.func
def bin_copy_base(pos: int, tasks: int, bin_slots: int, max_copies: int) -> int:
    """The task offset of the bins copy the reference (or run) at ``pos`` adds into: (copy) x (the level's
    task count), so its slots are those of task ``copy * tasks + t``."""
    copies = bin_copies(tasks, bin_slots, max_copies)
    return ((pos // BIN_COPY_LANES) % copies) * tasks


@wp.func
def add_run(slot: int, count: int, weight: int, lo: wp.vec3, hi: wp.vec3, weighted: bool,
            bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3),
            bin_hi: wp.array(dtype=wp.vec3)):
    """A run of ``count`` references (their weights summed, their boxes' union) into bin ``slot``."""
    if slot < 0:
        return
    aggregated_bin_add(bin_count, bin_weight, slot, count, weight, weighted)
    aggregated_grow_box(bin_lo, bin_hi, slot, lo, hi)


@wp.func
def extend_run(slot: int, run_slot: int, count: int, weight: int, lo: wp.vec3, hi: wp.vec3, w: int, r_lo: wp.vec3,
               r_hi: wp.vec3, weighted: bool, bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int),
               bin_lo: wp.array(dtype=wp.vec3), bin_hi: wp.array(dtype=wp.vec3)):
    """A reference (weight ``w``, box [r_lo, r_hi]) bound for bin ``slot``: it extends the run when the run
    is in that bin, else the run is added to its bin and a new one starts with it. Returns the run (slot,
    count, weight, lo, hi)."""
    if slot != run_slot:
        add_run(run_slot, count, weight, lo, hi, weighted, bin_count, bin_weight, bin_lo, bin_hi)
        return slot, 1, w, r_lo, r_hi
    return run_slot, count + 1, weight + w, wp.min(lo, r_lo), wp.max(hi, r_hi)


@wp.func
def bin_run(first: int, end: int, task: wp.array(dtype=int), order: wp.array(dtype=int), cell_at: wp.array(dtype=int),
            ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3), task_cell_lo: wp.array(dtype=wp.vec3i),
            task_cell_hi: wp.array(dtype=wp.vec3i), ref_weight: wp.array(dtype=int), bin_count: wp.array(dtype=int),
            bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3), bin_hi: wp.array(dtype=wp.vec3),
            copy_base: int):
    """The references at positions [first, end) into their nodes' bins (of the copy at task offset
    ``copy_base``): on each axis a run of them in one bin is added to it at once (the same sums and unions
    as one by one). One run per axis, in registers."""
    weighted = ref_weight.shape[0] > 0
    slot_x, count_x, weight_x, lo_x, hi_x = int(-1), int(0), int(0), wp.vec3(BIG), wp.vec3(-BIG)
    slot_y, count_y, weight_y, lo_y, hi_y = int(-1), int(0), int(0), wp.vec3(BIG), wp.vec3(-BIG)
    slot_z, count_z, weight_z, lo_z, hi_z = int(-1), int(0), int(0), wp.vec3(BIG), wp.vec3(-BIG)
    for pos in range(first, end):
        t = task[pos]
        if t != NO_TASK:
            r = order[pos]
            cell = cell_at[pos]
            cl = task_cell_lo[t]
            ch = task_cell_hi[t]
            r_lo = ref_lo[r]
            r_hi = ref_hi[r]
            w = int(1)
            if weighted:
                w = ref_weight[r]
            slot_x, count_x, weight_x, lo_x, hi_x = extend_run(
                ((copy_base + t) * 3 + 0) * MAX_BINS + bin_of(cell_on_axis(cell, 0), cl[0], ch[0]), slot_x,
                count_x, weight_x, lo_x, hi_x, w, r_lo, r_hi, weighted, bin_count, bin_weight, bin_lo, bin_hi)
            slot_y, count_y, weight_y, lo_y, hi_y = extend_run(
                ((copy_base + t) * 3 + 1) * MAX_BINS + bin_of(cell_on_axis(cell, 1), cl[1], ch[1]), slot_y,
                count_y, weight_y, lo_y, hi_y, w, r_lo, r_hi, weighted, bin_count, bin_weight, bin_lo, bin_hi)
            slot_z, count_z, weight_z, lo_z, hi_z = extend_run(
                ((copy_base + t) * 3 + 2) * MAX_BINS + bin_of(cell_on_axis(cell, 2), cl[2], ch[2]), slot_z,
                count_z, weight_z, lo_z, hi_z, w, r_lo, r_hi, weighted, bin_count, bin_weight, bin_lo, bin_hi)
    add_run(slot_x, count_x, weight_x, lo_x, hi_x, weighted, bin_count, bin_weight, bin_lo, bin_hi)
    add_run(slot_y, count_y, weight_y, lo_y, hi_y, weighted, bin_count, bin_weight, bin_lo, bin_hi)
    add_run(slot_z, count_z, weight_z, lo_z, hi_z, weighted, bin_count, bin_weight, bin_lo, bin_hi)


@wp.kernel
def bin_references(level_counts: wp.array(dtype=int), state: wp.array(dtype=int), task: wp.array(dtype=int),
                   order: wp.array(dtype=int), cell_at: wp.array(dtype=int),
                   ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                   task_cell_lo: wp.array(dtype=wp.vec3i), task_cell_hi: wp.array(dtype=wp.vec3i),
                   ref_weight: wp.array(dtype=int), bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int),
                   bin_lo: wp.array(dtype=wp.vec3), bin_hi: wp.array(dtype=wp.vec3), max_copies: int,
                   run_refs: int):
    """The level's references into their nodes' bins, ``run_refs`` consecutive ones a thread (``bin_run``)."""
    tasks = level_counts[state[LEVEL]]
    if tasks == 0:
        return
    first = wp.tid() * run_refs
    bin_run(first, wp.min(first + run_refs, task.shape[0]), task, order, cell_at, ref_lo, ref_hi, task_cell_lo,
            task_cell_hi, ref_weight, bin_count, bin_weight, bin_lo, bin_hi,
            bin_copy_base(wp.tid(), tasks, bin_count.shape[0], max_copies))


@wp.kernel
def bin_each_reference(level_counts: wp.array(dtype=int), state: wp.array(dtype=int), task: wp.array(dtype=int),
                       order: wp.array(dtype=int), cell_at: wp.array(dtype=int),
                       ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                       task_cell_lo: wp.array(dtype=wp.vec3i), task_cell_hi: wp.array(dtype=wp.vec3i),
                       ref_weight: wp.array(dtype=int), bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int),
                       bin_lo: wp.array(dtype=wp.vec3), bin_hi: wp.array(dtype=wp.vec3), max_copies: int,
                       aggregated: int):
    """The level's references into their nodes' bins, one a thread (BIN_RUN_REFS 1), each warp's into its
    copy of them (``BIN_COPIES``), the warp's adds to one bin ``aggregated`` or not (``LEVEL_DIRECT_BINS``)."""
    pos = wp.tid()
    t = task[pos]
    tasks = level_counts[state[LEVEL]]
    if t == NO_TASK or tasks == 0:
        return
    bin_reference(bin_copy_base(pos, tasks, bin_count.shape[0], max_copies) + t, order[pos], cell_at[pos], ref_lo,
                  ref_hi, task_cell_lo[t], task_cell_hi[t], ref_weight, aggregated != 0, bin_count, bin_weight,
                  bin_lo, bin_hi)


@wp.kernel
def choose_splits(level_counts: wp.array(dtype=int), state: wp.array(dtype=int), threads: int,
                  task_node: wp.array(dtype=int),
                  task_first: wp.array(dtype=int), task_last: wp.array(dtype=int),
                  task_cell_lo: wp.array(dtype=wp.vec3i), task_cell_hi: wp.array(dtype=wp.vec3i),
                  bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3),
                  bin_hi: wp.array(dtype=wp.vec3), max_leaf_size: int, children: wp.array2d(dtype=int),
                  node_parent: wp.array(dtype=int),
                  node_counter: wp.array(dtype=int), split_axis: wp.array(dtype=int),
                  split_bin: wp.array(dtype=int), split_left: wp.array(dtype=int), child_task: wp.array2d(dtype=int),
                  cursor: wp.array(dtype=int), next_node: wp.array(dtype=int), next_first: wp.array(dtype=int),
                  next_last: wp.array(dtype=int), next_cell_lo: wp.array(dtype=wp.vec3i),
                  next_cell_hi: wp.array(dtype=wp.vec3i), small: SmallTasks, small_task_refs: int,
                  axis_cost: wp.array(dtype=float), axis_bin: wp.array(dtype=int), axis_left: wp.array(dtype=int)):
    level = state[LEVEL]
    for t in range(wp.tid(), level_counts[level], threads):
        choose_split_unrolled(t, task_node, task_first, task_last, task_cell_lo, task_cell_hi, bin_count, bin_weight,
                              bin_lo, bin_hi, max_leaf_size, children, node_parent, node_counter, split_axis,
                              split_bin, split_left, child_task, cursor, level_counts, level + 1, next_node,
                              next_first, next_last, next_cell_lo, next_cell_hi, small, small_task_refs, axis_cost,
                              axis_bin, axis_left)


@wp.func
def move_run(start: int, stop: int, key: int, order: wp.array(dtype=int), cell_at: wp.array(dtype=int),
             task_first: wp.array(dtype=int), split_left: wp.array(dtype=int), child_task: wp.array2d(dtype=int),
             cursor: wp.array(dtype=int), out_task: wp.array(dtype=int), out_order: wp.array(dtype=int),
             out_cell: wp.array(dtype=int)):
    """The references at [start, stop), all bound for cursor ``key``, into consecutive places of that child."""
    if key == NO_TASK_RUN:
        for pos in range(start, stop):
            out_order[pos] = order[pos]
            out_task[pos] = NO_TASK
            out_cell[pos] = cell_at[pos]
        return
    t = key >> 1
    side = key & 1
    dest = task_first[t] + aggregated_reserve(cursor, key, stop - start) + side * split_left[t]
    child = child_task[t, side]
    for i in range(stop - start):
        out_order[dest + i] = order[start + i]
        out_task[dest + i] = child
        out_cell[dest + i] = cell_at[start + i]


@wp.func
def partition_run(first: int, end: int, task: wp.array(dtype=int), order: wp.array(dtype=int),
                  cell_at: wp.array(dtype=int), task_first: wp.array(dtype=int),
                  task_cell_lo: wp.array(dtype=wp.vec3i), task_cell_hi: wp.array(dtype=wp.vec3i),
                  split_axis: wp.array(dtype=int), split_bin: wp.array(dtype=int), split_left: wp.array(dtype=int),
                  child_task: wp.array2d(dtype=int), cursor: wp.array(dtype=int), out_task: wp.array(dtype=int),
                  out_order: wp.array(dtype=int), out_cell: wp.array(dtype=int)):
    """The references at positions [first, end) into their children's ranges of the other buffer, each run
    bound for one child with one reservation, in order (``partition_reference`` one by one: the same places
    where threads run in order, as on the CPU)."""
    run_key = int(NOT_A_RUN)
    run_start = first
    for pos in range(first, end + 1):  # (one past the end closes the last run)
        key = int(NOT_A_RUN)
        if pos < end:
            key = partition_key(pos, task, cell_at, task_first, task_cell_lo, task_cell_hi, split_axis, split_bin,
                                split_left)
        if key != run_key:
            if run_key != NOT_A_RUN:
                move_run(run_start, pos, run_key, order, cell_at, task_first, split_left, child_task, cursor,
                         out_task, out_order, out_cell)
            run_key = key
            run_start = pos


@wp.kernel
def partition_references(level_counts: wp.array(dtype=int), state: wp.array(dtype=int), task: wp.array(dtype=int),
                         order: wp.array(dtype=int), cell_at: wp.array(dtype=int),
                         task_first: wp.array(dtype=int), task_cell_lo: wp.array(dtype=wp.vec3i),
                         task_cell_hi: wp.array(dtype=wp.vec3i), split_axis: wp.array(dtype=int),
                         split_bin: wp.array(dtype=int), split_left: wp.array(dtype=int),
                         child_task: wp.array2d(dtype=int), cursor: wp.array(dtype=int),
                         out_task: wp.array(dtype=int), out_order: wp.array(dtype=int), out_cell: wp.array(dtype=int),
                         bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int),
                         bin_lo: wp.array(dtype=wp.vec3), bin_hi: wp.array(dtype=wp.vec3), max_copies: int,
                         run_refs: int):
    """The level's stable partition, ``run_refs`` consecutive references a thread (``partition_run``); and
    the next level's bins cleared (``partition_each_reference``)."""
    clear_level_bins(wp.tid(), (task.shape[0] + run_refs - 1) // run_refs, state[LEVEL] + 1, level_counts,
                     bin_count, bin_weight, bin_lo, bin_hi, max_copies)
    first = wp.tid() * run_refs
    end = wp.min(first + run_refs, task.shape[0])
    if level_counts[state[LEVEL]] == 0:  # an empty round (or after an overflow): copy across
        for pos in range(first, end):
            out_order[pos] = order[pos]
            out_task[pos] = task[pos]
            out_cell[pos] = cell_at[pos]
        return
    partition_run(first, end, task, order, cell_at, task_first, task_cell_lo, task_cell_hi, split_axis, split_bin,
                  split_left, child_task, cursor, out_task, out_order, out_cell)


@wp.kernel
def partition_each_reference(level_counts: wp.array(dtype=int), state: wp.array(dtype=int),
                             task: wp.array(dtype=int), order: wp.array(dtype=int), cell_at: wp.array(dtype=int),
                             task_first: wp.array(dtype=int), task_cell_lo: wp.array(dtype=wp.vec3i),
                             task_cell_hi: wp.array(dtype=wp.vec3i), split_axis: wp.array(dtype=int),
                             split_bin: wp.array(dtype=int), split_left: wp.array(dtype=int),
                             child_task: wp.array2d(dtype=int), cursor: wp.array(dtype=int),
                             out_task: wp.array(dtype=int), out_order: wp.array(dtype=int),
                             out_cell: wp.array(dtype=int), bin_count: wp.array(dtype=int),
                             bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3),
                             bin_hi: wp.array(dtype=wp.vec3), max_copies: int):
    """The level's stable partition, one reference a thread (PARTITION_RUN_REFS 1); and the next level's bins
    cleared, which the split choice before it has read its last: a round's launch fewer than a kernel of its
    own (its count is known since the split choice appended the next level's tasks)."""
    pos = wp.tid()
    clear_level_bins(pos, task.shape[0], state[LEVEL] + 1, level_counts, bin_count, bin_weight, bin_lo, bin_hi,
                     max_copies)
    if level_counts[state[LEVEL]] == 0:  # an empty round (or after an overflow): copy across
        out_order[pos] = order[pos]
        out_task[pos] = task[pos]
        out_cell[pos] = cell_at[pos]
        return
    partition_reference(pos, task, order, cell_at, task_first, task_cell_lo, task_cell_hi, split_axis, split_bin,
                        split_left, child_task, cursor, out_task, out_order, out_cell)


def level_loop_hierarchy(prim_lo: wp.array, prim_hi: wp.array, max_leaf_size: int, weights: wp.array,
                         small_task_refs: int, seed, root_tasks: int, counted: bool = False) -> GridSahHierarchy:
    """The level loop over R references from level 0's tasks, which ``seed(level, loop, small, node_counter,
    children, node_parent)`` writes (each reference's position, cell and task; level 0's tasks or their
    count at ``loop.level_counts[0]``; nodes and small tasks it made itself), returning its temporaries.
    ``root_tasks``: level 0's task count when the seed leaves it to the loop (1), else 0. ``node_counter``
    starts at 1 (node 0 is the root) unless the seed sets it. ``counted``: only the device knows how many of
    the R references exist (``grid_sah_hierarchy``'s ``count``), so the node count is not read back: the
    result keeps R - 1 node slots and the caller reads ``node_counter`` on the device."""
    device = prim_lo.device
    n = int(prim_lo.shape[0])
    unweighted = weights.shape[0] == 0
    capacity = level_task_capacity(n, small_task_refs)
    tasks = [task_level(capacity, n, device), task_level(capacity, n, device)]
    bins = level_bins(capacity, device, unweighted)
    # Filled so that a node never split or never created reads as such (a build cut short by its level
    # budget raises before anything reads it).
    children = wp.full((n - 1, 2), -1, dtype=int, device=device)
    node_parent = wp.full(n - 1, NO_PARENT, dtype=int, device=device)
    node_counter = wp.full(1, 1, dtype=int, device=device)  # a device fill, not a copy from host memory (capturable)
    loop = LevelLoop(device, MAX_LEVELS, "build_grid_sah", root_tasks=root_tasks)
    level_counts = loop.level_counts
    small = small_tasks(n, device)
    small.count.zero_()
    seed_temporaries = seed(tasks[0], loop, small, node_counter, children, node_parent)
    # Per-task launches are of a fixed size and walk their level's tasks grid-stride, the count read on the
    # device. The CPU backend runs threads one after another: one thread walks a level's tasks there.
    threads = 1 if device.is_cpu else min(capacity * 3 * MAX_BINS, LEVEL_LAUNCH_THREADS)
    # The split choice takes one thread a task: as many as a level can hold, not one a bin (HLBVH2's top
    # levels over 2^15 cluster slots: 3,641 threads a level instead of 174,768).
    split_threads = 1 if device.is_cpu else min(capacity, LEVEL_LAUNCH_THREADS)

    def two_levels():
        """Rounds from buffers 0 to 1 and back, so the order ends in buffer 0 (a round over an empty level
        copies it across)."""
        for src in range(2):
            dst = 1 - src
            cur, nxt = tasks[src], tasks[dst]
            bin_inputs = [level_counts, loop.state, cur.task, cur.order, cur.cell, prim_lo, prim_hi, cur.cell_lo,
                          cur.cell_hi, weights, bins.count, bins.weight, bins.lo, bins.hi, BIN_COPIES]
            if BIN_RUN_REFS == 1:
                wp.launch(bin_each_reference, dim=n, device=device,
                          inputs=bin_inputs + [int(not LEVEL_DIRECT_BINS)])
            else:
                wp.launch(bin_references, dim=(n + BIN_RUN_REFS - 1) // BIN_RUN_REFS, device=device,
                          inputs=bin_inputs + [BIN_RUN_REFS])
            if BIN_COPIES > 1:
                wp.launch(merge_bin_copies, dim=threads, device=device,
                          inputs=[level_counts, loop.state, threads, int(not unweighted), bins.count,
                                  bins.weight, bins.lo, bins.hi, BIN_COPIES])
            wp.launch(choose_splits, dim=split_threads, device=device,
                      inputs=[level_counts, loop.state, split_threads, cur.node, cur.first, cur.last, cur.cell_lo,
                              cur.cell_hi, bins.count, bins.weight, bins.lo, bins.hi, max_leaf_size, children,
                              node_parent, node_counter, cur.split_axis, cur.split_bin, cur.split_left,
                              cur.child_task, cur.cursor, nxt.node, nxt.first, nxt.last, nxt.cell_lo, nxt.cell_hi,
                              small, small_task_refs, bins.axis_cost, bins.axis_bin, bins.axis_left])
            partition_inputs = [level_counts, loop.state, cur.task, cur.order, cur.cell, cur.first, cur.cell_lo,
                                cur.cell_hi, cur.split_axis, cur.split_bin, cur.split_left, cur.child_task,
                                cur.cursor, nxt.task, nxt.order, nxt.cell, bins.count, bins.weight, bins.lo,
                                bins.hi, BIN_COPIES]
            if PARTITION_RUN_REFS == 1:
                wp.launch(partition_each_reference, dim=n, device=device, inputs=partition_inputs)
            else:
                wp.launch(partition_references, dim=(n + PARTITION_RUN_REFS - 1) // PARTITION_RUN_REFS,
                          device=device, inputs=partition_inputs + [PARTITION_RUN_REFS])
            loop.advance()

    wp.launch(clear_bins, dim=threads, device=device,
              inputs=[level_counts, loop.state, threads, bins.count, bins.weight, bins.lo, bins.hi, BIN_COPIES])
    loop.run(two_levels, modules=[__name__])
    final_order = tasks[0].order
    build_small_nodes(small, small_builder_threads(device, n, max_leaf_size), final_order, tasks[0].cell, prim_lo,
                      prim_hi, weights, max_leaf_size, children, node_parent, node_counter, small_task_refs)
    # One primitive per leaf: a binary tree over n leaves has n - 1 nodes (no read-back needed).
    node_count = n - 1 if max_leaf_size == 1 or counted else int(node_counter.numpy()[0])
    if n > MAX_LEVELS:
        loop.check()
    temporary = buffer_bytes(*seed_temporaries, small, loop.level_counts, node_counter, tasks[1].order,
                             *struct_arrays(tasks[0], exclude=("order",)), *struct_arrays(tasks[1], exclude=("order",)),
                             *bin_arrays(bins))
    if node_count < n - 1:  # fewer nodes with bigger leaves: give the rest back
        children = wp.clone(children[:node_count])
        node_parent = wp.clone(node_parent[:node_count])
    return GridSahHierarchy(children, final_order, node_parent, node_count, temporary, node_counter)
