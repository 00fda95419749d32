"""Float64 structural checks of a Bvh2, shared by every builder's tests."""

from __future__ import annotations

import numpy as np

from native.bvh.layout import HostBvh2


def check_tree(tree: HostBvh2, prim_lo: np.ndarray, prim_hi: np.ndarray) -> None:
    """Every primitive reachable exactly once; each slot's box contains its subtree (float64)."""
    lo, hi = tree.child_boxes()
    n = len(prim_lo)
    seen = np.zeros(n, np.int64)
    nodes = len(tree.children)
    reached = np.zeros(nodes, np.int64)
    stack = [0]
    reached[0] = 1
    while stack:
        node = stack.pop()
        for side in (0, 1):
            c = int(tree.children[node, side])
            box_lo, box_hi = lo[node, side], hi[node, side]
            if c >= 0:
                assert 0 < c < nodes, f"child {c} out of range"
                reached[c] += 1
                stack.append(c)
                assert (lo[c].min(axis=0) >= box_lo).all() and (hi[c].max(axis=0) <= box_hi).all(), \
                    f"node {node} slot {side} does not contain its child {c}"
            else:
                code = ~c
                first, count = code >> 4, (code & 15) + 1
                prims = tree.prim_order[first:first + count]
                if n == 1 and side == 1:
                    continue  # a one-primitive tree repeats its leaf in the second slot
                seen[prims] += 1
                assert (prim_lo[prims] >= box_lo).all() and (prim_hi[prims] <= box_hi).all(), \
                    f"leaf at node {node} slot {side} does not contain its primitives"
    assert reached.max() == 1, "no internal node is reached twice"
    assert (seen == 1).all(), f"{int((seen == 0).sum())} primitives unreachable, {int((seen > 1).sum())} repeated"
    assert np.allclose(tree.root_box[0], prim_lo.min(axis=0)) and np.allclose(tree.root_box[1], prim_hi.max(axis=0))
