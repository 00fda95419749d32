"""Grid-based binned SAH (after Garanzha, Premoze, Bely and Galaktionov, "Grid-based SAH BVH construction
on a GPU", CGI 2011), optionally over split triangle references (``triangle_split``).

A uniform grid of ``GRID_CELLS`` cells per axis spans the centroid bounds; every reference is assigned to
its centroid's cell once. A node owns a box of grid cells; its candidate splits are the cell planes
inside it, grouped into at most ``MAX_BINS`` bins per axis, so each node costs a bounded amount of work
per reference and the tree is built breadth first, one level per round of launches:
  clear bins → bin references (atomics into their node's bins) → choose splits (SAH sweep per node and
  axis) → partition references (atomic cursors per child) into the other buffer, where references
  already in leaves are copied to the same places.
A node whose references share one bin on every axis is split at its middle reference (any partition is
valid). References that reach a leaf are final; the rounds repeat while nodes remain, driven on the device
(``level_loop``: one CUDA graph for the whole loop where the driver allows).
"""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from ..intrinsics import (aggregated_bin_add, aggregated_grow_box, aggregated_increment, aggregated_reserve,
                          block_barrier, device_clock, direct_bin_add, direct_grow_box)
from .level_loop import LEVEL, LevelLoop
from .layout import NO_PARENT, Bvh2, buffer_bytes, check_build_inputs, encode_leaf, half_area, struct_arrays
from .lbvh import build_lbvh, centroid_bounds
from .refit import refit_bottom_up
from .scratch import scratch_for

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile

CELL_BITS = 10
GRID_CELLS = 1 << CELL_BITS  # cells per axis
MAX_BINS = 16
NO_TASK = -1
BIG = 1.0e30
# A level per tree depth. A build over at most this many references cannot run out of levels (each level
# shrinks the largest node), so it needs no check on the host; a larger one checks once at its end.
MAX_LEVELS = 1 << 16
LEVEL_LAUNCH_THREADS = 1 << 18  # fixed size of the per-task launches (grid-stride beyond it)
# A node of at most this many references is built by one thread, depth first, with the same bins, sweep and
# (stable) partition as the levels: the deep levels of few references each no longer cost a round of
# launches over every reference. A build may hand over smaller nodes only (``small_task_refs``): one
# thread's chain of splits is the build's longest path, and over a few thousand clusters (HLBVH2's top
# levels) nothing else runs beside it.
SMALL_TASK_REFS = 32  # the most a build may hand over (the one-thread builder's scratch is sized for it)
# The hand-over grid SAH builds with: on the H100 (session 8, same run) 8 references beat 4, 16 and 32 on the
# dragon (9.39 ms against 10.59 / 10.40 / 12.01) and on grid12m (87.3 against 95.1 / 97.3 / 94.1), same trees.
GRID_SMALL_TASK_REFS = 8
CLUSTER_SMALL_TASK_REFS = 8
TASK_BINS = 3 * MAX_BINS  # one node's bins: MAX_BINS per axis
BinCosts = wp.types.vector(length=MAX_BINS, dtype=float)  # one axis's left-side costs, in the sweeping thread
# Builds over at most this many references (HLBVH2's clusters: 2^15 at most) run as one block of
# ONE_BLOCK_THREADS threads in one launch (``build_in_one_block``), compiled for blocks of up to
# ONE_BLOCK_MAX_THREADS. The block is latency-bound (Nsight Compute, session 7: 0.16 eligible warps per
# scheduler at 256 threads), so the widest block wins: HLBVH2 on the dragon 3.94 ms wall with 1024
# threads, 4.31 with 512, 5.49 with 256 (H100, same run).
ONE_BLOCK_REFS = 1 << 15
# Standalone builds of at most this many references take the one-block build by default (at most
# ONE_BLOCK_REFS): one SM against the whole GPU's level loop, which costs a graph capture and launches; where
# they break even is for the GPU sweep to say (bench.sweep_small_tasks --one-block-sizes).
ONE_BLOCK_AUTO_REFS = ONE_BLOCK_REFS
ONE_BLOCK_THREADS = 1024
ONE_BLOCK_MAX_THREADS = 1024  # the kernel's launch bounds: registers kept low enough for a block this wide
# Threads of the one-thread builder's launch per SM. Its bins are indexed by data (each thread its own bin),
# so local-memory accesses do not coalesce: fewer threads whose 2.5 KB stay in L1 may beat full occupancy
# that spills to L2. 2048 (every thread the SM can hold) until the GPU sweep (bench.sweep_small_tasks
# --small-threads) says otherwise.
SMALL_BUILDER_THREADS_PER_SM = 2048
# Small nodes of at most this many references take the sweep over their references sorted by bin
# (``sweep_sorted_node``, the same splits bit for bit) instead of their bins; 0: bins everywhere. Read at
# launch. On the CPU backend (this 2-core machine, noisy; runs paired in one process, BENCHMARKS.md):
# grid_sah faster in 9 of 10 pairs, same trees. Not yet timed on a GPU (written after session 7's last
# window): the first thing to time there (bench.sweep_small_tasks --sorted-node-refs 0,8).
SORTED_NODE_REFS = 8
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
SORTED_NODE_REFS_MAX = 8  # its scratch is the bins': positions and bins both in ``count`` (3 MAX_BINS slots)
SMALL_STACK = SMALL_TASK_REFS // 2  # pending nodes of a small node: disjoint, of two references or more
# Where every small node is swept sorted (hand-over <= SORTED_NODE_REFS: the defaults, 8 and 8), the
# one-thread builder runs with scratch for that many references only (``build_sorted_small_subtrees``): 512
# bytes a thread instead of 2.4 KB. Warp zero-fills a kernel's local arrays when they are made, so the whole
# scratch is written whatever a node uses: at 2048 threads an SM the general one is 650 MB over the H100's
# SMs against a 50 MB L2 (grid12m's small nodes took 16.0 of 82.8 kernel ms, session 8). Read at launch. Not
# yet timed on a GPU (bench.sweep_small_tasks --fitted-small-scratch 0,1).
FITTED_SMALL_SCRATCH = True
SORTED_SMALL_STACK = SORTED_NODE_REFS_MAX // 2
SORTED_SWEEP_SLOTS = 2 * SORTED_NODE_REFS_MAX  # ``sweep_sorted_node``'s bins, then positions, in ``count``
CELL_MASK = (1 << CELL_BITS) - 1


@wp.struct
class SmallTasks:
    """Nodes of at most SMALL_TASK_REFS references, left to one thread each after the level loop."""

    count: wp.array(dtype=int)  # [1]
    node: wp.array(dtype=int)
    first: wp.array(dtype=int)
    last: wp.array(dtype=int)
    cell_lo: wp.array(dtype=wp.vec3i)
    cell_hi: wp.array(dtype=wp.vec3i)


@wp.func
def pack_cell(c: wp.vec3i) -> int:
    """A grid cell (each coordinate below GRID_CELLS = 2^10) in one int: the one-thread builder's references
    keep a third of the local memory."""
    return c[0] | (c[1] << CELL_BITS) | (c[2] << (2 * CELL_BITS))


@wp.func
def unpack_cell(p: int) -> wp.vec3i:
    return wp.vec3i(p & CELL_MASK, (p >> CELL_BITS) & CELL_MASK, p >> (2 * CELL_BITS))


@wp.func
def cell_on_axis(p: int, axis: int) -> int:
    return (p >> (CELL_BITS * axis)) & CELL_MASK


@wp.func
def centroid_cell(c: wp.vec3, lo: wp.vec3, hi: wp.vec3) -> wp.vec3i:
    """The grid cell of centroid c: GRID_CELLS a axis over the centroid bounds [lo, hi]."""
    extent = hi - lo
    cell = wp.vec3i(0, 0, 0)
    for k in range(3):
        if extent[k] > 0.0:
            cell[k] = wp.clamp(int((c[k] - lo[k]) / extent[k] * float(GRID_CELLS)), 0, GRID_CELLS - 1)
    return cell


@wp.func
def assign_cell(i: int, ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3), lo: wp.vec3, hi: wp.vec3,
                cell_at: wp.array(dtype=int), order: wp.array(dtype=int), task: wp.array(dtype=int)):
    """Reference i's grid cell in the centroid bounds [lo, hi] (packed); it starts in the root task, in
    place. Cells travel with their references through the partitions, so the levels read them in order."""
    cell_at[i] = pack_cell(centroid_cell(0.5 * (ref_lo[i] + ref_hi[i]), lo, hi))
    order[i] = i
    task[i] = 0


@wp.kernel
def assign_cells(ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                 centroid_lo: wp.array(dtype=wp.vec3), centroid_hi: wp.array(dtype=wp.vec3),
                 cell_at: wp.array(dtype=int), order: wp.array(dtype=int), task: wp.array(dtype=int)):
    assign_cell(wp.tid(), ref_lo, ref_hi, centroid_lo[0], centroid_hi[0], cell_at, order, task)


@wp.kernel
def counted_centroid_bounds(ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                            ref_count: wp.array(dtype=int), centroid_lo: wp.array(dtype=wp.vec3),
                            centroid_hi: wp.array(dtype=wp.vec3)):
    """The centroid bounds of the first ``ref_count[0]`` references (the box starts empty: BIG, -BIG)."""
    i = wp.tid()
    if i >= ref_count[0]:
        return
    c = 0.5 * (ref_lo[i] + ref_hi[i])
    aggregated_grow_box(centroid_lo, centroid_hi, 0, c, c)


@wp.kernel
def assign_counted_cells(ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                         ref_count: wp.array(dtype=int), centroid_lo: wp.array(dtype=wp.vec3),
                         centroid_hi: wp.array(dtype=wp.vec3), cell_at: wp.array(dtype=int),
                         order: wp.array(dtype=int), task: wp.array(dtype=int)):
    """``assign_cells`` for the first ``ref_count[0]`` references; those beyond it are in no task (every
    round copies them across, in place)."""
    i = wp.tid()
    if i < ref_count[0]:
        assign_cell(i, ref_lo, ref_hi, centroid_lo[0], centroid_hi[0], cell_at, order, task)
    else:
        cell_at[i] = 0
        order[i] = i
        task[i] = NO_TASK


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


@wp.func
def bin_of(cell: int, cell_lo: int, cell_hi: int) -> int:
    span = cell_hi - cell_lo + 1
    bins = wp.min(span, MAX_BINS)
    return (cell - cell_lo) * bins / span


@wp.func
def clear_bin(i: int, bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3),
              bin_hi: wp.array(dtype=wp.vec3)):
    bin_count[i] = 0
    bin_weight[i] = 0
    bin_lo[i] = wp.vec3(BIG)
    bin_hi[i] = wp.vec3(-BIG)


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


@wp.func
def bin_copies(level_tasks: int, bin_slots: int, max_copies: int) -> int:
    """Copies of the bins for a level of ``level_tasks`` nodes (``bin_slots``: the bin arrays' length)."""
    if level_tasks <= 0 or max_copies <= 1:
        return 1
    per_copy = level_tasks * 3 * MAX_BINS
    return wp.max(1, wp.min(max_copies, wp.min(BIN_COPY_SLOTS // per_copy, bin_slots // per_copy)))


@wp.kernel
def clear_bins(level_counts: wp.array(dtype=int), state: wp.array(dtype=int), threads: int,
               bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3),
               bin_hi: wp.array(dtype=wp.vec3), max_copies: int):
    tasks = level_counts[state[LEVEL]]
    copies = bin_copies(tasks, bin_count.shape[0], max_copies)
    for i in range(wp.tid(), copies * tasks * 3 * MAX_BINS, threads):
        clear_bin(i, bin_count, bin_weight, bin_lo, bin_hi)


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


# References one thread of the level loop bins, consecutive in the level's order: a node's references
# lie together and, within it, mostly in the partition's (spatially coherent) order, so runs of them share
# a bin on an axis, and a run is added to its bin once. On grid12m the H100 spent 46.7 of 82.8 kernel ms
# binning (session 8), the top levels' few hundred bins taking every reference. 1: one reference a thread, by
# its own kernel (``bin_each_reference``, no run registers). The H200 (session 9, same run) said 1: dragon
# 11.2-12.4 ms with 1, 14.0-14.3 with 8, 24.2 with 32; grid12m within noise (94-100 ms either way).
BIN_RUN_REFS = 1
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


@wp.func
def bin_reference(t: int, r: int, cell: int, ref_lo: wp.array(dtype=wp.vec3),
                  ref_hi: wp.array(dtype=wp.vec3), cl: wp.vec3i, ch: wp.vec3i, ref_weight: wp.array(dtype=int),
                  aggregated: bool, bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int),
                  bin_lo: wp.array(dtype=wp.vec3), bin_hi: wp.array(dtype=wp.vec3)):
    """Add reference r to task t's bins (3 axes x MAX_BINS slots from (3 t) MAX_BINS). Unweighted builds
    pass no weights (empty ``ref_weight``) and the count array as ``bin_weight``."""
    weighted = ref_weight.shape[0] > 0
    weight = int(0)
    if weighted:
        weight = ref_weight[r]
    add_to_bins(t, cell, ref_lo[r], ref_hi[r], weight, cl, ch, weighted, aggregated, bin_count, bin_weight, bin_lo,
                bin_hi)


@wp.func
def add_to_bins(t: int, cell: int, lo: wp.vec3, hi: wp.vec3, weight: int, cl: wp.vec3i, ch: wp.vec3i,
                weighted: bool, aggregated: bool, bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int),
                bin_lo: wp.array(dtype=wp.vec3), bin_hi: wp.array(dtype=wp.vec3)):
    """A reference already read (its cell, box and weight; its task's cells) into task t's bins, the warp's
    adds to one bin ``aggregated`` or each thread's directly (``ONE_BLOCK_DIRECT_BINS``)."""
    for axis in range(3):
        slot = (t * 3 + axis) * MAX_BINS + bin_of(cell_on_axis(cell, axis), cl[axis], ch[axis])
        if aggregated:
            aggregated_bin_add(bin_count, bin_weight, slot, 1, weight, weighted)
            aggregated_grow_box(bin_lo, bin_hi, slot, lo, hi)
        else:
            direct_bin_add(bin_count, bin_weight, slot, 1, weight, weighted)
            direct_grow_box(bin_lo, bin_hi, slot, lo, hi)


@wp.func
def sweep_axis(base: int, bins: int, total: int, bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int),
               bin_lo: wp.array(dtype=wp.vec3), bin_hi: wp.array(dtype=wp.vec3), axis: int, best: float,
               best_axis: int, best_bin: int, best_left: int):
    """One axis of the SAH sweep over ``bins`` bins from ``base``: the best (cost, axis, bin, left count) so
    far, improved where a plane of this axis is cheaper. The left sides' costs stay in the thread
    (``BinCosts``): stored to global scratch between the loads, each bin's load waited for the store before it
    (the compiler cannot tell the arrays apart), some 90 dependent round trips to L2 a node."""
    left = BinCosts()
    lo = wp.vec3(BIG)
    hi = wp.vec3(-BIG)
    weight = int(0)
    for b in range(bins - 1):
        lo = wp.min(lo, bin_lo[base + b])
        hi = wp.max(hi, bin_hi[base + b])
        weight += bin_weight[base + b]
        left[b] = half_area(lo, hi) * float(weight)
    lo = wp.vec3(BIG)
    hi = wp.vec3(-BIG)
    count = int(0)
    weight = int(0)
    b = int(bins - 1)
    while b > 0:
        lo = wp.min(lo, bin_lo[base + b])
        hi = wp.max(hi, bin_hi[base + b])
        count += bin_count[base + b]
        weight += bin_weight[base + b]
        if count > 0 and count < total:
            cost = left[b - 1] + half_area(lo, hi) * float(weight)
            if cost < best:
                best = cost
                best_axis = axis
                best_bin = b - 1
                best_left = total - count
        b -= 1
    return best, best_axis, best_bin, best_left


@wp.func
def sweep_bins(t: int, first: int, last: int, cl: wp.vec3i, ch: wp.vec3i, bin_count: wp.array(dtype=int),
               bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3), bin_hi: wp.array(dtype=wp.vec3)):
    """SAH sweep over task t's bins: (axis, last bin of the left side, references on the left); axis -1
    when no plane separates the references (split at the middle reference)."""
    total = last - first + 1
    best = float(BIG)
    best_axis = int(-1)
    best_bin = int(0)
    best_left = int(total / 2)
    for axis in range(3):
        best, best_axis, best_bin, best_left = sweep_axis(
            (t * 3 + axis) * MAX_BINS, wp.min(ch[axis] - cl[axis] + 1, MAX_BINS), total, bin_count, bin_weight,
            bin_lo, bin_hi, axis, best, best_axis, best_bin, best_left)
    return best_axis, best_bin, best_left


@wp.func
def child_cells(cl: wp.vec3i, ch: wp.vec3i, best_axis: int, best_bin: int, side: int):
    """A child's box of grid cells: the parent's, cut at the split plane between best_bin and best_bin + 1."""
    lo_cells = cl
    hi_cells = ch
    if best_axis >= 0:
        span = ch[best_axis] - cl[best_axis] + 1
        bins = wp.min(span, MAX_BINS)
        plane = cl[best_axis] + ((best_bin + 1) * span + bins - 1) / bins
        if side == 0:
            hi_cells[best_axis] = plane - 1
        else:
            lo_cells[best_axis] = plane
    return lo_cells, hi_cells


@wp.func
def link_child(node: int, side: int, c_first: int, size: int, max_leaf_size: int, children: wp.array2d(dtype=int),
               node_parent: wp.array(dtype=int), node_counter: wp.array(dtype=int)) -> int:
    """Hang a child range under (node, side): a leaf when small enough (returns -1), else a new node (its id)."""
    if size <= max_leaf_size:
        children[node, side] = encode_leaf(c_first, size)
        return -1
    child = aggregated_increment(node_counter, 0)
    children[node, side] = child
    node_parent[child] = node * 2 + side
    return child


@wp.func
def link_reserved_child(node: int, side: int, c_first: int, size: int, max_leaf_size: int,
                        children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int), next_id: int):
    """``link_child`` with the new node's id taken from ids reserved beforehand (``next_id``, the next of
    them). Returns (child or -1, the next reserved id)."""
    if size <= max_leaf_size:
        children[node, side] = encode_leaf(c_first, size)
        return -1, next_id
    children[node, side] = next_id
    node_parent[next_id] = node * 2 + side
    return next_id, next_id + 1


@wp.func
def sweep_task_axis(k: int, task_first: wp.array(dtype=int), task_last: wp.array(dtype=int),
                    task_cell_lo: wp.array(dtype=wp.vec3i), task_cell_hi: wp.array(dtype=wp.vec3i),
                    bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3),
                    bin_hi: wp.array(dtype=wp.vec3), axis_cost: wp.array(dtype=float), axis_bin: wp.array(dtype=int),
                    axis_left: wp.array(dtype=int)):
    """One axis of one task's sweep (k = 3 task + axis), for the one block's levels: three threads per node
    instead of one walking its three axes in turn. Its best (cost BIG when no plane of this axis separates the
    references) goes to slot k for ``choose_split`` to combine."""
    t = k / 3
    axis = k - 3 * t
    first = task_first[t]
    total = task_last[t] - first + 1
    cl = task_cell_lo[t]
    ch = task_cell_hi[t]
    best, best_axis, best_bin, best_left = sweep_axis(
        (t * 3 + axis) * MAX_BINS, wp.min(ch[axis] - cl[axis] + 1, MAX_BINS), total, bin_count, bin_weight, bin_lo,
        bin_hi, axis, float(BIG), int(-1), int(0), int(total / 2))
    axis_cost[k] = best
    axis_bin[k] = best_bin
    axis_left[k] = best_left


@wp.func
def queue_node(node: int, first: int, last: int, cl: wp.vec3i, ch: wp.vec3i, small_task_refs: int,
               level_counts: wp.array(dtype=int), level: int, task_node: wp.array(dtype=int),
               task_first: wp.array(dtype=int), task_last: wp.array(dtype=int),
               task_cell_lo: wp.array(dtype=wp.vec3i), task_cell_hi: wp.array(dtype=wp.vec3i),
               small: SmallTasks) -> int:
    """Where node (references [first, last], cells [cl, ch]) is built: a small node for one thread, when it
    has at most ``small_task_refs`` references (returns NO_TASK: its references are final after this level's
    partition), else a task of ``level`` (returns its slot)."""
    if last - first + 1 <= small_task_refs:
        k = aggregated_increment(small.count, 0)
        small.node[k] = node
        small.first[k] = first
        small.last[k] = last
        small.cell_lo[k] = cl
        small.cell_hi[k] = ch
        return NO_TASK
    slot = aggregated_increment(level_counts, level)
    task_node[slot] = node
    task_first[slot] = first
    task_last[slot] = last
    task_cell_lo[slot] = cl
    task_cell_hi[slot] = ch
    return slot


@wp.func
def choose_split(t: int, task_node: wp.array(dtype=int), task_first: wp.array(dtype=int), task_last: wp.array(dtype=int),
                  task_cell_lo: wp.array(dtype=wp.vec3i), task_cell_hi: wp.array(dtype=wp.vec3i),
                  bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3),
                  bin_hi: wp.array(dtype=wp.vec3), max_leaf_size: int, children: wp.array2d(dtype=int),
                  node_parent: wp.array(dtype=int),
                  node_counter: wp.array(dtype=int), split_axis: wp.array(dtype=int),
                  split_bin: wp.array(dtype=int), split_left: wp.array(dtype=int), child_task: wp.array2d(dtype=int),
                  cursor: wp.array(dtype=int), level_counts: wp.array(dtype=int), next_level: int,
                  next_node: wp.array(dtype=int), next_first: wp.array(dtype=int),
                  next_last: wp.array(dtype=int), next_cell_lo: wp.array(dtype=wp.vec3i),
                  next_cell_hi: wp.array(dtype=wp.vec3i), small: SmallTasks, small_task_refs: int,
                  axis_cost: wp.array(dtype=float), axis_bin: wp.array(dtype=int), axis_left: wp.array(dtype=int)):
    """SAH sweep over one node's bins; writes its split, its children and the next level's tasks (children
    of at most ``small_task_refs`` references go to ``small`` instead, built later by one thread each).
    With ``axis_cost`` (not empty) the three axes were swept already, one thread each (``sweep_task_axis``):
    their bests are combined as ``sweep_bins`` would have found them."""
    cursor[2 * t] = 0
    cursor[2 * t + 1] = 0
    first = task_first[t]
    last = task_last[t]
    cl = task_cell_lo[t]
    ch = task_cell_hi[t]
    best_axis = int(-1)
    best_bin = int(0)
    best_left = int((last - first + 1) / 2)
    if axis_cost.shape[0] > 0:
        best = float(BIG)
        for axis in range(3):  # in axis order, a later one only when strictly cheaper: sweep_bins' ties
            if axis_cost[3 * t + axis] < best:
                best = axis_cost[3 * t + axis]
                best_axis = axis
                best_bin = axis_bin[3 * t + axis]
                best_left = axis_left[3 * t + axis]
    else:
        best_axis, best_bin, best_left = sweep_bins(t, first, last, cl, ch, bin_count, bin_weight, bin_lo, bin_hi)
    split_axis[t] = best_axis
    split_bin[t] = best_bin
    split_left[t] = best_left
    node = task_node[t]
    for side in range(2):
        c_first = wp.where(side == 0, first, first + best_left)
        c_last = wp.where(side == 0, first + best_left - 1, last)
        size = c_last - c_first + 1
        child = link_child(node, side, c_first, size, max_leaf_size, children, node_parent,
                           node_counter)
        child_task[t, side] = NO_TASK
        if child >= 0:
            lo_cells, hi_cells = child_cells(cl, ch, best_axis, best_bin, side)
            child_task[t, side] = queue_node(child, c_first, c_last, lo_cells, hi_cells, small_task_refs,
                                             level_counts, next_level, next_node, next_first, next_last,
                                             next_cell_lo, next_cell_hi, small)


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
        choose_split(t, task_node, task_first, task_last, task_cell_lo, task_cell_hi, bin_count, bin_weight, bin_lo,
                     bin_hi, max_leaf_size, children, node_parent, node_counter, split_axis,
                     split_bin, split_left, child_task, cursor, level_counts, level + 1, next_node, next_first,
                     next_last, next_cell_lo, next_cell_hi, small, small_task_refs, axis_cost, axis_bin, axis_left)


# References one thread of the level loop moves into their children, consecutive in the level's order: a
# run of them bound for the same child takes its places with one reservation (in order, so the partition
# stays stable where threads run in order, as on the CPU), instead of one cursor increment each, which at
# the top levels every reference made on the same two cursors (partition: 9.0 of grid12m's 82.8 kernel ms
# on the H100, session 8). 1: one reference a thread, by its own kernel (``partition_each_reference``). The
# H200 (session 9, same run): dragon 13.0-14.3 ms with 1, 13.5-15.1 with 8; grid12m 93.7 against 93.0.
PARTITION_RUN_REFS = 1
NOT_A_RUN = -1
NO_TASK_RUN = -2  # a run of references in no task (finished, or in a small node built later): they stay put


@wp.func
def partition_key(pos: int, task: wp.array(dtype=int), cell_at: wp.array(dtype=int), task_first: wp.array(dtype=int),
                  task_cell_lo: wp.array(dtype=wp.vec3i), task_cell_hi: wp.array(dtype=wp.vec3i),
                  split_axis: wp.array(dtype=int), split_bin: wp.array(dtype=int),
                  split_left: wp.array(dtype=int)) -> int:
    """Where the reference at ``pos`` goes: its task's cursor 2 t + side, or NO_TASK_RUN."""
    t = task[pos]
    if t == NO_TASK:
        return NO_TASK_RUN
    axis = split_axis[t]
    side = int(0)
    if axis < 0:
        if pos - task_first[t] >= split_left[t]:
            side = 1
    else:
        if bin_of(cell_on_axis(cell_at[pos], axis), task_cell_lo[t][axis], task_cell_hi[t][axis]) > split_bin[t]:
            side = 1
    return 2 * t + side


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
def partition_reference(pos: int, task: wp.array(dtype=int), order: wp.array(dtype=int),
                        cell_at: wp.array(dtype=int), task_first: wp.array(dtype=int),
                        task_cell_lo: wp.array(dtype=wp.vec3i), task_cell_hi: wp.array(dtype=wp.vec3i),
                        split_axis: wp.array(dtype=int), split_bin: wp.array(dtype=int),
                        split_left: wp.array(dtype=int), child_task: wp.array2d(dtype=int),
                        cursor: wp.array(dtype=int), out_task: wp.array(dtype=int), out_order: wp.array(dtype=int),
                        out_cell: wp.array(dtype=int)):
    """Move the reference at ``pos`` (and its cell) to its child's range in the other buffer (or across, when
    it is in a leaf or a small node built later): the one block's partition, one reference a thread."""
    key = partition_key(pos, task, cell_at, task_first, task_cell_lo, task_cell_hi, split_axis, split_bin,
                        split_left)
    if key == NO_TASK_RUN:
        out_order[pos] = order[pos]
        out_task[pos] = NO_TASK
        out_cell[pos] = cell_at[pos]
        return
    t = key >> 1
    side = key & 1
    dest = task_first[t] + aggregated_increment(cursor, key) + side * split_left[t]
    out_order[dest] = order[pos]
    out_task[dest] = child_task[t, side]
    out_cell[dest] = cell_at[pos]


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
                         run_refs: int):
    """The level's stable partition, ``run_refs`` consecutive references a thread (``partition_run``)."""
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
                             out_cell: wp.array(dtype=int)):
    """The level's stable partition, one reference a thread (PARTITION_RUN_REFS 1)."""
    pos = wp.tid()
    if level_counts[state[LEVEL]] == 0:  # an empty round (or after an overflow): copy across
        out_order[pos] = order[pos]
        out_task[pos] = task[pos]
        out_cell[pos] = cell_at[pos]
        return
    partition_reference(pos, task, order, cell_at, task_first, task_cell_lo, task_cell_hi, split_axis, split_bin,
                        split_left, child_task, cursor, out_task, out_order, out_cell)


@wp.func
def small_ref_scratch():
    """A small node's references, their packed cells and the partition's spill buffer (thread-local)."""
    return (wp.zeros(shape=SMALL_TASK_REFS, dtype=int), wp.zeros(shape=SMALL_TASK_REFS, dtype=int),
            wp.zeros(shape=SMALL_TASK_REFS, dtype=int), wp.zeros(shape=SMALL_TASK_REFS, dtype=int))


@wp.func
def small_bin_scratch():
    """One node's bins, MAX_BINS per axis (thread-local)."""
    return (wp.zeros(shape=TASK_BINS, dtype=int), wp.zeros(shape=TASK_BINS, dtype=int),
            wp.zeros(shape=TASK_BINS, dtype=wp.vec3), wp.zeros(shape=TASK_BINS, dtype=wp.vec3),
            wp.zeros(shape=TASK_BINS, dtype=float))


@wp.func
def sorted_small_scratch():
    """``small_ref_scratch`` and ``small_bin_scratch`` for nodes of at most SORTED_NODE_REFS_MAX references,
    all swept sorted (``sweep_sorted_node`` reads 2 SORTED_NODE_REFS_MAX slots of ``count``, as many
    references' boxes, weights and left costs)."""
    return (wp.zeros(shape=SORTED_NODE_REFS_MAX, dtype=int), wp.zeros(shape=SORTED_NODE_REFS_MAX, dtype=int),
            wp.zeros(shape=SORTED_NODE_REFS_MAX, dtype=int), wp.zeros(shape=SORTED_NODE_REFS_MAX, dtype=int),
            wp.zeros(shape=SORTED_SWEEP_SLOTS, dtype=int), wp.zeros(shape=SORTED_NODE_REFS_MAX, dtype=int),
            wp.zeros(shape=SORTED_NODE_REFS_MAX, dtype=wp.vec3), wp.zeros(shape=SORTED_NODE_REFS_MAX, dtype=wp.vec3),
            wp.zeros(shape=SORTED_NODE_REFS_MAX, dtype=float))


@wp.func
def sorted_small_stack_scratch():
    """The depth-first stack of a node of at most SORTED_NODE_REFS_MAX references."""
    return (wp.zeros(shape=SORTED_SMALL_STACK, dtype=int), wp.zeros(shape=SORTED_SMALL_STACK, dtype=int),
            wp.zeros(shape=SORTED_SMALL_STACK, dtype=int), wp.zeros(shape=SORTED_SMALL_STACK, dtype=int))


@wp.func
def small_stack_scratch():
    """The depth-first stack of a small node's pending nodes (thread-local)."""
    return (wp.zeros(shape=SMALL_STACK, dtype=int), wp.zeros(shape=SMALL_STACK, dtype=int),
            wp.zeros(shape=SMALL_STACK, dtype=int), wp.zeros(shape=SMALL_STACK, dtype=int))


@wp.func
def sweep_sorted_node(first: int, last: int, cl: wp.vec3i, ch: wp.vec3i, refs: wp.array(dtype=int),
                      ref_cell: wp.array(dtype=int), ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                      ref_weight: wp.array(dtype=int), count: wp.array(dtype=int), weight: wp.array(dtype=int),
                      lo: wp.array(dtype=wp.vec3), hi: wp.array(dtype=wp.vec3), left_cost: wp.array(dtype=float)):
    """The binned SAH sweep of a node of at most SORTED_NODE_REFS_MAX references, without bins: per axis
    the references sorted by bin, the candidate planes only where the bin changes between neighbours. It
    returns what ``sweep_axis`` over the node's bins returns, bit for bit: a plane between two occupied bins
    splits the same references whichever empty bins lie between, the sweep keeps the highest of equal-cost
    planes (it runs downwards and takes only a strictly lower cost), and unions and integer weights do not
    depend on the order they are summed in. Where the bins cost a clear and a sweep of 3 x MAX_BINS slots
    whatever the node's size, this costs a few operations per reference. Scratch: the bin builder's own
    (``lo``, ``hi``: the references' boxes; ``weight``: theirs; ``count``: the sorted bins, then the sorted
    positions from SORTED_NODE_REFS_MAX; ``left_cost``: per sorted position)."""
    weighted = ref_weight.shape[0] > 0
    total = last - first + 1
    for i in range(total):
        r = refs[first + i]
        lo[i] = ref_lo[r]
        hi[i] = ref_hi[r]
        if weighted:
            weight[i] = ref_weight[r]
        else:
            weight[i] = 1
    best = float(BIG)
    best_axis = int(-1)
    best_bin = int(0)
    best_left = int(total / 2)
    for axis in range(3):
        for i in range(total):  # insertion sort of the positions by bin (stable)
            k = bin_of(cell_on_axis(ref_cell[first + i], axis), cl[axis], ch[axis])
            j = i
            while j > 0 and count[j - 1] > k:
                count[j] = count[j - 1]
                count[SORTED_NODE_REFS_MAX + j] = count[SORTED_NODE_REFS_MAX + j - 1]
                j -= 1
            count[j] = k
            count[SORTED_NODE_REFS_MAX + j] = i
        box_lo = wp.vec3(BIG)
        box_hi = wp.vec3(-BIG)
        w = int(0)
        for s in range(total - 1):  # left of the plane after sorted position s
            p = count[SORTED_NODE_REFS_MAX + s]
            box_lo = wp.min(box_lo, lo[p])
            box_hi = wp.max(box_hi, hi[p])
            w += weight[p]
            left_cost[s] = half_area(box_lo, box_hi) * float(w)
        box_lo = wp.vec3(BIG)
        box_hi = wp.vec3(-BIG)
        w = int(0)
        s = int(total - 1)
        while s > 0:  # right of the plane before sorted position s, highest first, as the bins' sweep
            p = count[SORTED_NODE_REFS_MAX + s]
            box_lo = wp.min(box_lo, lo[p])
            box_hi = wp.max(box_hi, hi[p])
            w += weight[p]
            if count[s] != count[s - 1]:
                cost = left_cost[s - 1] + half_area(box_lo, box_hi) * float(w)
                if cost < best:
                    best = cost
                    best_axis = axis
                    best_bin = count[s] - 1
                    best_left = s
            s -= 1
    return best_axis, best_bin, best_left


@wp.func
def build_small_subtree(t: int, small: SmallTasks, order: wp.array(dtype=int), cell_at: wp.array(dtype=int),
                        ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                        ref_weight: wp.array(dtype=int), max_leaf_size: int, children: wp.array2d(dtype=int),
                        node_parent: wp.array(dtype=int), node_counter: wp.array(dtype=int),
                        refs: wp.array(dtype=int), ref_cell: wp.array(dtype=int), spill_refs: wp.array(dtype=int),
                        spill_cells: wp.array(dtype=int), count: wp.array(dtype=int), weight: wp.array(dtype=int),
                        lo: wp.array(dtype=wp.vec3), hi: wp.array(dtype=wp.vec3), left_cost: wp.array(dtype=float),
                        stack_node: wp.array(dtype=int), stack_range: wp.array(dtype=int),
                        stack_lo: wp.array(dtype=int), stack_hi: wp.array(dtype=int), sorted_refs: int):
    """Small node t by one thread, depth first, with the levels' bins, sweep and stable partition (the same
    tree; nodes of at most ``sorted_refs`` references swept without bins, ``sweep_sorted_node``). Its references, bins and stack live in the thread's own (local) memory, kept small because a
    GPU thread's local memory is only as fast as the L1 that holds it: cells packed in one int, a stack of
    half the references (each pending node holds at least two), one buffer for the partition (2.4 KB a
    thread, was 4 KB, made once per thread by the caller: ``small_scratch``)."""
    weighted = ref_weight.shape[0] > 0
    base = small.first[t]
    size = small.last[t] - base + 1
    # With one-reference leaves the subtree has exactly size - 1 internal nodes, its root given: the other
    # size - 2 ids are taken with one atomic for the whole node, not one per node on the one counter that every
    # small node of the build increments (handed out in the same order, so the same numbering on the CPU).
    reserved = max_leaf_size == 1
    next_id = int(0)
    if reserved and size > 2:
        next_id = aggregated_reserve(node_counter, 0, size - 2)
    # the node's references (cells: pack_cell), loaded once; positions below are relative to base
    for i in range(size):
        r = order[base + i]
        refs[i] = r
        ref_cell[i] = cell_at[base + i]
    stack_node[0] = small.node[t]  # ranges: first | last << 8; cells: pack_cell
    stack_range[0] = (size - 1) << 8
    stack_lo[0] = pack_cell(small.cell_lo[t])
    stack_hi[0] = pack_cell(small.cell_hi[t])
    sp = int(1)
    while sp > 0:
        sp -= 1
        node = stack_node[sp]
        first = stack_range[sp] & 255
        last = stack_range[sp] >> 8
        cl = unpack_cell(stack_lo[sp])
        ch = unpack_cell(stack_hi[sp])
        total = last - first + 1
        best_axis = int(-1)
        best_bin = int(0)
        best_left = int(total / 2)
        if total <= sorted_refs:
            best_axis, best_bin, best_left = sweep_sorted_node(first, last, cl, ch, refs, ref_cell, ref_lo, ref_hi,
                                                               ref_weight, count, weight, lo, hi, left_cost)
        else:
            best = float(BIG)
            for axis in range(3):  # only the bins this node has (the sweep reads no others)
                for b in range(wp.min(ch[axis] - cl[axis] + 1, MAX_BINS)):
                    k = axis * MAX_BINS + b
                    count[k] = 0
                    if weighted:
                        weight[k] = 0
                    lo[k] = wp.vec3(BIG)
                    hi[k] = wp.vec3(-BIG)
            for i in range(first, last + 1):
                r = refs[i]
                r_lo = ref_lo[r]
                r_hi = ref_hi[r]
                for axis in range(3):
                    k = axis * MAX_BINS + bin_of(cell_on_axis(ref_cell[i], axis), cl[axis], ch[axis])
                    count[k] = count[k] + 1
                    if weighted:  # unweighted, the count is the weight: a quarter fewer scattered accesses
                        weight[k] = weight[k] + ref_weight[r]
                    lo[k] = wp.min(lo[k], r_lo)
                    hi[k] = wp.max(hi[k], r_hi)
            for axis in range(3):
                bins = wp.min(ch[axis] - cl[axis] + 1, MAX_BINS)
                if weighted:
                    best, best_axis, best_bin, best_left = sweep_axis(axis * MAX_BINS, bins, total, count, weight, lo,
                                                                      hi, axis, best, best_axis, best_bin, best_left)
                else:
                    best, best_axis, best_bin, best_left = sweep_axis(axis * MAX_BINS, bins, total, count, count, lo,
                                                                      hi, axis, best, best_axis, best_bin, best_left)
        if best_axis >= 0:  # stable partition, as the levels' cursors do: left in place, right spilled
            w = first
            spilled = int(0)
            for i in range(first, last + 1):
                if bin_of(cell_on_axis(ref_cell[i], best_axis), cl[best_axis], ch[best_axis]) > best_bin:
                    spill_refs[spilled] = refs[i]
                    spill_cells[spilled] = ref_cell[i]
                    spilled += 1
                else:
                    refs[w] = refs[i]
                    ref_cell[w] = ref_cell[i]
                    w += 1
            for i in range(spilled):
                refs[w + i] = spill_refs[i]
                ref_cell[w + i] = spill_cells[i]
        for side in range(2):
            c_first = wp.where(side == 0, first, first + best_left)
            c_last = wp.where(side == 0, first + best_left - 1, last)
            child = int(-1)
            if reserved:
                child, next_id = link_reserved_child(node, side, base + c_first, c_last - c_first + 1, max_leaf_size,
                                                     children, node_parent, next_id)
            else:
                child = link_child(node, side, base + c_first, c_last - c_first + 1, max_leaf_size, children,
                                   node_parent, node_counter)
            if child >= 0:
                lo_cells, hi_cells = child_cells(cl, ch, best_axis, best_bin, side)
                stack_node[sp] = child
                stack_range[sp] = c_first | (c_last << 8)
                stack_lo[sp] = pack_cell(lo_cells)
                stack_hi[sp] = pack_cell(hi_cells)
                sp += 1
    for i in range(size):
        order[base + i] = refs[i]


@wp.kernel
def build_small_subtrees(small: SmallTasks, threads: int, order: wp.array(dtype=int), cell_at: wp.array(dtype=int),
                         ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                         ref_weight: wp.array(dtype=int), max_leaf_size: int, children: wp.array2d(dtype=int),
                         node_parent: wp.array(dtype=int), node_counter: wp.array(dtype=int), sorted_refs: int):
    refs, ref_cell, spill_refs, spill_cells = small_ref_scratch()
    count, weight, lo, hi, left_cost = small_bin_scratch()
    stack_node, stack_range, stack_lo, stack_hi = small_stack_scratch()
    for t in range(wp.tid(), small.count[0], threads):
        build_small_subtree(t, small, order, cell_at, ref_lo, ref_hi, ref_weight, max_leaf_size, children, node_parent,
                            node_counter, refs, ref_cell, spill_refs, spill_cells, count, weight, lo, hi, left_cost,
                            stack_node, stack_range, stack_lo, stack_hi, sorted_refs)


@wp.kernel
def build_sorted_small_subtrees(small: SmallTasks, threads: int, order: wp.array(dtype=int),
                                cell_at: wp.array(dtype=int), ref_lo: wp.array(dtype=wp.vec3),
                                ref_hi: wp.array(dtype=wp.vec3), ref_weight: wp.array(dtype=int), max_leaf_size: int,
                                children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int),
                                node_counter: wp.array(dtype=int), sorted_refs: int):
    """``build_small_subtrees`` where every small node has at most ``sorted_refs`` <= SORTED_NODE_REFS_MAX
    references (``small_builder``), so every node of theirs is swept sorted: scratch for that many only."""
    refs, ref_cell, spill_refs, spill_cells, count, weight, lo, hi, left_cost = sorted_small_scratch()
    stack_node, stack_range, stack_lo, stack_hi = sorted_small_stack_scratch()
    for t in range(wp.tid(), small.count[0], threads):
        build_small_subtree(t, small, order, cell_at, ref_lo, ref_hi, ref_weight, max_leaf_size, children, node_parent,
                            node_counter, refs, ref_cell, spill_refs, spill_cells, count, weight, lo, hi, left_cost,
                            stack_node, stack_range, stack_lo, stack_hi, sorted_refs)


def small_builder(small_task_refs: int) -> wp.Kernel:
    """The one-thread builder for small nodes of at most ``small_task_refs`` references: the one with fitted
    scratch when all of them are swept sorted (``FITTED_SMALL_SCRATCH``), else the general one."""
    if FITTED_SMALL_SCRATCH and small_task_refs <= _sorted_node_refs():
        return build_sorted_small_subtrees
    return build_small_subtrees


@wp.struct
class TaskLevel:
    """One level's nodes to split and the references' positions (structure of arrays): the two buffers the
    levels ping-pong between."""

    node: wp.array(dtype=int)
    first: wp.array(dtype=int)
    last: wp.array(dtype=int)
    cell_lo: wp.array(dtype=wp.vec3i)
    cell_hi: wp.array(dtype=wp.vec3i)
    split_axis: wp.array(dtype=int)
    split_bin: wp.array(dtype=int)
    split_left: wp.array(dtype=int)
    child_task: wp.array2d(dtype=int)
    cursor: wp.array(dtype=int)
    task: wp.array(dtype=int)  # per reference position: its task at this level
    order: wp.array(dtype=int)  # per reference position: the reference
    cell: wp.array(dtype=int)  # per reference position: its packed grid cell


@wp.struct
class LevelBins:
    count: wp.array(dtype=int)
    weight: wp.array(dtype=int)
    lo: wp.array(dtype=wp.vec3)
    hi: wp.array(dtype=wp.vec3)
    axis_cost: wp.array(dtype=float)  # per (task, axis): its best, when the axes are swept in parallel (else empty)
    axis_bin: wp.array(dtype=int)
    axis_left: wp.array(dtype=int)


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


@dataclass
class GridSahHierarchy:
    """A grid-SAH tree without boxes: what a caller that refits a larger tree anyway (HLBVH2) needs."""

    children: wp.array  # int [node_count, 2]
    prim_order: wp.array  # int [R]
    node_parent: wp.array  # int [node_count]
    node_count: int
    temporary_bytes: int  # what the build held besides these and its inputs, at its peak (all of it at once)
    # int [1] on the device: the nodes the tree has, which callers of a counted build with bigger leaves
    # (``count``, ``max_leaf_size`` > 1) read there, its node slots being the capacity's; valid until the next
    # build of the same size (the one block's is kept scratch)
    node_counter: wp.array | None = None

    @property
    def nbytes(self) -> int:
        return self.children.capacity + self.prim_order.capacity + self.node_parent.capacity


def build_grid_sah(prim_lo: wp.array, prim_hi: wp.array, max_leaf_size: int = 1,
                   ref_triangle: wp.array | None = None, weights: wp.array | None = None,
                   small_task_refs: int = GRID_SMALL_TASK_REFS) -> Bvh2:
    """A Bvh2 over reference boxes (vec3 [R]). With ``ref_triangle`` (references of split triangles) the
    leaves' ``prim_order`` holds triangle ids (``build_triangle_bvh`` keeps the references for refits). ``weights``
    (int [R], default 1) is what the SAH counts per reference: HLBVH2 gives each cluster its size.
    Nodes of at most ``small_task_refs`` (<= SMALL_TASK_REFS) references are finished by one thread each."""
    device = prim_lo.device
    n = int(prim_lo.shape[0])
    check_build_inputs("build_grid_sah", n, max_leaf_size)
    if n < 2:
        return as_triangles(build_lbvh(prim_lo, prim_hi), ref_triangle)
    h = grid_sah_hierarchy(prim_lo, prim_hi, max_leaf_size, weights, small_task_refs)
    tree = Bvh2(wp.empty((3 * h.node_count, 4), dtype=float, device=device), h.children, h.prim_order,
                h.node_parent, wp.empty(2, dtype=wp.vec3, device=device), "grid_sah", n)
    refit_bottom_up(tree, prim_lo, prim_hi)
    return as_triangles(tree, ref_triangle)


def grid_sah_hierarchy(prim_lo: wp.array, prim_hi: wp.array, max_leaf_size: int = 1,
                       weights: wp.array | None = None, small_task_refs: int = GRID_SMALL_TASK_REFS,
                       one_block: bool | None = None, count: wp.array | None = None) -> GridSahHierarchy:
    """The grid-SAH topology over R >= 2 reference boxes (see ``build_grid_sah``), without node boxes.
    ``one_block``: build in one launch of one thread block (``build_in_one_block``); by default for at most
    ONE_BLOCK_AUTO_REFS references, the level loop above. ``count`` (int [1] on the device): how many of the
    R references exist, for callers that know it only on the device (HLBVH2's clusters); the result then
    has R - 1 node slots, of which the first count - 1 are the tree's, and nothing is read back (with
    one-reference leaves), so the build can be recorded in a CUDA graph either way."""
    device = prim_lo.device
    n = int(prim_lo.shape[0])
    check_build_inputs("grid_sah_hierarchy", n, max_leaf_size)
    if n < 2:
        raise ValueError(f"grid_sah_hierarchy: needs at least two references, got {n}")
    if not 1 <= small_task_refs <= SMALL_TASK_REFS:
        raise ValueError(f"grid SAH: small_task_refs {small_task_refs} must be in 1..{SMALL_TASK_REFS}")
    unweighted = weights is None
    if unweighted:
        weights = wp.empty(0, dtype=int, device=device)
    if one_block is None:
        one_block = n <= ONE_BLOCK_AUTO_REFS
    if one_block:
        if n > ONE_BLOCK_REFS:
            raise ValueError(f"grid_sah_hierarchy: a one-block build takes at most {ONE_BLOCK_REFS} references, got {n}")
        return _hierarchy_in_one_block(prim_lo, prim_hi, max_leaf_size, weights, small_task_refs, count)
    if count is None:
        def seed(level: TaskLevel, loop: LevelLoop, small: SmallTasks, node_counter: wp.array, children: wp.array,
                 node_parent: wp.array) -> list:
            """Level 0's one task: the root over every reference, each in its own grid cell."""
            centroid_lo, centroid_hi = centroid_bounds(prim_lo, prim_hi)
            wp.launch(assign_cells, dim=n, device=device,
                      inputs=[prim_lo, prim_hi, centroid_lo, centroid_hi, level.cell, level.order, level.task])
            _set_root(level, n)
            return [centroid_lo, centroid_hi]
    else:
        def seed(level: TaskLevel, loop: LevelLoop, small: SmallTasks, node_counter: wp.array, children: wp.array,
                 node_parent: wp.array) -> list:
            """Level 0's root over the first ``count[0]`` references, all read on the device."""
            centroid_lo = wp.full(1, wp.vec3(BIG), dtype=wp.vec3, device=device)
            centroid_hi = wp.full(1, wp.vec3(-BIG), dtype=wp.vec3, device=device)
            wp.launch(counted_centroid_bounds, dim=n, device=device, inputs=[prim_lo, prim_hi, count, centroid_lo,
                                                                             centroid_hi])
            wp.launch(assign_counted_cells, dim=n, device=device,
                      inputs=[prim_lo, prim_hi, count, centroid_lo, centroid_hi, level.cell, level.order,
                              level.task])
            wp.launch(seed_counted_root, dim=1, device=device,
                      inputs=[count, loop.level_counts, level.node, level.first, level.last, level.cell_lo,
                              level.cell_hi])
            return [centroid_lo, centroid_hi]
    return level_loop_hierarchy(prim_lo, prim_hi, max_leaf_size, weights, small_task_refs, seed,
                                root_tasks=1 if count is None else 0, counted=count is not None)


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
    tasks = [_task_level(capacity, n, device), _task_level(capacity, n, device)]
    bins = _level_bins(capacity, device, unweighted)
    # Filled so that a node never split or never created reads as such (a build cut short by its level
    # budget raises before anything reads it).
    children = wp.full((n - 1, 2), -1, dtype=int, device=device)
    node_parent = wp.full(n - 1, NO_PARENT, dtype=int, device=device)
    node_counter = wp.full(1, 1, dtype=int, device=device)  # a device fill, not a copy from host memory (capturable)
    loop = LevelLoop(device, MAX_LEVELS, "build_grid_sah", root_tasks=root_tasks)
    level_counts = loop.level_counts
    small = _small_tasks(n, device)
    small.count.zero_()
    seed_temporaries = seed(tasks[0], loop, small, node_counter, children, node_parent)
    # Per-task launches are of a fixed size and walk their level's tasks grid-stride, the count read on the
    # device. The CPU backend runs threads one after another: one thread walks a level's tasks there.
    threads = 1 if device.is_cpu else min(capacity * 3 * MAX_BINS, LEVEL_LAUNCH_THREADS)

    def two_levels():
        """Rounds from buffers 0 to 1 and back, so the order ends in buffer 0 (a round over an empty level
        copies it across)."""
        for src in range(2):
            dst = 1 - src
            cur, nxt = tasks[src], tasks[dst]
            wp.launch(clear_bins, dim=threads, device=device,
                      inputs=[level_counts, loop.state, threads, bins.count, bins.weight, bins.lo, bins.hi,
                              BIN_COPIES])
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
            wp.launch(choose_splits, dim=threads, device=device,
                      inputs=[level_counts, loop.state, threads, cur.node, cur.first, cur.last, cur.cell_lo,
                              cur.cell_hi, bins.count, bins.weight, bins.lo, bins.hi, max_leaf_size, children,
                              node_parent, node_counter, cur.split_axis, cur.split_bin, cur.split_left, cur.child_task, cur.cursor, nxt.node, nxt.first,
                              nxt.last, nxt.cell_lo, nxt.cell_hi, small, small_task_refs, bins.axis_cost,
                              bins.axis_bin, bins.axis_left])
            partition_inputs = [level_counts, loop.state, cur.task, cur.order, cur.cell, cur.first, cur.cell_lo,
                                cur.cell_hi, cur.split_axis, cur.split_bin, cur.split_left, cur.child_task,
                                cur.cursor, nxt.task, nxt.order, nxt.cell]
            if PARTITION_RUN_REFS == 1:
                wp.launch(partition_each_reference, dim=n, device=device, inputs=partition_inputs)
            else:
                wp.launch(partition_references, dim=(n + PARTITION_RUN_REFS - 1) // PARTITION_RUN_REFS,
                          device=device, inputs=partition_inputs + [PARTITION_RUN_REFS])
            loop.advance()

    loop.run(two_levels, modules=[__name__])
    final_order = tasks[0].order
    small_threads = threads if device.is_cpu else min(threads, device.sm_count * SMALL_BUILDER_THREADS_PER_SM)
    wp.launch(small_builder(small_task_refs), dim=small_threads, device=device,
              inputs=[small, small_threads, final_order, tasks[0].cell, prim_lo, prim_hi, weights, max_leaf_size,
                      children, node_parent, node_counter, _sorted_node_refs()])
    # One primitive per leaf: a binary tree over n leaves has n - 1 nodes (no read-back needed).
    node_count = n - 1 if max_leaf_size == 1 or counted else int(node_counter.numpy()[0])
    if n > MAX_LEVELS:
        loop.check()
    temporary = buffer_bytes(*seed_temporaries, small, loop.level_counts, node_counter, tasks[1].order,
                             *struct_arrays(tasks[0], exclude=("order",)), *struct_arrays(tasks[1], exclude=("order",)),
                             *_bin_arrays(bins))
    if node_count < n - 1:  # fewer nodes with bigger leaves: give the rest back
        children = wp.clone(children[:node_count])
        node_parent = wp.clone(node_parent[:node_count])
    return GridSahHierarchy(children, final_order, node_parent, node_count, temporary, node_counter)


def _task_level(capacity: int, n: int, device) -> TaskLevel:
    level = TaskLevel()
    ints = lambda size: wp.empty(size, dtype=int, device=device)
    level.node, level.first, level.last = ints(capacity), ints(capacity), ints(capacity)
    level.split_axis, level.split_bin, level.split_left = ints(capacity), ints(capacity), ints(capacity)
    level.cell_lo = wp.empty(capacity, dtype=wp.vec3i, device=device)
    level.cell_hi = wp.empty(capacity, dtype=wp.vec3i, device=device)
    level.child_task = wp.empty((capacity, 2), dtype=int, device=device)
    level.cursor = ints(2 * capacity)
    level.task, level.order, level.cell = ints(n), ints(n), ints(n)
    return level


def _hierarchy_in_one_block(prim_lo: wp.array, prim_hi: wp.array, max_leaf_size: int, weights: wp.array,
                            small_task_refs: int, count: wp.array | None) -> GridSahHierarchy:
    device = prim_lo.device
    n = int(prim_lo.shape[0])  # with ``count``, a capacity: arrays are sized for it
    capacity = level_task_capacity(n, small_task_refs)
    unweighted = weights.shape[0] == 0
    # Every temporary here is sized by n (HLBVH2: the cluster capacity, the same for every mesh of 2^15
    # triangles or more): kept from build to build (bvh/scratch.py), they cost no host time after the first.
    scratch = scratch_for(device, "grid SAH one block", (n, capacity, unweighted, PARALLEL_AXIS_SWEEPS))
    level_a = scratch.get("level a", lambda: _task_level(capacity, n, device))
    level_a.order = wp.empty(n, dtype=int, device=device)  # the tree's leaf order: the caller keeps it
    level_b = scratch.get("level b", lambda: _task_level(capacity, n, device))
    bins = scratch.get("bins", lambda: _level_bins(capacity, device, unweighted, PARALLEL_AXIS_SWEEPS))
    small = scratch.get("small", lambda: _small_tasks(n, device))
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
    # The small nodes (at most n / 2: two references or more each), one thread each over the whole GPU; the
    # count stays on the device (a build of fewer than two references leaves it at zero).
    small_threads = 1 if device.is_cpu else max(1, n // 2)
    wp.launch(small_builder(small_task_refs), dim=small_threads, device=device,
              inputs=[small, small_threads, level_a.order, level_a.cell, prim_lo, prim_hi, weights, max_leaf_size,
                      children, node_parent, node_counter, _sorted_node_refs()])
    node_count = n - 1 if max_leaf_size == 1 or count is not None else int(node_counter.numpy()[0])
    temporary = buffer_bytes(centroid_lo, centroid_hi, small, level_counts, node_counter, level_b.order,
                             *struct_arrays(level_a, exclude=("order",)), *struct_arrays(level_b, exclude=("order",)),
                             *_bin_arrays(bins))
    if node_count < n - 1:
        children = wp.clone(children[:node_count])
        node_parent = wp.clone(node_parent[:node_count])
    return GridSahHierarchy(children, level_a.order, node_parent, node_count, temporary, node_counter)


def _sorted_node_refs() -> int:
    if not 0 <= SORTED_NODE_REFS <= SORTED_NODE_REFS_MAX:
        raise ValueError(f"grid SAH: SORTED_NODE_REFS {SORTED_NODE_REFS} must be in 0..{SORTED_NODE_REFS_MAX}")
    return SORTED_NODE_REFS


def level_task_capacity(n: int, small_task_refs: int) -> int:
    """Most nodes one level can split: the root, or disjoint nodes of more than ``small_task_refs`` references
    (smaller ones go to the one-thread builder)."""
    return n // (small_task_refs + 1) + 1


def as_triangles(tree: Bvh2, ref_triangle: wp.array | None) -> Bvh2:
    """Leaves of split references name their triangle, which is what traversal intersects."""
    if ref_triangle is None:
        return tree
    mapped = wp.empty_like(tree.prim_order)
    wp.launch(map_references, dim=tree.prim_order.shape[0], inputs=[tree.prim_order, ref_triangle, mapped],
              device=tree.prim_order.device)
    tree.prim_order = mapped
    tree.builder += "+splits"
    return tree


@wp.kernel
def map_references(order: wp.array(dtype=int), ref_triangle: wp.array(dtype=int), out: wp.array(dtype=int)):
    i = wp.tid()
    out[i] = ref_triangle[order[i]]


def _set_root(level: TaskLevel, n: int) -> None:
    """Level 0's one task: the root over all n references and the whole grid."""
    level.node[:1].fill_(0)
    level.first[:1].fill_(0)
    level.last[:1].fill_(n - 1)
    level.cell_lo[:1].fill_(wp.vec3i(0, 0, 0))
    level.cell_hi[:1].fill_(wp.vec3i(GRID_CELLS - 1, GRID_CELLS - 1, GRID_CELLS - 1))


def _level_bins(capacity: int, device, unweighted: bool, axis_sweeps: bool = False) -> LevelBins:
    """Bins for a level of up to ``capacity`` tasks, MAX_BINS per axis each. SAH weight: a cluster's
    primitives (HLBVH2's top levels), else the count itself (the same array)."""
    size = capacity * 3 * MAX_BINS
    bins = LevelBins()
    bins.count = wp.empty(size, dtype=int, device=device)
    bins.weight = bins.count if unweighted else wp.empty(size, dtype=int, device=device)
    bins.lo, bins.hi = wp.empty(size, dtype=wp.vec3, device=device), wp.empty(size, dtype=wp.vec3, device=device)
    axes = 3 * capacity if axis_sweeps else 0
    bins.axis_cost = wp.empty(axes, dtype=float, device=device)
    bins.axis_bin, bins.axis_left = wp.empty(axes, dtype=int, device=device), wp.empty(axes, dtype=int, device=device)
    return bins


def _bin_arrays(bins: LevelBins) -> list:
    return struct_arrays(bins, exclude=("weight",) if bins.weight is bins.count else ())


def _small_tasks(n: int, device) -> SmallTasks:
    """The one-thread builder's list; small nodes hold two references or more, so at most n / 2."""
    small = SmallTasks()
    small.count = wp.empty(1, dtype=int, device=device)
    capacity = n // 2 + 1
    small.node, small.first, small.last = (wp.empty(capacity, dtype=int, device=device) for _ in range(3))
    small.cell_lo, small.cell_hi = (wp.empty(capacity, dtype=wp.vec3i, device=device) for _ in range(2))
    return small
