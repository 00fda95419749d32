"""The top tree over a mesh's pages: the nodes above the treelets, always resident, as the float four-wide tree the
paged traversal (``trace.py``) walks before it enters a page. ``page_builder.py`` builds it last, from the cut and
the packing."""

from __future__ import annotations

import numpy as np

from ..errors import SceneError
from .pages import NO_CHILD, STACK_DEPTH, TOP_WIDTH, page_ref


def binary_top_tree(tree, treelets, page_of, treelet_root, lo, hi):
    """The top nodes (``treelets.top_nodes``) as a binary tree of their own, node 0 the root: children [N, 2] (a
    top node's index, or a page reference where a treelet hangs), boxes [N, 2, 3] (``lo``, ``hi``: slot boxes)."""
    top = treelets.top_nodes
    top_index = np.full(len(tree.children), -1, np.int64)
    top_index[top] = np.arange(len(top))
    top_children = np.zeros((len(top), 2), np.int64)
    for s in range(2):
        c = tree.children[top, s]
        top_children[:, s] = np.where(c >= 0, top_index[np.maximum(c, 0)], 0)
    in_top = treelets.parent >= 0
    refs = page_ref(page_of, treelet_root)
    top_children[top_index[treelets.parent[in_top]], treelets.side[in_top]] = refs[in_top]
    return (top_children.astype(np.int32), lo[top].astype(np.float32), hi[top].astype(np.float32))


def widen_top(children: np.ndarray, lo: np.ndarray, hi: np.ndarray, room: int = STACK_DEPTH):
    """The binary top tree (children [N, 2], boxes [N, 2, 3]; node 0 the root) as a four-wide one: each wide
    node holds its binary node's children, a top node among them replaced by its own two (two levels in one),
    ``NO_CHILD`` filling the rest. On the 10M boulder field a camera ray walked 31 binary top nodes and 11 page
    nodes: the top tree's walk was most of the traversal, as the resident four-wide tree's is not.

    ``room``: the stack entries the top tree's walk may take. A node's walk pops it and pushes its children, so
    a path stacks one entry more for each child its nodes hold beyond the first. Top down, a node is widened
    where that still leaves room for its subtree kept binary below it (one entry a level), else it stays binary:
    the most-walked levels, near the root, are widened first. ``errors.SceneError`` when even the binary tree
    needs more."""
    if len(children) == 0:
        return (np.zeros((0, TOP_WIDTH), np.int32), np.zeros((0, TOP_WIDTH, 3), np.float32),
                np.zeros((0, TOP_WIDTH, 3), np.float32))
    height = np.ones(len(children), np.int64)  # binary levels from a node down
    order = [0]  # (top nodes parents first, for the heights: breadth first from the root)
    for b in order:
        order.extend(int(c) for c in children[b] if c >= 0)
    for b in reversed(order):
        below = [height[int(c)] for c in children[b] if c >= 0]
        height[b] = 1 + max(below, default=0)
    binary, stacked = [0], [1]  # the wide nodes' binary nodes, and what a walk has stacked on reaching each
    wide_children, wide_lo, wide_hi, deepest = [], [], [], 1
    for b, held in zip(binary, stacked):  # (both grow as it goes: the wide nodes in the order they are made)
        row = np.full(TOP_WIDTH, NO_CHILD, np.int64)
        row_lo = np.zeros((TOP_WIDTH, 3), np.float32)
        row_hi = np.zeros((TOP_WIDTH, 3), np.float32)
        slots = []
        for s in range(2):
            ref = int(children[b, s])
            slots += [(int(children[ref, g]), lo[ref, g], hi[ref, g]) for g in range(2)] if ref >= 0 else \
                [(ref, lo[b, s], hi[b, s])]
        # widened if the walk below still fits when everything below it stays binary (one entry a level)
        below = max((int(height[c]) for c, _, _ in slots if c >= 0), default=0)
        if held + len(slots) - 1 + below > room:
            slots = [(int(children[b, s]), lo[b, s], hi[b, s]) for s in range(2)]
        for k, (child, child_lo, child_hi) in enumerate(slots):
            if child >= 0:  # a top node below: a wide node of its own
                binary.append(child)
                stacked.append(held + len(slots) - 1)
                child = len(binary) - 1
            row[k], row_lo[k], row_hi[k] = child, child_lo, child_hi
        deepest = max(deepest, held + len(slots) - 1)
        wide_children.append(row)
        wide_lo.append(row_lo)
        wide_hi.append(row_hi)
    if deepest > room:
        raise SceneError("paged meshes", f"their tree needs a traversal stack of {deepest} entries above its pages, "
                                         f"more than the {room} the paged traversal leaves: try another BVH builder")
    return np.asarray(wide_children, np.int32), np.asarray(wide_lo), np.asarray(wide_hi)
