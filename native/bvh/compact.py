"""Compaction of a binary tree's internal nodes: the ones a builder left unreachable (inside ranges it
emitted as multi-primitive leaves, or above HLBVH2's clusters) are dropped and the rest renumbered in
order, so the finished tree's boxes take memory only for the nodes a ray can visit.

Why: Karras' radix tree (and so LBVH and HLBVH2's bottom levels) numbers its n - 1 nodes by sorted
position, all of them, whatever the leaf size; with leaves of up to four primitives about three nodes
in four are unreachable, and the boxes (48 bytes a node) are most of a tree's memory.

A node is reachable iff it is the root or its ``node_parent`` names a parent (builders leave -1 on the
others, see ``layout``). New index = exclusive prefix sum of the reachable flags, so the root stays 0.
"""

from __future__ import annotations

import warp as wp

from .layout import NO_PARENT

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile


@wp.kernel
def mark_reachable(node_parent: wp.array(dtype=int)):
    """In place: node_parent becomes 1 for a kept node, 0 for an unreachable one."""
    i = wp.tid()
    node_parent[i] = wp.where(i == 0 or node_parent[i] != NO_PARENT, 1, 0)


@wp.kernel
def renumber_nodes(children: wp.array2d(dtype=int), kept_through: wp.array(dtype=int),
                   out_children: wp.array2d(dtype=int), out_node_parent: wp.array(dtype=int)):
    """Node i, if kept, moves to kept_through[i] - 1 (an inclusive prefix sum of the kept flags); its
    children follow, and their parent links with them."""
    i = wp.tid()
    j = kept_through[i] - 1
    if i > 0:
        if kept_through[i - 1] == kept_through[i]:
            return
    if i == 0:
        out_node_parent[0] = NO_PARENT
    for side in range(2):
        child = children[i, side]
        if child >= 0:
            moved = kept_through[child] - 1
            out_children[j, side] = moved
            out_node_parent[moved] = j * 2 + side
        else:
            out_children[j, side] = child


def compact_nodes(parts: list, report: list | None = None) -> tuple[wp.array, wp.array]:
    """(children, node_parent) of the reachable nodes only, renumbered. ``parts`` = [children, node_parent] is emptied: this step owns them, so the parent links (reused
    for the kept flags) and the old children are freed as soon as they are read. With ``report``, appends
    the bytes held at this step's peak, its inputs included."""
    children, node_parent = parts
    parts.clear()
    device = children.device
    count = int(children.shape[0])
    wp.launch(mark_reachable, dim=count, inputs=[node_parent], device=device)
    kept_through = wp.empty(count, dtype=int, device=device)
    wp.utils.array_scan(node_parent, kept_through, inclusive=True)
    peak = children.capacity + node_parent.capacity + kept_through.capacity
    del node_parent
    kept = int(kept_through[count - 1:count].numpy()[0])
    out_children = wp.empty((kept, 2), dtype=int, device=device)
    out_node_parent = wp.empty(kept, dtype=int, device=device)
    wp.launch(renumber_nodes, dim=count, device=device,
              inputs=[children, kept_through, out_children, out_node_parent])
    if report is not None:
        report.append(max(peak, children.capacity + kept_through.capacity + out_children.capacity
                          + out_node_parent.capacity))
    return out_children, out_node_parent
