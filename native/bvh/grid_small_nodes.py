"""The one-thread builder of a grid-SAH build's small nodes (at most ``SMALL_TASK_REFS`` references): each
thread finishes one node depth first in its own local memory, with the levels' bins, sweep and stable
partition (so the same tree), after the level loop or the one block handed those nodes over; the deep
levels of a few references each then cost no round of launches over every reference.
"""

from __future__ import annotations

import warp as wp

from ..intrinsics import aggregated_reserve
from .grid_cells import BIG, cell_on_axis, pack_cell, unpack_cell
from .grid_node_steps import (MAX_BINS, SMALL_TASK_REFS, TASK_BINS, SmallTasks, bin_of, child_cells, link_child,
                              link_reserved_child, sweep_axis)
from .layout import half_area

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile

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
    tree; nodes of at most ``sorted_refs`` references swept without bins, ``sweep_sorted_node``). Its
    references, bins and stack live in the thread's own (local) memory, kept small because a GPU thread's
    local memory is only as fast as the L1 that holds it: cells packed in one int, a stack of half the
    references (each pending node holds at least two), one buffer for the partition (2.4 KB a thread, was
    4 KB, made once per thread by the caller: ``small_ref_scratch`` and the others)."""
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
    if wp.tid() >= small.count[0]:  # no node for this thread: gone before most of its scratch is written (SASS)
        return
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
    if wp.tid() >= small.count[0]:  # no node for this thread: gone before most of its scratch is written (SASS)
        return
    refs, ref_cell, spill_refs, spill_cells, count, weight, lo, hi, left_cost = sorted_small_scratch()
    stack_node, stack_range, stack_lo, stack_hi = sorted_small_stack_scratch()
    for t in range(wp.tid(), small.count[0], threads):
        build_small_subtree(t, small, order, cell_at, ref_lo, ref_hi, ref_weight, max_leaf_size, children, node_parent,
                            node_counter, refs, ref_cell, spill_refs, spill_cells, count, weight, lo, hi, left_cost,
                            stack_node, stack_range, stack_lo, stack_hi, sorted_refs)


def small_builder(small_task_refs: int) -> wp.Kernel:
    """The one-thread builder for small nodes of at most ``small_task_refs`` references: the one with fitted
    scratch when all of them are swept sorted (``FITTED_SMALL_SCRATCH``), else the general one."""
    if FITTED_SMALL_SCRATCH and small_task_refs <= sorted_node_refs():
        return build_sorted_small_subtrees
    return build_small_subtrees


def small_builder_threads(device, n: int, max_leaf_size: int) -> int:
    """Threads of the small-node launch over n references (grid-stride over the nodes, whose count only the
    device knows): one for each small node there can be (each holds more than ``max_leaf_size`` references),
    at most SMALL_BUILDER_THREADS_PER_SM a SM, read at the call. No more: every thread writes its whole
    local scratch before it looks for a node (Warp value-initialises a kernel's local arrays at its top;
    2.6 KB a thread, 336 local stores in the sorted builder's sm_90 SASS), so HLBVH2's top levels over
    2^15 cluster slots, launched as wide as the level loop's 174,768 threads, wrote some 450 MB of scratch
    for the dragon's few hundred small nodes; 16,384 threads write 43 MB."""
    if device.is_cpu:
        return 1
    return max(1, min(n // (max_leaf_size + 1), device.sm_count * SMALL_BUILDER_THREADS_PER_SM))


def build_small_nodes(small: SmallTasks, threads: int, order: wp.array, cell_at: wp.array, prim_lo: wp.array,
                      prim_hi: wp.array, weights: wp.array, max_leaf_size: int, children: wp.array,
                      node_parent: wp.array, node_counter: wp.array, small_task_refs: int) -> None:
    """Every node of ``small`` (its count read on the device) finished by one of ``threads`` threads, the
    references' ``order`` and cells ``cell_at`` as the levels left them."""
    wp.launch(small_builder(small_task_refs), dim=threads, device=order.device,
              inputs=[small, threads, order, cell_at, prim_lo, prim_hi, weights, max_leaf_size, children,
                      node_parent, node_counter, sorted_node_refs()])


def sorted_node_refs() -> int:
    if not 0 <= SORTED_NODE_REFS <= SORTED_NODE_REFS_MAX:
        raise ValueError(f"grid SAH: SORTED_NODE_REFS {SORTED_NODE_REFS} must be in 0..{SORTED_NODE_REFS_MAX}")
    return SORTED_NODE_REFS
