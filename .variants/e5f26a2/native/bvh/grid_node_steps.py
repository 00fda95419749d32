"""The steps that split one node of a grid-SAH build, shared by its three drivers (the level loop over the
whole GPU, ``grid_levels``; the one block, ``grid_one_block``; the one-thread builder of small nodes,
``grid_small_nodes``): clear the node's bins, bin its references (at most ``MAX_BINS`` a axis over the grid
cells it spans), sweep them by the SAH, link its children, partition its references stably. Also the task
lists and bins those drivers hand each other, and the hierarchy they return.
"""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..intrinsics import aggregated_bin_add, aggregated_grow_box, aggregated_increment
from .grid_cells import BIG, NO_TASK, cell_on_axis
from .layout import encode_leaf, half_area, struct_arrays

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

MAX_BINS = 16
# A node of at most this many references is built by one thread, depth first, with the same split choice
# and (stable) partition as the levels (``grid_small_nodes``): the deep levels of few references each no
# longer cost a round of launches over every reference. The hand-over (``grid_sah.HAND_OVER_REFS``): on the
# H100 (session 8, same run) 8 references beat 4, 16 and 32 on the dragon (9.39 ms against 10.59 / 10.40 /
# 12.01) and on grid12m (87.3 against 95.1 / 97.3 / 94.1), same trees; the one-thread builder's scratch is
# sized for it (512 bytes a thread; 2.4 KB for 32).
SMALL_TASK_REFS = 8
BinCosts = wp.types.vector(length=MAX_BINS, dtype=float)  # one axis's left-side costs, in the sweeping thread
NO_TASK_RUN = -2  # a reference in no task (finished, or in a small node built later): it stays put


@wp.struct
class SmallTasks:
    """Nodes of at most SMALL_TASK_REFS references, left to one thread each after the level loop."""

    count: wp.array(dtype=int)  # [1]
    node: wp.array(dtype=int)
    first: wp.array(dtype=int)
    last: wp.array(dtype=int)
    cell_lo: wp.array(dtype=wp.vec3i)
    cell_hi: wp.array(dtype=wp.vec3i)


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


@dataclass
class GridSahHierarchy:
    """A grid-SAH tree without boxes: what a caller that refits a larger tree anyway (HLBVH2) needs."""

    children: wp.array  # int [node_count, 2]
    prim_order: wp.array  # int [R]
    node_parent: wp.array  # int [node_count]
    node_count: int
    temporary_bytes: int  # what the build held besides these and its inputs, at its peak (all of it at once)

    @property
    def nbytes(self) -> int:
        return self.children.capacity + self.prim_order.capacity + self.node_parent.capacity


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


@wp.func
def bin_reference(t: int, r: int, cell: int, ref_lo: wp.array(dtype=wp.vec3),
                  ref_hi: wp.array(dtype=wp.vec3), cl: wp.vec3i, ch: wp.vec3i, ref_weight: wp.array(dtype=int),
                  bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int),
                  bin_lo: wp.array(dtype=wp.vec3), bin_hi: wp.array(dtype=wp.vec3)):
    """Add reference r to task t's bins (3 axes x MAX_BINS slots from (3 t) MAX_BINS). Unweighted builds
    pass no weights (empty ``ref_weight``) and the count array as ``bin_weight``."""
    weighted = ref_weight.shape[0] > 0
    weight = int(0)
    if weighted:
        weight = ref_weight[r]
    add_to_bins(t, cell, ref_lo[r], ref_hi[r], weight, cl, ch, weighted, bin_count, bin_weight, bin_lo, bin_hi)


@wp.func
def add_to_bins(t: int, cell: int, lo: wp.vec3, hi: wp.vec3, weight: int, cl: wp.vec3i, ch: wp.vec3i,
                weighted: bool, bin_count: wp.array(dtype=int), bin_weight: wp.array(dtype=int),
                bin_lo: wp.array(dtype=wp.vec3), bin_hi: wp.array(dtype=wp.vec3)):
    """A reference already read (its cell, box and weight; its task's cells) into task t's bins, the adds of a
    warp's threads to one bin merged first (warp-aggregated atomics)."""
    for axis in range(3):
        slot = (t * 3 + axis) * MAX_BINS + bin_of(cell_on_axis(cell, axis), cl[axis], ch[axis])
        aggregated_bin_add(bin_count, bin_weight, slot, 1, weight, weighted)
        aggregated_grow_box(bin_lo, bin_hi, slot, lo, hi)


@wp.func
def cheaper_plane(cost: float, axis: int, last_left_bin: int, left_count: int, best: float, best_axis: int,
                  best_bin: int, best_left: int):
    """The sweep's best (cost, axis, last bin of the left side, references on the left), replaced by this plane
    only where it is strictly cheaper (so the first of equal-cost planes found stays)."""
    if cost < best:
        return cost, axis, last_left_bin, left_count
    return best, best_axis, best_bin, best_left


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
            best, best_axis, best_bin, best_left = cheaper_plane(
                left[b - 1] + half_area(lo, hi) * float(weight), axis, b - 1, total - count, best, best_axis,
                best_bin, best_left)
        b -= 1
    return best, best_axis, best_bin, best_left


@wp.func
def sweep_axis_unrolled(base: int, bins: int, total: int, bin_count: wp.array(dtype=int),
                        bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3),
                        bin_hi: wp.array(dtype=wp.vec3), axis: int, best: float, best_axis: int, best_bin: int,
                        best_left: int):
    """``sweep_axis``, the same result bit for bit, for the level loop's split choice (one thread a node, few
    threads a level at the top): both passes run all MAX_BINS - 1 steps, unrolled, and read every bin slot of
    the axis (a task's 3 MAX_BINS slots always exist), the bins past ``bins`` masked out by selects, so no load
    waits for another. The rolled loop issues them two bins at a time (sm_90 SASS), some 48 dependent round
    trips to L2 a node, which HLBVH2's replayed top levels pay once a level; unrolled, NVRTC hoists them all
    (255 registers: too many for the one block's 1024-thread launch, which keeps ``sweep_axis``). The left
    sides' costs stay in registers (``BinCosts``, indexed by the unrolled constants)."""
    left = BinCosts()
    lo = wp.vec3(BIG)
    hi = wp.vec3(-BIG)
    weight = int(0)
    for b in range(MAX_BINS - 1):  # left of the plane after bin b
        inside = b < bins - 1
        lo = wp.where(inside, wp.min(lo, bin_lo[base + b]), lo)
        hi = wp.where(inside, wp.max(hi, bin_hi[base + b]), hi)
        weight = wp.where(inside, weight + bin_weight[base + b], weight)
        left[b] = half_area(lo, hi) * float(weight)
    lo = wp.vec3(BIG)
    hi = wp.vec3(-BIG)
    count = int(0)
    weight = int(0)
    for step in range(MAX_BINS - 1):  # right of the plane before bin b, highest b first
        b = MAX_BINS - 1 - step
        inside = b < bins
        lo = wp.where(inside, wp.min(lo, bin_lo[base + b]), lo)
        hi = wp.where(inside, wp.max(hi, bin_hi[base + b]), hi)
        count = wp.where(inside, count + bin_count[base + b], count)
        weight = wp.where(inside, weight + bin_weight[base + b], weight)
        if inside and count > 0 and count < total:
            best, best_axis, best_bin, best_left = cheaper_plane(
                left[b - 1] + half_area(lo, hi) * float(weight), axis, b - 1, total - count, best, best_axis,
                best_bin, best_left)
    return best, best_axis, best_bin, best_left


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
def link_child(node: int, side: int, c_first: int, size: int, children: wp.array2d(dtype=int),
               node_parent: wp.array(dtype=int), node_counter: wp.array(dtype=int)) -> int:
    """Hang a child range under (node, side): a leaf when it holds one reference (returns -1), else a new node
    (its id)."""
    if size == 1:
        children[node, side] = encode_leaf(c_first, size)
        return -1
    child = aggregated_increment(node_counter, 0)
    children[node, side] = child
    node_parent[child] = node * 2 + side
    return child


@wp.func
def link_reserved_child(node: int, side: int, c_first: int, size: int, children: wp.array2d(dtype=int),
                        node_parent: wp.array(dtype=int), next_id: int):
    """``link_child`` with the new node's id taken from ids reserved beforehand (``next_id``, the next of
    them). Returns (child or -1, the next reserved id)."""
    if size == 1:
        children[node, side] = encode_leaf(c_first, size)
        return -1, next_id
    children[node, side] = next_id
    node_parent[next_id] = node * 2 + side
    return next_id, next_id + 1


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


def make_choose_split(axis_sweep):
    """``choose_split`` with each axis swept by ``axis_sweep`` (``sweep_axis`` or ``sweep_axis_unrolled``,
    the same splits)."""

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
            best, best_axis, best_bin, best_left = axis_sweep(
                (t * 3 + axis) * MAX_BINS, wp.min(ch[axis] - cl[axis] + 1, MAX_BINS), total, bin_count, bin_weight,
                bin_lo, bin_hi, axis, best, best_axis, best_bin, best_left)
        return best_axis, best_bin, best_left

    @wp.func
    def choose_split(t: int, task_node: wp.array(dtype=int), task_first: wp.array(dtype=int),
                     task_last: wp.array(dtype=int), task_cell_lo: wp.array(dtype=wp.vec3i),
                     task_cell_hi: wp.array(dtype=wp.vec3i), bin_count: wp.array(dtype=int),
                     bin_weight: wp.array(dtype=int), bin_lo: wp.array(dtype=wp.vec3), bin_hi: wp.array(dtype=wp.vec3),
                     children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int),
                     node_counter: wp.array(dtype=int), split_axis: wp.array(dtype=int), split_bin: wp.array(dtype=int),
                     split_left: wp.array(dtype=int), child_task: wp.array2d(dtype=int), cursor: wp.array(dtype=int),
                     level_counts: wp.array(dtype=int), next_level: int, next_node: wp.array(dtype=int),
                     next_first: wp.array(dtype=int), next_last: wp.array(dtype=int),
                     next_cell_lo: wp.array(dtype=wp.vec3i), next_cell_hi: wp.array(dtype=wp.vec3i), small: SmallTasks,
                     small_task_refs: int):
        """SAH sweep over one node's bins; writes its split, its children and the next level's tasks (children
        of at most ``small_task_refs`` references go to ``small`` instead, built later by one thread each)."""
        cursor[2 * t] = 0
        cursor[2 * t + 1] = 0
        first = task_first[t]
        last = task_last[t]
        cl = task_cell_lo[t]
        ch = task_cell_hi[t]
        best_axis, best_bin, best_left = sweep_bins(t, first, last, cl, ch, bin_count, bin_weight, bin_lo, bin_hi)
        split_axis[t] = best_axis
        split_bin[t] = best_bin
        split_left[t] = best_left
        node = task_node[t]
        for side in range(2):
            c_first = wp.where(side == 0, first, first + best_left)
            c_last = wp.where(side == 0, first + best_left - 1, last)
            size = c_last - c_first + 1
            child = link_child(node, side, c_first, size, children, node_parent, node_counter)
            child_task[t, side] = NO_TASK
            if child >= 0:
                lo_cells, hi_cells = child_cells(cl, ch, best_axis, best_bin, side)
                child_task[t, side] = queue_node(child, c_first, c_last, lo_cells, hi_cells, small_task_refs,
                                                 level_counts, next_level, next_node, next_first, next_last,
                                                 next_cell_lo, next_cell_hi, small)

    return choose_split


choose_split = make_choose_split(sweep_axis)  # the one block's (its 1024 threads: 64 registers each)
choose_split_unrolled = make_choose_split(sweep_axis_unrolled)  # the level loop's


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


def level_task_capacity(n: int, small_task_refs: int) -> int:
    """Most nodes one level can split: the root, or disjoint nodes of more than ``small_task_refs`` references
    (smaller ones go to the one-thread builder)."""
    return n // (small_task_refs + 1) + 1


def task_level(capacity: int, n: int, device) -> TaskLevel:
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


def level_bins(capacity: int, device, unweighted: bool) -> LevelBins:
    """Bins for a level of up to ``capacity`` tasks, MAX_BINS per axis each. SAH weight: a cluster's
    primitives (HLBVH2's top levels), else the count itself (the same array)."""
    size = capacity * 3 * MAX_BINS
    bins = LevelBins()
    bins.count = wp.empty(size, dtype=int, device=device)
    bins.weight = bins.count if unweighted else wp.empty(size, dtype=int, device=device)
    bins.lo, bins.hi = wp.empty(size, dtype=wp.vec3, device=device), wp.empty(size, dtype=wp.vec3, device=device)
    return bins


def bin_arrays(bins: LevelBins) -> list:
    return struct_arrays(bins, exclude=("weight",) if bins.weight is bins.count else ())


def small_tasks(n: int, device) -> SmallTasks:
    """The one-thread builder's list; small nodes hold two references or more, so at most n / 2."""
    small = SmallTasks()
    small.count = wp.empty(1, dtype=int, device=device)
    capacity = n // 2 + 1
    small.node, small.first, small.last = (wp.empty(capacity, dtype=int, device=device) for _ in range(3))
    small.cell_lo, small.cell_hi = (wp.empty(capacity, dtype=wp.vec3i, device=device) for _ in range(2))
    return small
