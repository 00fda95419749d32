"""The one-thread builder of a grid-SAH build's small nodes (at most ``SMALL_TASK_REFS`` references): each
thread finishes one node depth first in its own local memory, with the levels' split choice (the binned
SAH sweep, here over the references sorted by bin: the same splits bit for bit) and stable partition, so
the same tree, after the level loop or the one block handed those nodes over; the deep levels of a few
references each then cost no round of launches over every reference.
"""

from __future__ import annotations

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..intrinsics import aggregated_reserve
from .grid_cells import BIG, cell_on_axis, pack_cell, unpack_cell
from .grid_node_steps import SMALL_TASK_REFS, SmallTasks, bin_of, child_cells, link_reserved_child
from .layout import half_area

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

# Threads of the one-thread builder's launch per SM. Its scratch is indexed by data, so local-memory accesses
# do not coalesce; 2048 (every thread the SM can hold): 512 bytes a thread stay within L1 and L2.
SMALL_BUILDER_THREADS_PER_SM = 2048
SMALL_STACK = SMALL_TASK_REFS // 2  # pending nodes of a small node: disjoint, of two references or more
SWEEP_SLOTS = 2 * SMALL_TASK_REFS  # ``sweep_sorted_node``'s bins, then positions, in ``count``


@wp.func
def small_scratch():
    """A small node's references, their packed cells, the partition's spill buffer, and the sweep's sorted
    bins and positions, boxes, weights and left costs (thread-local: 512 bytes; Warp zero-fills a kernel's
    local arrays where they are made, so every thread writes all of it)."""
    return (wp.zeros(shape=SMALL_TASK_REFS, dtype=int), wp.zeros(shape=SMALL_TASK_REFS, dtype=int),
            wp.zeros(shape=SMALL_TASK_REFS, dtype=int), wp.zeros(shape=SMALL_TASK_REFS, dtype=int),
            wp.zeros(shape=SWEEP_SLOTS, dtype=int), wp.zeros(shape=SMALL_TASK_REFS, dtype=int),
            wp.zeros(shape=SMALL_TASK_REFS, dtype=wp.vec3), wp.zeros(shape=SMALL_TASK_REFS, dtype=wp.vec3),
            wp.zeros(shape=SMALL_TASK_REFS, dtype=float))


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
    """The binned SAH sweep of a small node (at most SMALL_TASK_REFS references), without bins: per axis
    the references sorted by bin, the candidate planes only where the bin changes between neighbours. It
    returns what ``sweep_axis`` over the node's bins returns, bit for bit: a plane between two occupied bins
    splits the same references whichever empty bins lie between, the sweep keeps the highest of equal-cost
    planes (it runs downwards and takes only a strictly lower cost), and unions and integer weights do not
    depend on the order they are summed in. Where the bins cost a clear and a sweep of 3 x MAX_BINS slots
    whatever the node's size, this costs a few operations per reference (on the CPU backend grid SAH built
    faster in 9 of 10 pairs against binning the small nodes, same trees). Scratch (``small_scratch``):
    ``lo``, ``hi``: the references' boxes; ``weight``: theirs; ``count``: the sorted bins, then the sorted
    positions from SMALL_TASK_REFS; ``left_cost``: per sorted position."""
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
                count[SMALL_TASK_REFS + j] = count[SMALL_TASK_REFS + j - 1]
                j -= 1
            count[j] = k
            count[SMALL_TASK_REFS + j] = i
        box_lo = wp.vec3(BIG)
        box_hi = wp.vec3(-BIG)
        w = int(0)
        for s in range(total - 1):  # left of the plane after sorted position s
            p = count[SMALL_TASK_REFS + s]
            box_lo = wp.min(box_lo, lo[p])
            box_hi = wp.max(box_hi, hi[p])
            w += weight[p]
            left_cost[s] = half_area(box_lo, box_hi) * float(w)
        box_lo = wp.vec3(BIG)
        box_hi = wp.vec3(-BIG)
        w = int(0)
        s = int(total - 1)
        while s > 0:  # right of the plane before sorted position s, highest first, as the bins' sweep
            p = count[SMALL_TASK_REFS + s]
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
                        ref_weight: wp.array(dtype=int), children: wp.array2d(dtype=int),
                        node_parent: wp.array(dtype=int), node_counter: wp.array(dtype=int),
                        refs: wp.array(dtype=int), ref_cell: wp.array(dtype=int), spill_refs: wp.array(dtype=int),
                        spill_cells: wp.array(dtype=int), count: wp.array(dtype=int), weight: wp.array(dtype=int),
                        lo: wp.array(dtype=wp.vec3), hi: wp.array(dtype=wp.vec3), left_cost: wp.array(dtype=float),
                        stack_node: wp.array(dtype=int), stack_range: wp.array(dtype=int),
                        stack_lo: wp.array(dtype=int), stack_hi: wp.array(dtype=int)):
    """Small node t by one thread, depth first, with the levels' sweep (``sweep_sorted_node``) and stable
    partition (the same tree). Its references and stack live in the thread's own (local) memory, kept small
    because a GPU thread's local memory is only as fast as the L1 that holds it: cells packed in one int, a
    stack of half the references (each pending node holds at least two), one buffer for the partition."""
    base = small.first[t]
    size = small.last[t] - base + 1
    # With one-reference leaves the subtree has exactly size - 1 internal nodes, its root given: the other
    # size - 2 ids are taken with one atomic for the whole node, not one per node on the one counter that every
    # small node of the build increments (handed out in the same order, so the same numbering on the CPU).
    next_id = int(0)
    if size > 2:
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
        best_axis, best_bin, best_left = sweep_sorted_node(first, last, cl, ch, refs, ref_cell, ref_lo, ref_hi,
                                                           ref_weight, count, weight, lo, hi, left_cost)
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
            child, next_id = link_reserved_child(node, side, base + c_first, c_last - c_first + 1, children,
                                                 node_parent, next_id)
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
                         ref_weight: wp.array(dtype=int), children: wp.array2d(dtype=int),
                         node_parent: wp.array(dtype=int), node_counter: wp.array(dtype=int)):
    if wp.tid() >= small.count[0]:  # no node for this thread: gone before most of its scratch is written (SASS)
        return
    refs, ref_cell, spill_refs, spill_cells, count, weight, lo, hi, left_cost = small_scratch()
    stack_node, stack_range, stack_lo, stack_hi = small_stack_scratch()
    for t in range(wp.tid(), small.count[0], threads):
        build_small_subtree(t, small, order, cell_at, ref_lo, ref_hi, ref_weight, children, node_parent,
                            node_counter, refs, ref_cell, spill_refs, spill_cells, count, weight, lo, hi, left_cost,
                            stack_node, stack_range, stack_lo, stack_hi)


def small_builder_threads(device, n: int) -> int:
    """Threads of the small-node launch over n references (grid-stride over the nodes, whose count only the
    device knows): one for each small node there can be (each holds two references or more), at most
    SMALL_BUILDER_THREADS_PER_SM a SM. No more: every thread writes its whole local scratch before it looks
    for a node (Warp value-initialises a kernel's local arrays at its top), so HLBVH2's top levels over 2^15
    cluster slots, launched as wide as the level loop's 174,768 threads, wrote some 90 MB of scratch for the
    dragon's few hundred small nodes."""
    if device.is_cpu:
        return 1
    return max(1, min(n // 2, device.sm_count * SMALL_BUILDER_THREADS_PER_SM))


def build_small_nodes(small: SmallTasks, threads: int, order: wp.array, cell_at: wp.array, prim_lo: wp.array,
                      prim_hi: wp.array, weights: wp.array, children: wp.array, node_parent: wp.array,
                      node_counter: wp.array, small_task_refs: int) -> None:
    """Every node of ``small`` (its count read on the device) finished by one of ``threads`` threads, the
    references' ``order`` and cells ``cell_at`` as the levels left them."""
    if not 1 <= small_task_refs <= SMALL_TASK_REFS:
        raise ValueError(f"grid SAH: small nodes of {small_task_refs} references; at most {SMALL_TASK_REFS}")
    wp.launch(build_small_subtrees, dim=threads, device=order.device,
              inputs=[small, threads, order, cell_at, prim_lo, prim_hi, weights, children, node_parent,
                      node_counter])
