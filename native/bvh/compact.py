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

from .layout import NO_PARENT, leaf_first

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile


@wp.kernel
def mark_reachable(node_parent: wp.array(dtype=int), reachable: wp.array(dtype=int)):
    i = wp.tid()
    reachable[i] = wp.where(i == 0 or node_parent[i] != NO_PARENT, 1, 0)


@wp.kernel
def renumber_nodes(children: wp.array2d(dtype=int), reachable: wp.array(dtype=int),
                   new_index: wp.array(dtype=int), out_children: wp.array2d(dtype=int),
                   out_node_parent: wp.array(dtype=int), leaf_parent: wp.array(dtype=int)):
    """Node i (if kept) moves to new_index[i]; its children follow, and their parent links with them."""
    i = wp.tid()
    if reachable[i] == 0:
        return
    j = new_index[i]
    if i == 0:
        out_node_parent[0] = NO_PARENT
    for side in range(2):
        child = children[i, side]
        if child >= 0:
            moved = new_index[child]
            out_children[j, side] = moved
            out_node_parent[moved] = j * 2 + side
        else:
            out_children[j, side] = child
            leaf_parent[leaf_first(child)] = j * 2 + side


def compact_nodes(children: wp.array, node_parent: wp.array, leaf_parent: wp.array,
                  report: list | None = None) -> tuple[wp.array, wp.array]:
    """(children, node_parent) of the reachable nodes only, renumbered; ``leaf_parent`` is rewritten in
    place. With ``report``, appends the bytes this step holds at its peak besides its inputs."""
    device = children.device
    count = int(children.shape[0])
    reachable = wp.empty(count, dtype=int, device=device)
    new_index = wp.empty(count, dtype=int, device=device)
    wp.launch(mark_reachable, dim=count, inputs=[node_parent, reachable], device=device)
    wp.utils.array_scan(reachable, new_index, inclusive=False)
    kept = int(new_index[count - 1:count].numpy()[0]) + int(reachable[count - 1:count].numpy()[0])
    out_children = wp.empty((kept, 2), dtype=int, device=device)
    out_node_parent = wp.empty(kept, dtype=int, device=device)
    wp.launch(renumber_nodes, dim=count, device=device,
              inputs=[children, reachable, new_index, out_children, out_node_parent, leaf_parent])
    if report is not None:
        report.append(reachable.capacity + new_index.capacity + out_children.capacity + out_node_parent.capacity)
    return out_children, out_node_parent
