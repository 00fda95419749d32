"""HLBVH2's bottom levels as the paper builds them (Garanzha, Pantaleoni and McAllister, "Simpler and Faster
HLBVH with Work Queues", HPG 2011): top down, one level per round, from a work queue. The queue starts with
one task per cluster (its sorted range); a task splits its range where the highest Morton bit differs inside
it (found by binary search), hangs one-primitive halves as leaves and appends the others to the next level's
queue through one atomic counter. One queue in, one out, no prefix sums or compaction between levels.

Internal node s is the one that splits after sorted position s (as in ``climb``): nodes need no counter, the
splits between clusters stay free for the top levels, and the tree comes out node for node the same as the
climb's (a test holds the two to that). It is kept next to the climb, which builds the same nodes with their
boxes in one pass and no rounds, to measure the two against each other (``bench_bvh``, ``profile_build``).
"""

from __future__ import annotations

import warp as wp

from ..intrinsics import aggregated_increment
from .climb import common_prefix
from .layout import buffer_bytes, encode_leaf
from .level_loop import LEVEL, LevelLoop

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile

# Each level below a cluster root consumes at least one bit of the index-extended code (15 Morton bits left
# under a 15-bit cluster, then at most 31 index bits where codes tie): 64 levels never run out.
QUEUE_LEVELS = 64
QUEUE_LAUNCH_THREADS = 1 << 18  # fixed size of a round's launch (grid-stride beyond it)


@wp.func
def highest_bit_split(keys: wp.array(dtype=int), n: int, first: int, last: int) -> int:
    """Split of the radix-tree node [first, last] (first < last): the last sorted position whose code shares
    more leading bits with ``first``'s than ``last``'s does (Karras 2012's binary search)."""
    node_prefix = common_prefix(keys, n, first, last)
    split = int(0)
    step = last - first
    while step > 1:
        step = (step + 1) // 2
        probe = first + split + step
        if probe < last and common_prefix(keys, n, first, probe) > node_prefix:
            split += step
    return first + split


@wp.kernel
def seed_cluster_tasks(cluster_count: wp.array(dtype=int), cluster_first: wp.array(dtype=int),
                       cluster_last: wp.array(dtype=int), level_counts: wp.array(dtype=int),
                       task_first: wp.array(dtype=int), task_last: wp.array(dtype=int),
                       task_link: wp.array(dtype=int), roots: wp.array(dtype=int)):
    """Level 0's queue: one task per cluster of two primitives or more, linked to its cluster as ``-1 - c``;
    a one-primitive cluster's root is its leaf."""
    c = wp.tid()
    if c >= cluster_count[0]:
        return
    first = cluster_first[c]
    last = cluster_last[c]
    if first == last:
        roots[c] = encode_leaf(first, 1)
        return
    slot = aggregated_increment(level_counts, 0)
    task_first[slot] = first
    task_last[slot] = last
    task_link[slot] = -1 - c


@wp.kernel
def split_queued_ranges(level_counts: wp.array(dtype=int), state: wp.array(dtype=int), threads: int,
                        keys: wp.array(dtype=int), n: int, in_first: wp.array(dtype=int),
                        in_last: wp.array(dtype=int), in_link: wp.array(dtype=int), out_first: wp.array(dtype=int),
                        out_last: wp.array(dtype=int), out_link: wp.array(dtype=int), children: wp.array2d(dtype=int),
                        node_parent: wp.array(dtype=int), roots: wp.array(dtype=int)):
    """One round: every task of the current level becomes internal node ``split``, hung where its link says
    (a parent's child slot, or a cluster's root); halves of one primitive become leaves, the others tasks of
    the next level."""
    level = state[LEVEL]
    for t in range(wp.tid(), level_counts[level], threads):
        first = in_first[t]
        last = in_last[t]
        link = in_link[t]
        split = highest_bit_split(keys, n, first, last)
        if link >= 0:
            children[link >> 1, link & 1] = split
            node_parent[split] = link
        else:
            roots[-1 - link] = split
        for side in range(2):
            lo = wp.where(side == 0, first, split + 1)
            hi = wp.where(side == 0, split, last)
            if lo == hi:
                children[split, side] = encode_leaf(lo, 1)
            else:
                slot = aggregated_increment(level_counts, level + 1)
                out_first[slot] = lo
                out_last[slot] = hi
                out_link[slot] = 2 * split + side


def build_bottom_levels_by_queue(keys: wp.array, cluster_count: wp.array, cluster_first: wp.array,
                                 cluster_last: wp.array, children: wp.array, node_parent: wp.array,
                                 roots: wp.array) -> int:
    """Fill ``children`` and ``node_parent`` (n - 1 slots) with every node inside the clusters, and ``roots``
    with each cluster's root; boxes are left to a refit. Returns the bytes of the queues and counters."""
    device = keys.device
    n = int(keys.shape[0])
    capacity = max(n // 2, 1)  # a level's tasks are disjoint ranges of two primitives or more
    queues = [[wp.empty(capacity, dtype=int, device=device) for _ in range(3)] for _ in range(2)]
    loop = LevelLoop(device, QUEUE_LEVELS, "hlbvh2 bottom levels", root_tasks=0)
    wp.launch(seed_cluster_tasks, dim=int(cluster_first.shape[0]), device=device,
              inputs=[cluster_count, cluster_first, cluster_last, loop.level_counts, *queues[0], roots])
    threads = 1 if device.is_cpu else min(capacity, QUEUE_LAUNCH_THREADS)

    def two_levels():
        for src in range(2):
            wp.launch(split_queued_ranges, dim=threads, device=device,
                      inputs=[loop.level_counts, loop.state, threads, keys, n, *queues[src], *queues[1 - src],
                              children, node_parent, roots])
            loop.advance()

    loop.run(two_levels, modules=[__name__])
    return buffer_bytes(*queues[0], *queues[1], loop.level_counts, loop.state, loop.keep_going)

