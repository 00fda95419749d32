"""Four-wide BVH for the tracer, collapsed from any builder's binary tree (``Bvh2``).

Why: a binary tree costs one loop iteration, one stack operation and one dependent memory fetch per
two boxes; a four-wide node tests four boxes per fetch, so a ray takes about half the steps with more
independent work in each (Wald et al., "Getting Rid of Packets", 2008; Ylitie et al., "Efficient
Incoherent Ray Traversal on GPUs Through Compressed Wide BVHs", HPG 2017, go to eight with quantised
boxes).

Collapse (top down, one launch per wide level, as the binary builders' work queues, in ``level_loop``): a wide node starts
from a binary node's two children and repeatedly opens the internal child of largest surface area until
it has four children or only leaves (the greedy rule of Embree's BVH4 builders). Leaves and the leaf
order are the binary tree's, so ``prim_order`` and the leaf-ordered triangle corners are shared.

Layout, per wide node w (``nodes`` vec4 [NODE_ROWS * W]):
    rows 0-5: lo.x, hi.x, lo.y, hi.y, lo.z, hi.z of the four children (one child per component)
    row 6:    the four child codes as float bits: >= 0 a wide node, < 0 a leaf code (``encode_leaf``),
              EMPTY_CHILD for an unused slot
``sources`` int [4 * W]: the binary edge (node * 2 + side) each slot's box is copied from, so a refit
of the binary tree refreshes the wide boxes with one launch (``refresh_wide_boxes``).
"""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from ..intrinsics import aggregated_increment, float_as_int, int_as_float
from .layout import Bvh2, half_area
from .level_loop import LEVEL, LevelLoop

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile

WIDTH = 4
NODE_ROWS = 7
EMPTY_CHILD = -2147483648  # INT_MIN: no leaf code ~(first << 4 | count - 1) reaches it
NO_SOURCE = -1
MAX_LEVELS = 4096
LEVEL_LAUNCH_THREADS = 1 << 18


@dataclass
class WideBvh4:
    nodes: wp.array  # vec4 [NODE_ROWS * W]
    sources: wp.array  # int32 [4 * W]
    depth: int  # wide levels from the root to the deepest wide node

    @property
    def node_count(self) -> int:
        return int(self.sources.shape[0]) // WIDTH

    @property
    def nbytes(self) -> int:
        return self.nodes.capacity + self.sources.capacity


@wp.func
def binary_child_box(bounds: wp.array(dtype=wp.vec4), node: int, side: int):
    n0 = bounds[3 * node + 0]
    n1 = bounds[3 * node + 1]
    n2 = bounds[3 * node + 2]
    if side == 0:
        return wp.vec3(n0[0], n0[2], n2[0]), wp.vec3(n0[1], n0[3], n2[1])
    return wp.vec3(n1[0], n1[2], n2[2]), wp.vec3(n1[1], n1[3], n2[3])


@wp.func
def write_wide_slot(nodes: wp.array(dtype=wp.vec4), w: int, k: int, lo: wp.vec3, hi: wp.vec3, code: int):
    base = NODE_ROWS * w
    for axis in range(3):
        row_lo = nodes[base + 2 * axis]
        row_hi = nodes[base + 2 * axis + 1]
        row_lo[k] = lo[axis]
        row_hi[k] = hi[axis]
        nodes[base + 2 * axis] = row_lo
        nodes[base + 2 * axis + 1] = row_hi
    codes = nodes[base + 6]
    codes[k] = int_as_float(code)
    nodes[base + 6] = codes


@wp.func
def collapse_one(w: int, binary_node: int, children: wp.array(dtype=wp.vec2i), bounds: wp.array(dtype=wp.vec4),
                 nodes: wp.array(dtype=wp.vec4), sources: wp.array(dtype=int), wide_counter: wp.array(dtype=int),
                 out_wide: wp.array(dtype=int), out_binary: wp.array(dtype=int), level_counts: wp.array(dtype=int),
                 out_level: int):
    """Fill wide node w from binary node ``binary_node``; queue its internal children for the next level."""
    edges = wp.vec4i(binary_node * 2, binary_node * 2 + 1, NO_SOURCE, NO_SOURCE)
    pair = children[binary_node]
    count = int(2)
    if pair[0] == pair[1]:  # a one-primitive tree repeats its leaf in both slots
        edges[1] = NO_SOURCE
        count = 1
    # Open the internal child of largest area until four children (or only leaves) remain.
    for _round in range(WIDTH - 2):
        best = int(-1)
        best_area = float(-1.0)
        for k in range(WIDTH):
            if k < count:
                e = edges[k]
                code = children[e / 2][e % 2]
                if code >= 0:
                    lo, hi = binary_child_box(bounds, e / 2, e % 2)
                    a = half_area(lo, hi)
                    if a > best_area:
                        best_area = a
                        best = k
        if best >= 0:
            opened = children[edges[best] / 2][edges[best] % 2]
            edges[best] = opened * 2
            edges[count] = opened * 2 + 1
            count += 1
    for k in range(WIDTH):
        e = edges[k]
        sources[WIDTH * w + k] = e
        if e == NO_SOURCE:
            write_wide_slot(nodes, w, k, wp.vec3(1.0), wp.vec3(-1.0), EMPTY_CHILD)
        else:
            lo, hi = binary_child_box(bounds, e / 2, e % 2)
            code = children[e / 2][e % 2]
            if code >= 0:
                child = aggregated_increment(wide_counter, 0)
                slot = aggregated_increment(level_counts, out_level)
                out_wide[slot] = child
                out_binary[slot] = code
                code = child
            write_wide_slot(nodes, w, k, lo, hi, code)


@wp.kernel
def collapse_level(level_counts: wp.array(dtype=int), state: wp.array(dtype=int), threads: int,
                   in_wide: wp.array(dtype=int),
                   in_binary: wp.array(dtype=int), children: wp.array(dtype=wp.vec2i),
                   bounds: wp.array(dtype=wp.vec4), nodes: wp.array(dtype=wp.vec4), sources: wp.array(dtype=int),
                   wide_counter: wp.array(dtype=int), out_wide: wp.array(dtype=int),
                   out_binary: wp.array(dtype=int)):
    level = state[LEVEL]
    for task in range(wp.tid(), level_counts[level], threads):
        collapse_one(in_wide[task], in_binary[task], children, bounds, nodes, sources, wide_counter, out_wide,
                     out_binary, level_counts, level + 1)


@wp.kernel
def refresh_wide_boxes(sources: wp.array(dtype=int), bounds: wp.array(dtype=wp.vec4), nodes: wp.array(dtype=wp.vec4)):
    """After a refit of the binary tree: copy each wide slot's box from its binary edge (one thread per
    wide node, which owns its rows)."""
    w = wp.tid()
    for k in range(WIDTH):
        e = sources[WIDTH * w + k]
        if e != NO_SOURCE:
            lo, hi = binary_child_box(bounds, e / 2, e % 2)
            code = float_as_int(nodes[NODE_ROWS * w + 6][k])
            write_wide_slot(nodes, w, k, lo, hi, code)


def collapse_to_wide(tree: Bvh2) -> WideBvh4:
    """The four-wide tree over ``tree``'s leaves (same leaf codes, same ``prim_order``)."""
    device = tree.children.device
    capacity = max(tree.node_count, 1)
    children = tree.children.view(wp.vec2i) if tree.children.ndim == 2 else tree.children
    bounds = tree.bounds.view(wp.vec4) if tree.bounds.ndim == 2 else tree.bounds
    nodes = wp.empty(NODE_ROWS * capacity, dtype=wp.vec4, device=device)
    sources = wp.empty(WIDTH * capacity, dtype=int, device=device)
    queues = [(wp.zeros(capacity, dtype=int, device=device), wp.zeros(capacity, dtype=int, device=device))
              for _ in range(2)]
    loop = LevelLoop(device, MAX_LEVELS, "collapse_to_wide")  # queue 0 holds (wide 0, binary root 0)
    wide_counter = wp.array([1], dtype=int, device=device)
    threads = 1 if device.is_cpu else min(capacity, LEVEL_LAUNCH_THREADS)

    def two_levels():
        for p in range(2):
            wp.launch(collapse_level, dim=threads, device=device,
                      inputs=[loop.level_counts, loop.state, threads, queues[p][0], queues[p][1], children, bounds,
                              nodes, sources, wide_counter, queues[1 - p][0], queues[1 - p][1]])
            loop.advance()

    loop.run(two_levels, modules=[__name__])
    loop.check()
    depth = int(loop.state.numpy()[LEVEL])  # the first level without tasks
    count = int(wide_counter.numpy()[0])
    return WideBvh4(wp.clone(nodes[:NODE_ROWS * count]), wp.clone(sources[:WIDTH * count]), depth)


def refresh_wide(tree: Bvh2, wide: WideBvh4) -> None:
    """Copy refit boxes of ``tree`` into the wide tree collapsed from it (same topology)."""
    bounds = tree.bounds.view(wp.vec4) if tree.bounds.ndim == 2 else tree.bounds
    wp.launch(refresh_wide_boxes, dim=wide.node_count, inputs=[wide.sources, bounds, wide.nodes],
              device=wide.nodes.device)
