"""Four-wide BVH for the tracer, collapsed from any builder's binary tree (``Bvh2``).

Why: a binary tree costs one loop iteration, one stack operation and one dependent memory fetch per
two boxes; a four-wide node tests four boxes per fetch, so a ray takes about half the steps with more
independent work in each (Wald et al., "Getting Rid of Packets", 2008; Ylitie et al., "Efficient
Incoherent Ray Traversal on GPUs Through Compressed Wide BVHs", HPG 2017, go to eight with quantised
boxes).

Collapse (top down, one launch per wide level, as the binary builders' work queues, in ``level_loop``): by
default the SAH-optimal choice of wide nodes and leaves over the binary tree (``wide_sah``: binary
subtrees of a few contiguous primitives may become one leaf); or greedily, a wide node starting from a
binary node's two children and opening the internal child of largest surface area until it has four
children or only leaves (the rule of Embree's BVH4 builders). Leaves are ranges of the binary tree's leaf
order, so ``prim_order`` and the leaf-ordered triangle corners are shared.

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

from ..intrinsics import aggregated_increment, float_as_int, int_as_float
from .layout import Bvh2, half_area
from .level_loop import LEVEL, LevelLoop
from .wide_sah import LEAF_BIT, MAX_WIDE_LEAF, WideChoice, make_sah_slots, node_split, slots_split

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile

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


def make_greedy_slots(width: int, vector):
    """The greedy collapse's choice of children for ``width`` slots (``vector``: the int vector of that length),
    one function for the four- and the eight-wide trees."""

    @wp.func
    def greedy_slots(binary_node: int, children: wp.array(dtype=wp.vec2i), bounds: wp.array(dtype=wp.vec4)):
        """The binary edges under ``binary_node`` that fill a wide node when the internal child of largest area
        is opened until ``width`` children (or only leaves) remain: (edges, their child codes, count)."""
        edges = vector(NO_SOURCE)
        edges[0] = binary_node * 2
        edges[1] = binary_node * 2 + 1
        pair = children[binary_node]
        count = int(2)
        if pair[0] == pair[1]:  # a one-primitive tree repeats its leaf in both slots
            edges[1] = NO_SOURCE
            count = 1
        for _round in range(width - 2):
            best = int(-1)
            best_area = float(-1.0)
            for k in range(width):
                if k < count:
                    e = edges[k]
                    if children[e / 2][e % 2] >= 0:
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
        codes = vector(EMPTY_CHILD)
        for k in range(width):
            if k < count:
                codes[k] = children[edges[k] / 2][edges[k] % 2]
        return edges, codes, count

    return greedy_slots


greedy_slots = make_greedy_slots(WIDTH, wp.vec4i)


sah_slots = make_sah_slots(WIDTH, wp.vec4i, node_split, slots_split, NO_SOURCE, EMPTY_CHILD)


@wp.func
def queue_wide_child(code: int, wide_counter: wp.array(dtype=int), level_counts: wp.array(dtype=int),
                     out_level: int, out_wide: wp.array(dtype=int), out_binary: wp.array(dtype=int)) -> int:
    """A wide node's child slot code: a leaf's as it is; an internal binary node's becomes a new wide node,
    queued (with the binary node it is filled from) for the next level. Both widths' collapses."""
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
    """Fill wide node w from binary node ``binary_node`` (by ``wide_sah``'s choice, or greedily when
    ``choice`` is empty); queue its internal children for the next level."""
    edges = wp.vec4i(NO_SOURCE)
    codes = wp.vec4i(EMPTY_CHILD)
    count = int(0)
    if choice.shape[0] > 0:
        edges, codes, count = sah_slots(binary_node, children, choice, span)
    else:
        edges, codes, count = greedy_slots(binary_node, children, bounds)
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


MAX_PATH = 256  # binary depth the levelless collapse walks; deeper trees collapse level by level
# The path is kept as its sides, a bit a step (each step down reads the child anyway): 32 bytes a thread that
# Warp zero-fills when the kernel makes them, where the links themselves were 1 KB a thread, 871 MB
# written on the dragon's 871K threads before any work (session 9).
PATH_WORDS = MAX_PATH // 32


@wp.func
def resolved_share(node: int, share: int, choice: wp.array(dtype=int)) -> int:
    """The children a binary node spread over ``share`` slots really fills: cost(n, j) may take
    cost(n, j - 1) (``slots_split`` 0), down to 1 (the node is one slot: a wide node or a merged leaf)."""
    j = share
    while j > 1 and slots_split(choice[node], j) == 0:
        j -= 1
    return j


@wp.kernel
def mark_wide_nodes(children: wp.array(dtype=wp.vec2i), node_parent: wp.array(dtype=int), choice: wp.array(dtype=int),
                    is_wide: wp.array(dtype=int), wide_depth: wp.array(dtype=int), too_deep: wp.array(dtype=int)):
    """Whether binary node x becomes a wide node under ``wide_sah``'s choice, and at which wide depth: its
    share of slots is decided by its ancestors only, so x walks up to the root and replays their choices
    down its path (no level-by-level queue). The root is a wide node; a node whose resolved share is one
    slot is one too unless it was chosen as a leaf; inside a merged leaf nothing is."""
    x = wp.tid()
    is_wide[x] = 0
    if x != 0 and node_parent[x] < 0:
        return  # unreachable
    sides = wp.zeros(shape=PATH_WORDS, dtype=wp.uint32)  # bit k: the side of the k-th link from x up
    length = int(0)
    node = x
    while node != 0:
        if length == MAX_PATH:
            too_deep[0] = 1
            return
        link = node_parent[node]
        sides[length >> 5] = sides[length >> 5] | (wp.uint32(link & 1) << wp.uint32(length & 31))
        length += 1
        node = link >> 1
    depth = int(1)  # the root: wide level 1
    share = int(1)  # the root is a wide node whatever its share
    wide = bool(True)
    k = length - 1
    parent = int(0)  # the root; each step's child is the next step's parent
    while k >= 0:
        side = int((sides[k >> 5] >> wp.uint32(k & 31)) & wp.uint32(1))
        j = share
        if not wide:
            j = resolved_share(parent, share, choice)
        if j == 1 and not wide:  # a one-slot node that is no wide node: a merged leaf
            return
        split = int(0)
        if wide:
            split = node_split(choice[parent])
            j = WIDTH
        else:
            split = slots_split(choice[parent], j)
        share = wp.where(side == 0, split, j - split)
        c = children[parent][side]
        wide = bool(False)
        if resolved_share(c, share, choice) == 1 and (choice[c] & LEAF_BIT) == 0:
            wide = bool(True)
            depth += 1
        parent = c
        k -= 1
    if x == 0 or wide:
        is_wide[x] = 1
        wp.atomic_max(wide_depth, 0, depth)


@wp.kernel
def fill_wide_nodes(is_wide: wp.array(dtype=int), wide_index: wp.array(dtype=int), children: wp.array(dtype=wp.vec2i),
                    bounds: wp.array(dtype=wp.vec4), choice: wp.array(dtype=int), span: wp.array(dtype=int),
                    nodes: wp.array(dtype=wp.vec4), sources: wp.array(dtype=int)):
    """Each binary node that is a wide node fills its wide node (index: exclusive prefix sum of the flags,
    so the root is wide node 0) from its slots; internal slots name their wide nodes' indices."""
    x = wp.tid()
    if is_wide[x] == 0:
        return
    w = wide_index[x]
    edges, codes, count = sah_slots(x, children, choice, span)
    for k in range(WIDTH):
        sources[WIDTH * w + k] = edges[k]
        if codes[k] >= 0:
            codes[k] = wide_index[codes[k]]
    write_wide_slots(nodes, w, children, bounds, edges, codes)


@wp.kernel
def count_wide_nodes(is_wide: wp.array(dtype=int), wide_index: wp.array(dtype=int), summary: wp.array(dtype=int)):
    """The wide node count into summary[0], beside the depth and the too-deep flag ``mark_wide_nodes`` left in
    summary[1] and [2]: one read-back for the host."""
    last = is_wide.shape[0] - 1
    summary[0] = wide_index[last] + is_wide[last]


def _collapse_by_choice(tree: Bvh2, chosen, children: wp.array, bounds: wp.array):
    """The SAH collapse without levels (``mark_wide_nodes``, a scan, ``fill_wide_nodes``); None when the tree
    is deeper than MAX_PATH (the caller collapses level by level)."""
    device = tree.children.device
    count = tree.node_count
    is_wide = wp.empty(count, dtype=int, device=device)
    summary = wp.zeros(3, dtype=int, device=device)  # wide nodes, depth, too deep
    wp.launch(mark_wide_nodes, dim=count, device=device,
              inputs=[children, tree.node_parent, chosen.choice, is_wide, summary[1:2], summary[2:3]])
    wide_index = wp.empty(count, dtype=int, device=device)
    wp.utils.array_scan(is_wide, wide_index, inclusive=False)
    wp.launch(count_wide_nodes, dim=1, inputs=[is_wide, wide_index, summary], device=device)
    wide_count, depth, too_deep = (int(v) for v in summary.numpy())
    if too_deep:
        return None
    nodes = wp.empty(NODE_ROWS * wide_count, dtype=wp.vec4, device=device)
    sources = wp.empty(WIDTH * wide_count, dtype=int, device=device)
    wp.launch(fill_wide_nodes, dim=count, device=device,
              inputs=[is_wide, wide_index, children, bounds, chosen.choice, chosen.span, nodes, sources])
    return WideBvh4(nodes, sources, depth)


COLLAPSE_METHODS = ("sah", "greedy")


def collapse_to_wide(tree: Bvh2, method: str = "sah", max_leaf: int = MAX_WIDE_LEAF,
                     by_levels: bool = True) -> WideBvh4:
    """The four-wide tree over ``tree``'s primitives (same ``prim_order``): ``sah`` chooses nodes and leaves
    of up to ``max_leaf`` primitives by the SAH (``wide_sah``); ``greedy`` keeps the binary leaves and opens
    the largest child first. Both are filled level by level; ``by_levels=False`` fills the SAH choice without
    levels instead (each binary node finds its place from its ancestors' choices: ``mark_wide_nodes``; trees
    deeper than MAX_PATH still go by levels; same tree, wide nodes numbered otherwise). Measured on an H100 (BENCHMARKS.md, session 6), the level
    loop is as fast on the dragon (2.08 against 2.21 ms) and 3x faster on 12.7M triangles (9.1 against
    26.8 ms): every node's walk up its path is n times the depth of work. On the CPU backend likewise."""
    if method not in COLLAPSE_METHODS:
        raise ValueError(f"collapse_to_wide: unknown method '{method}'; choose one of {COLLAPSE_METHODS}")
    device = tree.children.device
    children = tree.children.view(wp.vec2i) if tree.children.ndim == 2 else tree.children
    bounds = tree.bounds.view(wp.vec4) if tree.bounds.ndim == 2 else tree.bounds
    if method == "sah" and tree.node_count > 0:
        chosen = WideChoice(tree, max_leaf)
        wide = None if by_levels else _collapse_by_choice(tree, chosen, children, bounds)
        if wide is not None:
            return wide
        choice, span = chosen.choice, chosen.span  # a tree deeper than MAX_PATH: level by level below
    else:
        choice = span = wp.empty(0, dtype=int, device=device)
    nodes, sources, depth = collapse_by_levels(tree, collapse_level, __name__, NODE_ROWS, WIDTH, choice, span,
                                               "collapse_to_wide")
    return WideBvh4(nodes, sources, depth)


def collapse_by_levels(tree: Bvh2, level_kernel: wp.Kernel, module: str, node_rows: int, width: int,
                       choice: wp.array, span: wp.array, name: str):
    """Wide nodes filled top down from (wide node 0, binary root 0), one launch of ``level_kernel`` (this
    module's ``collapse_level`` signature, in Warp module ``module``) per level in ``level_loop``: the
    four- and eight-wide collapses' driver. Returns (nodes, sources, depth), trimmed to the nodes made."""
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
