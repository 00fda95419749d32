"""The grid-SAH level loop: the tree built breadth first over the whole GPU, one round of launches per
level (bin references → choose splits → partition references into the other buffer, clearing the next
level's bins), driven on the device (``level_loop``: one CUDA graph for the whole loop where the driver
allows); nodes of at most the hand-over size go to the one-thread builder (``grid_small_nodes``) afterwards.
"""

from __future__ import annotations

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from .grid_cells import GRID_CELLS, NO_TASK
from .grid_node_steps import (MAX_BINS, GridSahHierarchy, SmallTasks, TaskLevel, bin_arrays, bin_reference,
                              choose_split_unrolled, clear_bin, level_bins, level_task_capacity, partition_reference,
                              small_tasks, task_level)
from .grid_small_nodes import build_small_nodes, small_builder_threads
from .layout import NO_PARENT, buffer_bytes, struct_arrays
from .level_loop import LEVEL, LevelLoop

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

# A level per tree depth. A build over at most this many references cannot run out of levels (each level
# shrinks the largest node), so it needs no check on the host; a larger one checks once at its end.
MAX_LEVELS = 1 << 16
LEVEL_LAUNCH_THREADS = 1 << 18  # fixed size of the per-task launches (grid-stride beyond it)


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
def clear_level_bins(tid: int, threads: int, level: int, level_counts: wp.array(dtype=int),
                     bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3),
                     bin_hi: wp.array(dtype=wp.vec3)):
    """Thread ``tid`` of ``threads`` clears its share of the bins of ``level``'s tasks."""
    if level >= level_counts.shape[0]:  # past the parking level of an overflowed loop: no tasks
        return
    for i in range(tid, level_counts[level] * 3 * MAX_BINS, threads):
        clear_bin(i, bin_count, bin_weight, bin_lo, bin_hi)


@wp.kernel
def clear_bins(level_counts: wp.array(dtype=int), state: wp.array(dtype=int), threads: int,
               bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3),
               bin_hi: wp.array(dtype=wp.vec3)):
    """The first level's bins, before the loop: each round's partition clears the next level's."""
    clear_level_bins(wp.tid(), threads, state[LEVEL], level_counts, bin_count, bin_weight, bin_lo, bin_hi)


@wp.kernel
def bin_references(level_counts: wp.array(dtype=int), state: wp.array(dtype=int), task: wp.array(dtype=int),
                   order: wp.array(dtype=int), cell_at: wp.array(dtype=int),
                   ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                   task_cell_lo: wp.array(dtype=wp.vec3i), task_cell_hi: wp.array(dtype=wp.vec3i),
                   ref_weight: wp.array(dtype=int), bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int),
                   bin_lo: wp.array(dtype=wp.vec3), bin_hi: wp.array(dtype=wp.vec3)):
    """The level's references into their nodes' bins, one a thread. (Runs of references binned at once: the
    H200 said one a thread, session 9: dragon 11.2-12.4 ms against 14.0-14.3 with runs of 8.)"""
    pos = wp.tid()
    t = task[pos]
    if t == NO_TASK or level_counts[state[LEVEL]] == 0:
        return
    bin_reference(t, order[pos], cell_at[pos], ref_lo, ref_hi, task_cell_lo[t], task_cell_hi[t], ref_weight,
                  bin_count, bin_weight, bin_lo, bin_hi)


@wp.kernel
def choose_splits(level_counts: wp.array(dtype=int), state: wp.array(dtype=int), threads: int,
                  task_node: wp.array(dtype=int),
                  task_first: wp.array(dtype=int), task_last: wp.array(dtype=int),
                  task_cell_lo: wp.array(dtype=wp.vec3i), task_cell_hi: wp.array(dtype=wp.vec3i),
                  bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3),
                  bin_hi: wp.array(dtype=wp.vec3), children: wp.array2d(dtype=int),
                  node_parent: wp.array(dtype=int),
                  node_counter: wp.array(dtype=int), split_axis: wp.array(dtype=int),
                  split_bin: wp.array(dtype=int), split_left: wp.array(dtype=int), child_task: wp.array2d(dtype=int),
                  cursor: wp.array(dtype=int), next_node: wp.array(dtype=int), next_first: wp.array(dtype=int),
                  next_last: wp.array(dtype=int), next_cell_lo: wp.array(dtype=wp.vec3i),
                  next_cell_hi: wp.array(dtype=wp.vec3i), small: SmallTasks, small_task_refs: int):
    level = state[LEVEL]
    for t in range(wp.tid(), level_counts[level], threads):
        choose_split_unrolled(t, task_node, task_first, task_last, task_cell_lo, task_cell_hi, bin_count, bin_weight,
                              bin_lo, bin_hi, children, node_parent, node_counter, split_axis, split_bin, split_left,
                              child_task, cursor, level_counts, level + 1, next_node, next_first, next_last,
                              next_cell_lo, next_cell_hi, small, small_task_refs)


@wp.kernel
def partition_references(level_counts: wp.array(dtype=int), state: wp.array(dtype=int),
                         task: wp.array(dtype=int), order: wp.array(dtype=int), cell_at: wp.array(dtype=int),
                         task_first: wp.array(dtype=int), task_cell_lo: wp.array(dtype=wp.vec3i),
                         task_cell_hi: wp.array(dtype=wp.vec3i), split_axis: wp.array(dtype=int),
                         split_bin: wp.array(dtype=int), split_left: wp.array(dtype=int),
                         child_task: wp.array2d(dtype=int), cursor: wp.array(dtype=int),
                         out_task: wp.array(dtype=int), out_order: wp.array(dtype=int),
                         out_cell: wp.array(dtype=int), bin_count: wp.array(dtype=int),
                         bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3),
                         bin_hi: wp.array(dtype=wp.vec3)):
    """The level's stable partition, one reference a thread; and the next level's bins cleared, which the
    split choice before it has read its last: a round's launch fewer than a kernel of its own (its count is
    known since the split choice appended the next level's tasks)."""
    pos = wp.tid()
    clear_level_bins(pos, task.shape[0], state[LEVEL] + 1, level_counts, bin_count, bin_weight, bin_lo, bin_hi)
    if level_counts[state[LEVEL]] == 0:  # an empty round (or after an overflow): copy across
        out_order[pos] = order[pos]
        out_task[pos] = task[pos]
        out_cell[pos] = cell_at[pos]
        return
    partition_reference(pos, task, order, cell_at, task_first, task_cell_lo, task_cell_hi, split_axis, split_bin,
                        split_left, child_task, cursor, out_task, out_order, out_cell)


def level_loop_hierarchy(prim_lo: wp.array, prim_hi: wp.array, weights: wp.array, small_task_refs: int, seed,
                         root_tasks: int) -> GridSahHierarchy:
    """The level loop over R references from level 0's tasks, which ``seed(level, loop, small, node_counter,
    children, node_parent)`` writes (each reference's position, cell and task; level 0's tasks or their
    count at ``loop.level_counts[0]``; nodes and small tasks it made itself), returning its temporaries.
    ``root_tasks``: level 0's task count when the seed leaves it to the loop (1), else 0. ``node_counter``
    starts at 1 (node 0 is the root) unless the seed sets it. The result keeps R - 1 node slots (one
    reference a leaf; with a count known only on the device, the first count - 1 are the tree's)."""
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
            cur, nxt = tasks[src], tasks[1 - src]
            wp.launch(bin_references, dim=n, device=device,
                      inputs=[level_counts, loop.state, cur.task, cur.order, cur.cell, prim_lo, prim_hi, cur.cell_lo,
                              cur.cell_hi, weights, bins.count, bins.weight, bins.lo, bins.hi])
            wp.launch(choose_splits, dim=split_threads, device=device,
                      inputs=[level_counts, loop.state, split_threads, cur.node, cur.first, cur.last, cur.cell_lo,
                              cur.cell_hi, bins.count, bins.weight, bins.lo, bins.hi, children, node_parent,
                              node_counter, cur.split_axis, cur.split_bin, cur.split_left, cur.child_task,
                              cur.cursor, nxt.node, nxt.first, nxt.last, nxt.cell_lo, nxt.cell_hi, small,
                              small_task_refs])
            wp.launch(partition_references, dim=n, device=device,
                      inputs=[level_counts, loop.state, cur.task, cur.order, cur.cell, cur.first, cur.cell_lo,
                              cur.cell_hi, cur.split_axis, cur.split_bin, cur.split_left, cur.child_task, cur.cursor,
                              nxt.task, nxt.order, nxt.cell, bins.count, bins.weight, bins.lo, bins.hi])
            loop.advance()

    wp.launch(clear_bins, dim=threads, device=device,
              inputs=[level_counts, loop.state, threads, bins.count, bins.weight, bins.lo, bins.hi])
    loop.run(two_levels, modules=[__name__])
    final_order = tasks[0].order
    build_small_nodes(small, small_builder_threads(device, n), final_order, tasks[0].cell, prim_lo, prim_hi,
                      weights, children, node_parent, node_counter, small_task_refs)
    if n > MAX_LEVELS:
        loop.check()
    temporary = buffer_bytes(*seed_temporaries, small, loop.level_counts, node_counter, tasks[1].order,
                             *struct_arrays(tasks[0], exclude=("order",)), *struct_arrays(tasks[1], exclude=("order",)),
                             *bin_arrays(bins))
    return GridSahHierarchy(children, final_order, node_parent, n - 1, temporary)
