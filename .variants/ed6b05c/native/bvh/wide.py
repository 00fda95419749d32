"""Four-wide BVH for the tracer, collapsed from any builder's binary tree (``Bvh2``).

Why: a binary tree costs one loop iteration, one stack operation and one dependent memory fetch per
two boxes; a four-wide node tests four boxes per fetch, so a ray takes about half the steps with more
independent work in each (Wald et al., "Getting Rid of Packets", 2008; Ylitie et al., "Efficient
Incoherent Ray Traversal on GPUs Through Compressed Wide BVHs", HPG 2017, go to eight with quantised
boxes).

Collapse (top down, one launch per wide level, as the binary builders' work queues, in ``level_loop``): the
SAH-optimal choice of wide nodes and leaves over the binary tree (``wide_sah``: binary subtrees of up to
four contiguous primitives may become one leaf, where the builders leave one primitive a leaf). Leaves are
ranges of the binary tree's leaf order, so ``prim_order`` and the leaf-ordered triangle corners are shared.
(Embree's greedy rule, opening the largest child until four, keeps every binary leaf and costs more.)

Layout, per wide node w (``nodes`` vec4 [NODE_ROWS * W], 112 bytes a node):
    rows 0-5: lo.x, hi.x, lo.y, hi.y, lo.z, hi.z of the four children (one child per component), float32
              copies of the binary boxes
    row 6:    the four child codes as float bits: >= 0 a wide node, < 0 a leaf code (``encode_leaf``),
              EMPTY_CHILD for an unused slot, whose box is [EMPTY_SLOT_BOUND, -EMPTY_SLOT_BOUND] on every
              axis: inverted so far beyond any coordinate that every ray misses it (traversal tests no codes)
Boxes quantised to 8 bits in each node's frame (64 bytes a node, as Ylitie et al.'s) were the layout from
fba49ca to session 6: the same run on an H100 measured them 11% slower for diffuse and 9% for camera rays
on the dragon (the decode costs more than the bytes it saves there), so the float boxes came back.
``sources`` int [4 * W]: the binary edge (node * 2 + side) each slot's box is copied from, so a refit
of the binary tree refreshes the wide boxes with one launch (``refresh_wide_boxes``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..intrinsics import aggregated_increment, float_as_int, int_as_float
from .layout import Bvh2, half_area
from .level_loop import LEVEL, LevelLoop
from .wide_sah import LEAF_BIT, MAX_WIDE_LEAF, WideChoice, make_sah_slots, node_split, slots_split

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

WIDTH = 4
NODE_ROWS = 7
CODES_ROW = 6
EMPTY_CHILD = -2147483648  # INT_MIN: no leaf code ~(first << 4 | count - 1) reaches it
NO_SOURCE = -1
# An empty slot's box: lo = +EMPTY_SLOT_BOUND, hi = -EMPTY_SLOT_BOUND on each axis. Whatever the ray's signs,
# the plane it enters by lies on the far side of its origin and the one it leaves by on the near side
# (for |origin| < EMPTY_SLOT_BOUND), so on every axis the entry distance is positive (or +inf) and the exit
# negative (or -inf): no far-distance scale turns that into a hit, and no ray pushes EMPTY_CHILD.
EMPTY_SLOT_BOUND = 3.0e38
MAX_LEVELS = 4096
LEVEL_LAUNCH_THREADS = 1 << 18


@dataclass
class WideBvh4:
    nodes: wp.array  # vec4 [NODE_ROWS * W]
    sources: wp.array  # int32 [width * W]: each slot's binary edge
    depth: int  # wide levels from the root to the deepest wide node
    width: ClassVar[int] = WIDTH

    @property
    def node_count(self) -> int:
        return int(self.sources.shape[0]) // self.width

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
def write_wide_node(nodes: wp.array(dtype=wp.vec4), w: int, lo0: wp.vec3, hi0: wp.vec3, lo1: wp.vec3, hi1: wp.vec3,
                    lo2: wp.vec3, hi2: wp.vec3, lo3: wp.vec3, hi3: wp.vec3, codes: wp.vec4i):
    """Node w's rows from its four child boxes (one child per component) and codes."""
    base = NODE_ROWS * w
    nodes[base + 0] = wp.vec4(lo0[0], lo1[0], lo2[0], lo3[0])
    nodes[base + 1] = wp.vec4(hi0[0], hi1[0], hi2[0], hi3[0])
    nodes[base + 2] = wp.vec4(lo0[1], lo1[1], lo2[1], lo3[1])
    nodes[base + 3] = wp.vec4(hi0[1], hi1[1], hi2[1], hi3[1])
    nodes[base + 4] = wp.vec4(lo0[2], lo1[2], lo2[2], lo3[2])
    nodes[base + 5] = wp.vec4(hi0[2], hi1[2], hi2[2], hi3[2])
    nodes[base + CODES_ROW] = wp.vec4(int_as_float(codes[0]), int_as_float(codes[1]), int_as_float(codes[2]),
                                      int_as_float(codes[3]))


@wp.func
def edge_box(children: wp.array(dtype=wp.vec2i), bounds: wp.array(dtype=wp.vec4), e: int):
    """The box of binary edge e (node * 2 + side), or the empty slot's (EMPTY_SLOT_BOUND) for NO_SOURCE."""
    if e == NO_SOURCE:
        return wp.vec3(EMPTY_SLOT_BOUND), wp.vec3(-EMPTY_SLOT_BOUND)
    return binary_child_box(bounds, e / 2, e % 2)


@wp.func
def write_wide_slots(nodes: wp.array(dtype=wp.vec4), w: int, children: wp.array(dtype=wp.vec2i),
                     bounds: wp.array(dtype=wp.vec4), edges: wp.vec4i, codes: wp.vec4i):
    """Wide node w from its four slots: each slot's binary edge gives its box, beside the slot's child
    code."""
    lo0, hi0 = edge_box(children, bounds, edges[0])
    lo1, hi1 = edge_box(children, bounds, edges[1])
    lo2, hi2 = edge_box(children, bounds, edges[2])
    lo3, hi3 = edge_box(children, bounds, edges[3])
    write_wide_node(nodes, w, lo0, hi0, lo1, hi1, lo2, hi2, lo3, hi3, codes)


sah_slots = make_sah_slots(WIDTH, wp.vec4i, node_split, slots_split, NO_SOURCE, EMPTY_CHILD)


@wp.func
def queue_wide_child(code: int, wide_counter: wp.array(dtype=int), level_counts: wp.array(dtype=int),
                     out_level: int, out_wide: wp.array(dtype=int), out_binary: wp.array(dtype=int)) -> int:
    """A wide node's child slot code: a leaf's as it is; an internal binary node's becomes a new wide node,
    queued (with the binary node it is filled from) for the next level."""
    if code < 0:
        return code
    child = aggregated_increment(wide_counter, 0)
    task = aggregated_increment(level_counts, out_level)
    out_wide[task] = child
    out_binary[task] = code
    return child


@wp.func
def collapse_one(w: int, binary_node: int, children: wp.array(dtype=wp.vec2i), bounds: wp.array(dtype=wp.vec4),
                 choice: wp.array(dtype=int), span: wp.array(dtype=int),
                 nodes: wp.array(dtype=wp.vec4), sources: wp.array(dtype=int), wide_counter: wp.array(dtype=int),
                 out_wide: wp.array(dtype=int), out_binary: wp.array(dtype=int), level_counts: wp.array(dtype=int),
                 out_level: int):
    """Fill wide node w from binary node ``binary_node`` by ``wide_sah``'s choice; queue its internal children
    for the next level."""
    edges, codes, count = sah_slots(binary_node, children, choice, span)
    for k in range(WIDTH):
        sources[WIDTH * w + k] = edges[k]
        codes[k] = queue_wide_child(codes[k], wide_counter, level_counts, out_level, out_wide, out_binary)
    write_wide_slots(nodes, w, children, bounds, edges, codes)


@wp.kernel
def collapse_level(level_counts: wp.array(dtype=int), state: wp.array(dtype=int), threads: int,
                   in_wide: wp.array(dtype=int),
                   in_binary: wp.array(dtype=int), children: wp.array(dtype=wp.vec2i),
                   bounds: wp.array(dtype=wp.vec4), choice: wp.array(dtype=int), span: wp.array(dtype=int),
                   nodes: wp.array(dtype=wp.vec4), sources: wp.array(dtype=int),
                   wide_counter: wp.array(dtype=int), out_wide: wp.array(dtype=int),
                   out_binary: wp.array(dtype=int)):
    level = state[LEVEL]
    for task in range(wp.tid(), level_counts[level], threads):
        collapse_one(in_wide[task], in_binary[task], children, bounds, choice, span, nodes, sources, wide_counter,
                     out_wide, out_binary, level_counts, level + 1)


@wp.kernel
def refresh_wide_boxes(sources: wp.array(dtype=int), children: wp.array(dtype=wp.vec2i),
                       bounds: wp.array(dtype=wp.vec4), nodes: wp.array(dtype=wp.vec4)):
    """After a refit of the binary tree: rewrite each wide node from its slots' binary edges (one thread
    per wide node, which owns its rows)."""
    w = wp.tid()
    row = nodes[NODE_ROWS * w + CODES_ROW]
    codes = wp.vec4i(float_as_int(row[0]), float_as_int(row[1]), float_as_int(row[2]), float_as_int(row[3]))
    edges = wp.vec4i(sources[WIDTH * w + 0], sources[WIDTH * w + 1], sources[WIDTH * w + 2], sources[WIDTH * w + 3])
    write_wide_slots(nodes, w, children, bounds, edges, codes)


def collapse_to_wide(tree: Bvh2, max_leaf: int = MAX_WIDE_LEAF) -> WideBvh4:
    """The four-wide tree over ``tree``'s primitives (same ``prim_order``): wide nodes and leaves of up to
    ``max_leaf`` primitives chosen by the SAH (``wide_sah``), filled level by level. (Filled without levels,
    each binary node finding its place from its ancestors' choices, it was as fast on the dragon and 3x slower
    on 12.7M triangles, H100 session 6: 2.21 against 2.08 ms, 26.8 against 9.1.)"""
    chosen = WideChoice(tree, max_leaf)
    nodes, sources, depth = collapse_by_levels(tree, collapse_level, __name__, NODE_ROWS, WIDTH, chosen.choice,
                                               chosen.span, "collapse_to_wide")
    return WideBvh4(nodes, sources, depth)


def collapse_by_levels(tree: Bvh2, level_kernel: wp.Kernel, module: str, node_rows: int, width: int,
                       choice: wp.array, span: wp.array, name: str):
    """Wide nodes filled top down from (wide node 0, binary root 0), one launch of ``level_kernel`` (this
    module's ``collapse_level`` signature, in Warp module ``module``) per level in ``level_loop``. Returns
    (nodes, sources, depth), trimmed to the nodes made."""
    device = tree.children.device
    capacity = max(tree.node_count, 1)
    children = tree.children.view(wp.vec2i) if tree.children.ndim == 2 else tree.children
    bounds = tree.bounds.view(wp.vec4) if tree.bounds.ndim == 2 else tree.bounds
    nodes = wp.empty(node_rows * capacity, dtype=wp.vec4, device=device)
    sources = wp.empty(width * capacity, dtype=int, device=device)
    queues = [(wp.zeros(capacity, dtype=int, device=device), wp.zeros(capacity, dtype=int, device=device))
              for _ in range(2)]
    loop = LevelLoop(device, MAX_LEVELS, name)  # queue 0 holds (wide 0, binary root 0)
    wide_counter = wp.full(1, 1, dtype=int, device=device)  # a device fill, not a copy from host memory (capturable)
    threads = 1 if device.is_cpu else min(capacity, LEVEL_LAUNCH_THREADS)

    def two_levels():
        for p in range(2):
            wp.launch(level_kernel, dim=threads, device=device,
                      inputs=[loop.level_counts, loop.state, threads, queues[p][0], queues[p][1], children, bounds,
                              choice, span, nodes, sources, wide_counter, queues[1 - p][0], queues[1 - p][1]])
            loop.advance()

    loop.run(two_levels, modules=[module])
    loop.check()
    depth = int(loop.state.numpy()[LEVEL])  # the first level without tasks
    count = int(wide_counter.numpy()[0])
    return wp.clone(nodes[:node_rows * count]), wp.clone(sources[:width * count]), depth


def refresh_wide(tree: Bvh2, wide: WideBvh4) -> None:
    """Copy refit boxes of ``tree`` into the wide tree collapsed from it (same topology)."""
    bounds = tree.bounds.view(wp.vec4) if tree.bounds.ndim == 2 else tree.bounds
    children = tree.children.view(wp.vec2i) if tree.children.ndim == 2 else tree.children
    wp.launch(refresh_wide_boxes, dim=wide.node_count, inputs=[wide.sources, children, bounds, wide.nodes],
              device=wide.nodes.device)
