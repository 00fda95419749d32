"""Cutting a builder's tree into pages (``pages.py``'s layout).

Why this layout: a ray that enters a treelet finishes it inside one page, so a page fault costs one upload and the
ray's next fault is in another part of the scene. The cut is top down over the tree a builder made: a node
whose subtree (nodes, triangles, their distinct vertices) fits in a page is a treelet root; the nodes above the
roots are the top tree. Treelets are packed into pages in depth-first order, so neighbours share pages; one
that does not fit where an eighth of a page or more is left is split into its two subtrees (its root joins the top
tree), so pages are about 90% full rather than 70%. Subtrees of at most ``LEAF_TRIANGLES`` (16) triangles
become one leaf: half the nodes of 8-triangle leaves (1M boulder field: 11.5 bytes a triangle against 14.6, 17%
fewer pages moved at the smallest cache, for 3% more time a resident ray; 8% on the 1M terrain; this CPU). A
page's vertices are counted as stored, its treelets' shared ones once, so pages fill up (BENCHMARKS.md's bytes).
Page nodes stay binary: four-wide ones (tried, BENCHMARKS.md's "tried and removed") cost a GPU's walk more than
they saved in bytes. The builder is numpy over whole levels and ranges, with a Python loop only over
treelets (a few hundred thousand at 100M triangles).

Quantized pages (``quantize=True``; ``pages.py``: one grid O + N h for the whole mesh): h is the smallest power
of two that fits in 16 bits the widest treelet and all but the widest ``WIDE_PAGES`` of the pages a first packing
makes; the packer then starts a new page rather than pack one wider (so one page across two distant treelets does
not coarsen every page's grid). Leaves far wider than a page (``WIDE_LEAF``: a ground beside boulders) are left
out of that measure and go to float pages, which hold the snapped positions, so they meet the rest watertight.
The snapped mesh is what is traced: every box (nodes in pages as 16-bit grid offsets, the float top tree) is the
builder's snapped outwards by more than the vertices move (``_snap``), so no hit of the snapped mesh is lost.
"""

from __future__ import annotations

import numpy as np

from ..bvh.layout import HostBvh2, LEAF_COUNT_BITS, LEAF_COUNT_MASK
from .pages import (DEFAULT_PAGE_BYTES, FLOAT_CHILD_WORDS, FLOAT_VERTEX_HALVES, GRID_LIMIT, HEADER_WORDS,
                    ID_DELTA_RANGE, ID_DELTAS, ID_IMPLICIT, ID_WORDS, MAX_DEFERRED, MAX_PAGE_VERTICES, NO_CHILD,
                    NODES_PER_PAGE_REF, QUANTIZED_CHILD_WORDS, QUANTIZED_RANGE, QUANTIZED_VERTEX_HALVES, STACK_DEPTH,
                    PagedMesh, dequantize, page_ref, triangle_words, vertex_words)
from .page_writer import write_pages
from .top_tree import binary_top_tree, widen_top
from .ranges import id_range, spans

LEAF_TRIANGLES = 16  # a subtree of at most this many triangles is one leaf (the most a leaf reference holds)
SNAP_SPARE = 1.0e-3  # grid steps a box is widened beyond h/2: float32 rounding of the snapped points
SPLIT_FILL = 8  # the packer splits a treelet that does not fit when at least 1/SPLIT_FILL of the page is free
WIDE_PAGES = 0.01  # pages a quantized packing may leave narrower than its capacity to keep the grid fine
WIDE_LEAF = 4.0  # a leaf wider than this many typical (median) pages goes to a float page, off the grid


def _leaf_count(code: np.ndarray) -> np.ndarray:
    return ((~code.astype(np.int64)) & LEAF_COUNT_MASK) + 1


class _Tree:
    """The builder's tree as the pager sees it, in flat arrays (numpy over a level at a time, so a tree of
    100M triangles takes seconds): each reachable node's depth, triangle count and collapsed node count, and
    ``ordered``, the triangles depth first, so that every node's and every child slot's triangles are one range
    of it (``start``, ``slot_start``/``slot_count``)."""

    def __init__(self, host: HostBvh2):
        children = self.children = np.asarray(host.children, np.int64)
        size = len(children)
        self.depth = np.full(size, -1, np.int64)
        self.levels, frontier = [], np.zeros(1, np.int64)
        while len(frontier):
            self.depth[frontier] = len(self.levels)
            self.levels.append(frontier)
            kids = children[frontier].reshape(-1)
            frontier = kids[kids >= 0]
        self.count = np.zeros(size, np.int64)
        self.collapsed = np.ones(size, np.int64)  # nodes a treelet keeps of the subtree (LEAF_TRIANGLES collapse)
        self.slot_count = np.zeros((size, 2), np.int64)
        for level in reversed(self.levels):
            kids = children[level]
            inner = kids >= 0
            slot = np.where(inner, self.count[np.maximum(kids, 0)], _leaf_count(kids))
            self.slot_count[level] = slot
            self.count[level] = slot.sum(axis=1)
            big = inner & (slot > LEAF_TRIANGLES)
            self.collapsed[level] = 1 + np.where(big, self.collapsed[np.maximum(kids, 0)], 0).sum(axis=1)
        self.start = np.zeros(size, np.int64)
        self.slot_start = np.zeros((size, 2), np.int64)
        for level in self.levels:
            self.slot_start[level, 0] = self.start[level]
            self.slot_start[level, 1] = self.start[level] + self.slot_count[level, 0]
            kids = children[level]
            inner = kids >= 0
            self.start[kids[inner]] = self.slot_start[level][inner]
        nodes = np.concatenate(self.levels)
        leaf_node, leaf_side = np.nonzero(children[nodes] < 0)
        leaf_node = nodes[leaf_node]
        code = ~children[leaf_node, leaf_side]
        into, _ = spans(self.slot_start[leaf_node, leaf_side], _leaf_count(~code))
        source, _ = spans(code >> LEAF_COUNT_BITS, _leaf_count(~code))
        self.ordered = np.zeros(int(self.count[0]), np.int64)
        self.ordered[into] = np.asarray(host.prim_order, np.int64)[source]
        self.leaf_node, self.leaf_side = leaf_node, leaf_side


def build_pages(host: HostBvh2, positions: np.ndarray, triangles: np.ndarray,
                page_bytes: int = DEFAULT_PAGE_BYTES, quantize: bool = False, on_step=None,
                renumber: list[tuple[int, int]] = ()) -> PagedMesh:
    """Cut ``host`` (a builder's tree over ``triangles``) into pages of ``page_bytes`` (module docstring).
    ``on_step(what)`` is told before each stage (a scene of 100M triangles takes minutes; it may raise to stop).
    ``renumber``: ranges [start, end) of triangle ids (sorted, apart) whose triangles the pages name by new ids
    start, start + 1, ... in page order, so that their pages store no ids (``ID_IMPLICIT``);
    ``PagedMesh.triangle_order`` says which triangle each new id is (the caller reorders its shading arrays
    to match). A range is one mesh's instance: its ids stay its own."""
    step_to = on_step or (lambda what: None)
    page_words = page_bytes // 4
    child_words = QUANTIZED_CHILD_WORDS if quantize else FLOAT_CHILD_WORDS
    halves = QUANTIZED_VERTEX_HALVES if quantize else FLOAT_VERTEX_HALVES
    capacity = page_words - HEADER_WORDS
    smallest = 2 * child_words + int(triangle_words(LEAF_TRIANGLES, ID_WORDS)) + \
        vertex_words(3 * LEAF_TRIANGLES, halves)
    if capacity < smallest:
        raise ValueError(f"a page of {page_bytes} bytes cannot hold one leaf: use at least "
                         f"{4 * (HEADER_WORDS + smallest)}")
    positions = np.asarray(positions, np.float32)
    triangles = np.asarray(triangles, np.int64).reshape(-1, 3)
    step_to("reading the tree")
    tree = _Tree(host)
    corners = triangles[tree.ordered].reshape(-1)
    lo, hi = _slot_boxes(host)
    step_to("cutting it into treelets")
    sizer = _Sizer(tree, corners, capacity, child_words, halves, _IdCoding(_renumbered(tree.ordered, renumber)))
    treelets = _cut(tree, sizer, lo, hi)
    coding = sizer.ids
    splitter = _Splitter(tree, sizer, lo, hi)
    step = _grid_step(positions, treelets, capacity, coding, tree, lo, hi, splitter) if quantize else None
    step_to("packing the pages")
    treelets, page_of, page_start, page_end, float_page = _pack(treelets, capacity, step, coding, halves, splitter)
    # each page's distinct vertices, sorted by id (np.unique over page * V + vertex), and every corner's index
    page_tris = page_end - page_start
    corner_page = np.repeat(np.arange(len(page_start), dtype=np.int64), 3 * page_tris)
    vertex_count = max(len(positions), 1)
    keys, local = np.unique(corner_page * vertex_count + corners, return_inverse=True)
    del corner_page
    vertex_page, vertex_ids = keys // vertex_count, keys % vertex_count
    del keys
    page_vertices = np.bincount(vertex_page, minlength=len(page_start))
    first_vertex = np.cumsum(page_vertices) - page_vertices
    local = local.reshape(-1) - np.repeat(first_vertex, 3 * page_tris)
    grid = None
    if quantize:
        positions, grid, lo, hi = _snap(positions, step, lo, hi)
    step_to("writing the pages")
    nodes = _page_nodes(tree, treelets, page_of, page_start, lo, hi)
    pages = np.zeros((len(page_start), page_words), np.uint32)
    write_pages(pages, nodes, page_start, page_tris, first_vertex, page_vertices, vertex_ids, local, coding,
                positions, grid, float_page)
    if grid is not None:  # the top tree's float boxes: the grid points the snapped boxes sit on
        lo, hi = dequantize(lo, grid[0], grid[1]), dequantize(hi, grid[0], grid[1])
    # the top tree's walk may stack what a page's walk and the set-aside pages leave of the stack
    room = STACK_DEPTH - MAX_DEFERRED - (nodes.levels + 1)
    top_children, top_lo, top_hi = widen_top(*binary_top_tree(tree, treelets, page_of, nodes.treelet_root, lo, hi),
                                             room=room)
    root = 0 if len(top_children) else page_ref(int(page_of[0]), int(nodes.treelet_root[0]))
    order = None
    if renumber:
        order = np.arange(len(triangles), dtype=np.int64)
        order[coding.ids] = tree.ordered
    return PagedMesh(pages, top_children, top_lo, top_hi, root, len(triangles), quantize, positions,
                     0.0 if grid is None else grid[1], order)


def _renumbered(ordered: np.ndarray, ranges: list[tuple[int, int]]) -> np.ndarray:
    """The id each depth-first triangle (``ordered``) is stored under: in each of ``ranges``, the range's ids in
    depth-first order; elsewhere its own."""
    ids = ordered.astype(np.int64)
    if not ranges:
        return ids
    starts, ends = (np.asarray(column, np.int64) for column in zip(*ranges))
    which = np.searchsorted(starts, ordered, side="right") - 1
    inside = np.flatnonzero((which >= 0) & (ordered < ends[np.maximum(which, 0)]))
    group = which[inside]
    by_group = np.argsort(group, kind="stable")  # (depth first within each range)
    counts = np.bincount(group, minlength=len(starts))
    rank = np.arange(len(inside)) - np.repeat(np.cumsum(counts) - counts, counts)
    ids[inside[by_group]] = starts[group[by_group]] + rank
    return ids


class _IdCoding:
    """How a range of the depth-first triangles stores its ``ids``: none where they count up by one
    (``breaks``, a prefix count of the places they do not, finds that in two reads), 16-bit offsets where they
    span at most ID_DELTA_RANGE, else a word each."""

    def __init__(self, ids: np.ndarray):
        self.ids = ids
        self.breaks = np.cumsum(np.r_[0, ids[1:] != ids[:-1] + 1]).astype(np.int64)

    def coding(self, start, end, low, high):
        """The coding of ranges [start, end) (end > start) whose ids' lowest and highest are ``low``, ``high``."""
        implicit = self.breaks[np.asarray(end) - 1] == self.breaks[start]
        return np.where(implicit, ID_IMPLICIT, np.where(np.asarray(high) - low <= ID_DELTA_RANGE, ID_DELTAS, ID_WORDS))

    def of(self, start, count):
        """Each range's coding, from its start and count."""
        low, high = id_range(self.ids, start, count)
        return self.coding(start, start + count, low, high)

    def words_one(self, start: int, end: int, low: int, high: int) -> int:
        """The words one range's ids take (``coding`` and ``id_words`` for one, in the packer's loop)."""
        if self.breaks[end - 1] == self.breaks[start]:
            return 0
        return (end - start + 1) // 2 if high - low <= ID_DELTA_RANGE else end - start


class _Treelets:
    """The cut: treelet roots (a node, or a leaf's child slot) depth first, and the top nodes above them."""

    def __init__(self, parent, side, node, start, count, nodes, vertices, words, box_lo, box_hi, top_nodes):
        order = np.argsort(start, kind="stable")
        self.parent, self.side, self.node = parent[order], side[order], node[order]  # node -1: a leaf slot
        self.start, self.count, self.nodes = start[order], count[order], nodes[order]
        self.vertices, self.words = vertices[order], words[order]
        self.box = (box_lo[order], box_hi[order])  # (unsnapped: the packer's extents)
        self.top_nodes = top_nodes

    def __len__(self) -> int:
        return len(self.start)


class _Sizer:
    """What a treelet rooted at a child slot takes in a page: the nodes it keeps, its distinct vertices and its
    words. Distinct vertices of a range of ``ordered`` triangles are the corners whose previous use of the same
    vertex (``previous``, one stable sort of all corners) lies before the range."""

    def __init__(self, tree: _Tree, corners: np.ndarray, capacity: int, child_words: int, halves: int,
                 ids: "_IdCoding"):
        self.ids = ids
        order = np.argsort(corners, kind="stable")
        self.previous = np.full(len(corners), -1, np.int64)
        same = corners[order[1:]] == corners[order[:-1]]
        self.previous[order[1:][same]] = order[:-1][same]
        self.tree, self.capacity, self.node_words, self.halves = tree, capacity, 2 * child_words, halves

    def nodes(self, node, count):
        """Its collapsed internal nodes, or one node holding a leaf (a leaf slot, or LEAF_TRIANGLES or fewer)."""
        return np.where((node >= 0) & (count > LEAF_TRIANGLES), self.tree.collapsed[np.maximum(node, 0)], 1)

    def vertices(self, start, count):
        """Distinct vertices of each range."""
        index, offsets = spans(3 * start, 3 * count)
        return np.add.reduceat(self.previous[index] < np.repeat(3 * start, 3 * count), offsets)

    def vertices_one(self, start: int, count: int, since: int) -> int:
        """The vertices one range adds to a page holding the triangles [since, start): its distinct ones less
        those used since ``since`` (the packer's loop asks it once a treelet: a slice, where ``spans`` costs ten
        times as much for one range)."""
        return int(np.count_nonzero(self.previous[3 * start:3 * (start + count)] < 3 * since))

    def words(self, nodes, count, vertices, coding):
        return nodes * self.node_words + triangle_words(count, coding) + vertex_words(vertices, self.halves)

    def fit(self, node, start, count):
        """(fits in a page, nodes, vertices, words) of each slot; vertices and id codings are counted only
        where the rest fits."""
        nodes = self.nodes(node, count)
        vertices = np.zeros(len(start), np.int64)
        coding = np.full(len(start), ID_WORDS, np.int64)
        maybe = np.flatnonzero((self.words(nodes, count, 3, ID_IMPLICIT) <= self.capacity) &
                               (nodes < NODES_PER_PAGE_REF))
        if len(maybe):
            vertices[maybe] = self.vertices(start[maybe], count[maybe])
            coding[maybe] = self.ids.of(start[maybe], count[maybe])
        words = self.words(nodes, count, vertices, coding)
        ok = np.zeros(len(start), bool)
        ok[maybe] = (words[maybe] <= self.capacity) & (vertices[maybe] <= MAX_PAGE_VERTICES)
        return ok, nodes, vertices, words


def _cut(tree: _Tree, sizer: _Sizer, lo, hi) -> _Treelets:
    """Top down: a child slot whose subtree (kept nodes, triangles, distinct vertices) fits in a page is a
    treelet; the nodes above the treelets are the top tree. Fitting is monotone (a subtree's parts are at most
    its parent's), so a level at a time only the children of nodes that did not fit are tried. ``lo``, ``hi``:
    the slot boxes (``_slot_boxes``)."""
    root = np.zeros(1, np.int64)
    ok, nodes, vertices, words = sizer.fit(root, root, tree.count[:1])
    if ok[0]:
        none = np.full(1, -1, np.int64)
        return _Treelets(none, none, root, root, tree.count[:1], nodes, vertices, words,
                         *_treelet_boxes(none, none, lo, hi), np.zeros(0, np.int64))
    found, top, frontier = [], [], root
    while len(frontier):
        top.append(frontier)
        parent = np.repeat(frontier, 2)
        side = np.tile(np.arange(2, dtype=np.int64), len(frontier))
        child = tree.children[parent, side]
        node = np.where(child >= 0, child, -1)
        start, count = tree.slot_start[parent, side], tree.slot_count[parent, side]
        ok, nodes, vertices, words = sizer.fit(node, start, count)
        if (~ok & (node < 0)).any():
            raise ValueError("a leaf of the tree does not fit in one page: use larger pages")
        found.append((parent[ok], side[ok], node[ok], start[ok], count[ok], nodes[ok], vertices[ok], words[ok]))
        frontier = node[~ok]
    parts = [np.concatenate(p) for p in zip(*found)]
    top_nodes = np.concatenate(top)
    top_nodes = top_nodes[np.lexsort((tree.depth[top_nodes], tree.start[top_nodes]))]  # depth first
    return _Treelets(*parts, *_treelet_boxes(parts[0], parts[1], lo, hi), top_nodes)


def _slot_boxes(host: HostBvh2):
    """Every child slot's box, float32 [I, 2, 3] lo and hi, from the builder's tree (its boxes are the exact
    min and max of their triangles' corners, as the tests check)."""
    b = host.bounds
    lo = np.empty((len(b), 2, 3), np.float32)
    hi = np.empty((len(b), 2, 3), np.float32)
    lo[:, 0, 0], hi[:, 0, 0], lo[:, 0, 1], hi[:, 0, 1] = b[:, 0, 0], b[:, 0, 1], b[:, 0, 2], b[:, 0, 3]
    lo[:, 1, 0], hi[:, 1, 0], lo[:, 1, 1], hi[:, 1, 1] = b[:, 1, 0], b[:, 1, 1], b[:, 1, 2], b[:, 1, 3]
    lo[:, 0, 2], hi[:, 0, 2], lo[:, 1, 2], hi[:, 1, 2] = b[:, 2, 0], b[:, 2, 1], b[:, 2, 2], b[:, 2, 3]
    return lo, hi


def _treelet_boxes(parent, side, lo, hi):
    """Boxes of treelets rooted at child slots (``parent``, ``side``): the slot's box, or, for the whole tree
    (parent -1), both root slots'."""
    root = parent < 0
    t_lo, t_hi = lo[np.maximum(parent, 0), np.maximum(side, 0)], hi[np.maximum(parent, 0), np.maximum(side, 0)]
    t_lo[root], t_hi[root] = lo[0].min(axis=0), hi[0].max(axis=0)
    return t_lo, t_hi


def _grid_step(positions, treelets: _Treelets, capacity: int, ids: _IdCoding, tree: _Tree, lo, hi, split) -> float:
    """h: the smallest power of two whose 16-bit offsets (two steps spare for rounding) span the widest treelet
    and all but the widest ``WIDE_PAGES`` of the pages a first packing makes without an extent limit, its treelets
    split to fill pages as the real packing's are (a first packing without the splits, 70% full, measured pages
    narrower than the real ones, whose grid then stopped them short: the 1M terrain 12.62 bytes a triangle, 11.42
    so). The widest are packed again narrower (``_pack``), so that one page across distant treelets does not
    coarsen every page's grid. Where some of the builder's leaves are wider than ``WIDE_LEAF`` median pages (a
    few huge triangles: a ground beside boulders), the extents are measured without them and those leaves go to
    float pages, so that they do not coarsen the grid either. And every grid index below GRID_LIMIT. (``lo``,
    ``hi``: slot boxes.)"""
    treelets, page_of, _, _, _ = _pack(treelets, capacity, None, ids, QUANTIZED_VERTEX_HALVES, split)
    t_lo, t_hi = (b.astype(np.float64) for b in treelets.box)
    first = np.flatnonzero(np.r_[True, page_of[1:] != page_of[:-1]])
    page_extent = (np.maximum.reduceat(t_hi, first, axis=0) - np.minimum.reduceat(t_lo, first, axis=0)).max(axis=1)
    widest = float((t_hi - t_lo).max())
    leaf_lo = lo[tree.leaf_node, tree.leaf_side].astype(np.float64)
    leaf_hi = hi[tree.leaf_node, tree.leaf_side].astype(np.float64)
    narrow = (leaf_hi - leaf_lo).max(axis=1) <= WIDE_LEAF * float(np.median(page_extent))
    if not narrow.all():  # the extents over the narrow leaves only
        leaf_page = page_of[np.searchsorted(treelets.start, tree.slot_start[tree.leaf_node, tree.leaf_side],
                                            side="right") - 1][narrow]
        page_lo = np.full((len(first), 3), np.inf)
        page_hi = np.full((len(first), 3), -np.inf)
        np.minimum.at(page_lo, leaf_page, leaf_lo[narrow])
        np.maximum.at(page_hi, leaf_page, leaf_hi[narrow])
        held = np.unique(leaf_page)
        page_extent = (page_hi[held] - page_lo[held]).max(axis=1)
        widest = float((leaf_hi[narrow] - leaf_lo[narrow]).max())
    wide = max(widest, float(np.quantile(page_extent, 1.0 - WIDE_PAGES)))
    span = float((positions.max(axis=0) - positions.min(axis=0)).max())
    step = 2.0 ** np.ceil(np.log2(max(wide, 1e-30) / (QUANTIZED_RANGE - 2)))
    return float(max(step, 2.0 ** np.ceil(np.log2(max(span, 1e-30) / (GRID_LIMIT - 2)))))


def _pack(treelets: _Treelets, capacity: int, step: float | None, ids: _IdCoding, halves: int, split=None):
    """Treelets into pages in depth-first order, a new page when the next one does not fit: its words, its
    vertices (``halves`` 16-bit halves each: with ``split``, the page's distinct vertices, as stored; without, the
    treelets' sum, an upper bound: treelets side by side share their edges' vertices), its triangle ids' words
    (``ids``: none while they count up by one, delta-coded while they span at most ID_DELTA_RANGE, a word each
    once a treelet far from the others in ids joins) and, quantized on grid ``step``, the page's extent. With
    ``split`` (``_Splitter``), a treelet that does not fit where at least 1/SPLIT_FILL of the page is free is
    split into its two subtrees instead (its root joins the top tree), and those are tried in its place: pages
    fill up (70% full without, on the terrains). Returns the treelets as packed, each one's page, and each page's
    range of ``ordered`` triangles (treelets partition it, so a page's triangles are one range)."""
    lo_rows, hi_rows = (b.tolist() for b in treelets.box)
    id_lo, id_hi = id_range(ids.ids, treelets.start, treelets.count)
    added = None if split is None else split.sizer.vertices_one
    fields = zip(treelets.parent.tolist(), treelets.side.tolist(), treelets.node.tolist(), treelets.start.tolist(),
                 treelets.count.tolist(), treelets.nodes.tolist(), treelets.vertices.tolist(),
                 treelets.words.tolist(), lo_rows, hi_rows, id_lo.tolist(), id_hi.tolist())
    work = list(fields)[::-1]  # (popped from the end: depth first)
    packed, page_of, split_nodes = [], [], []
    page, used, used_vertices, used_triangles = 0, 0, 0, 0  # (used: words less the triangle ids')
    widest = np.inf if step is None else (QUANTIZED_RANGE - 2) * step
    page_lo = page_hi = None
    page_ids, page_begin = (0, 0), 0  # the page's lowest and highest id, and its first depth-first triangle
    float_pages, page_float = [], False  # (pages of leaves wider than 16 bits on the grid: float positions)
    while work:
        item = work.pop()
        vertices, lo, hi, start, count = item[6], item[8], item[9], item[3], item[4]
        if max(b - a for a, b in zip(lo, hi)) > widest:  # split down to its leaves, which go to float pages
            if item[2] >= 0 and count > LEAF_TRIANGLES:
                split_nodes.append(item[2])
                work.extend(split.children(item[2])[::-1])
                continue
            words = _float_words(item) - ids.words_one(start, start + count, item[10], item[11]) + count
            if used and (not page_float or used + words > capacity or
                         used_vertices + vertices > MAX_PAGE_VERTICES):
                page, used, used_vertices, used_triangles = page + 1, 0, 0, 0
            packed.append(item)
            page_of.append(page)
            float_pages.append(page)
            used, used_vertices, used_triangles, page_float = used + words, used_vertices + vertices, \
                used_triangles + count, True  # (its ids counted a word each: the most they take)
            continue
        if used and page_float:
            page, used, used_vertices, used_triangles, page_float = page + 1, 0, 0, 0, False
        # (here ``used`` is the page's node and corner words; its ids and vertices are counted for the whole page)
        fixed = item[7] - ids.words_one(start, start + count, item[10], item[11]) - vertex_words(vertices, halves)
        if step is not None and used:
            joined_lo, joined_hi = list(map(min, page_lo, lo)), list(map(max, page_hi, hi))
            too_wide = max(b - a for a, b in zip(joined_lo, joined_hi)) > widest
        else:
            joined_lo, joined_hi, too_wide = lo, hi, False
        joined_ids = (min(page_ids[0], item[10]), max(page_ids[1], item[11])) if used else (item[10], item[11])
        begin = page_begin if used else start
        id_words_joined = ids.words_one(begin, start + count, *joined_ids)
        joined_vertices = vertices if not used else \
            used_vertices + (added(start, count, begin) if added is not None else vertices)
        if used and (too_wide or used + fixed + id_words_joined + vertex_words(joined_vertices, halves) > capacity
                     or joined_vertices > MAX_PAGE_VERTICES):
            free = capacity - used - ids.words_one(page_begin, start, *page_ids) - vertex_words(used_vertices, halves)
            if split is not None and item[2] >= 0 and count > LEAF_TRIANGLES and free >= capacity // SPLIT_FILL:
                split_nodes.append(item[2])
                work.extend(split.children(item[2])[::-1])
                continue
            page, used, used_vertices, used_triangles = page + 1, 0, 0, 0
            joined_lo, joined_hi, joined_ids, begin, joined_vertices = lo, hi, (item[10], item[11]), start, vertices
        packed.append(item)
        page_of.append(page)
        used, used_vertices, used_triangles = used + fixed, joined_vertices, used_triangles + count
        page_lo, page_hi, page_ids, page_begin = joined_lo, joined_hi, joined_ids, begin
    page_of = np.asarray(page_of, np.int64)
    columns = [np.asarray(c, np.int64) for c in list(zip(*packed))[:8]]
    top_nodes = treelets.top_nodes
    if split_nodes:
        top_nodes = np.concatenate([top_nodes, split_nodes])
        top_nodes = top_nodes[np.lexsort((split.tree.depth[top_nodes], split.tree.start[top_nodes]))]
    boxes = (np.asarray([p[8] for p in packed]).reshape(-1, 3), np.asarray([p[9] for p in packed]).reshape(-1, 3))
    out = _Treelets(*columns, *boxes, top_nodes)  # (already depth first: its sort keeps the order)
    first = np.flatnonzero(np.r_[True, page_of[1:] != page_of[:-1]])
    last = np.r_[first[1:], len(page_of)] - 1
    float_page = np.zeros(len(first), bool)
    float_page[np.asarray(float_pages, np.int64)] = True
    return out, page_of, out.start[first], out.start[last] + out.count[last], float_page


def _float_words(item) -> int:
    """The words a packable item (``_Splitter``'s fields) takes in a float page: its words less its quantized
    nodes and vertices, plus float ones."""
    nodes, vertices, words = item[5], item[6], item[7]
    return words - nodes * 2 * (QUANTIZED_CHILD_WORDS - FLOAT_CHILD_WORDS) - \
        vertex_words(vertices, QUANTIZED_VERTEX_HALVES) + vertex_words(vertices, FLOAT_VERTEX_HALVES)


class _Splitter:
    """A treelet's two subtrees as packable items (parent, side, node or -1, start, count, kept nodes, distinct
    vertices, words, box lo, box hi), for ``_pack``."""

    def __init__(self, tree: _Tree, sizer: _Sizer, lo, hi):
        self.tree, self.sizer, self.lo, self.hi = tree, sizer, lo, hi

    def children(self, node: int) -> list[tuple]:
        """(One side at a time, in scalars and slices: the packer splits tens of thousands of treelets, one by
        one, and numpy's many-range idiom costs more than the work for two ranges.)"""
        tree, sizer = self.tree, self.sizer
        items = []
        for side in range(2):
            child = max(int(tree.children[node, side]), -1)
            start, count = int(tree.slot_start[node, side]), int(tree.slot_count[node, side])
            nodes = int(tree.collapsed[child]) if child >= 0 and count > LEAF_TRIANGLES else 1
            vertices = sizer.vertices_one(start, count, start)
            ids = sizer.ids.ids[start:start + count]
            id_lo, id_hi = int(ids.min()), int(ids.max())
            words = int(sizer.words(nodes, count, vertices, sizer.ids.coding(start, start + count, id_lo, id_hi)))
            items.append((node, side, child, start, count, nodes, vertices, words, self.lo[node, side].tolist(),
                          self.hi[node, side].tolist(), id_lo, id_hi))
        return items


def _snap(positions, step: float, lo, hi):
    """Positions on the mesh's grid of ``step`` (module docstring), the grid (O, h, N), and the slot boxes as
    grid indices, rounded outwards by half a step more than the vertices' rounding moves them: a builder's
    box may bound clipped parts of triangles (split references), whose snapped points then lie within h/2 of
    it, so the box holds every hit of the snapped mesh it held unsnapped (at most one step looser)."""
    origin = positions.min(axis=0).astype(np.float32)
    grid = lambda x: (x.astype(np.float64) - origin) / step
    index = np.rint(grid(positions)).astype(np.int64)
    snapped = dequantize(index, origin, np.float32(step))
    spare = 0.5 + SNAP_SPARE
    return snapped, (origin, np.float32(step), index), np.floor(grid(lo) - spare).astype(np.int64), \
        np.ceil(grid(hi) + spare).astype(np.int64)


class _PageNodes:
    """Every page's nodes: the treelets' collapsed internal nodes (a node with more than LEAF_TRIANGLES
    triangles), depth first in page order, and one node for each treelet that is a single leaf. Per node: its
    page, local index, and per child slot the box and the reference (a local node, a leaf of the page's
    triangles, or NO_CHILD)."""

    def __init__(self, page, local, box_lo, box_hi, refs, treelet_root, levels):
        self.page, self.local, self.box_lo, self.box_hi, self.refs = page, local, box_lo, box_hi, refs
        self.treelet_root = treelet_root  # each treelet's root: its local index in its page
        self.levels = levels  # the most node levels one page's treelet has (a walk in it stacks one a level)

    def per_page(self, pages: int) -> np.ndarray:
        return np.bincount(self.page, minlength=pages)


def _leaf_ref(first: np.ndarray, count: np.ndarray) -> np.ndarray:
    return ~((first << LEAF_COUNT_BITS) | (count - 1))


def _page_nodes(tree: _Tree, treelets: _Treelets, page_of, page_start, lo, hi) -> _PageNodes:
    children = tree.children
    # which treelet each internal node belongs to (-1: a top node), top down from the treelet roots
    treelet_of = np.full(len(children), -1, np.int64)
    inner_roots = treelets.node >= 0
    treelet_of[treelets.node[inner_roots]] = np.flatnonzero(inner_roots)
    for level in tree.levels:
        member = level[treelet_of[level] >= 0]
        for s in range(2):
            c = children[member, s]
            treelet_of[c[c >= 0]] = treelet_of[member[c >= 0]]
    kept = np.flatnonzero((treelet_of >= 0) & (tree.count > LEAF_TRIANGLES) & (tree.depth >= 0))
    single = np.flatnonzero((treelets.node < 0) | (treelets.count <= LEAF_TRIANGLES))
    # one list: kept nodes then single-leaf treelets; depth first in each page (by range start, then depth)
    page = np.concatenate([page_of[treelet_of[kept]], page_of[single]])
    start = np.concatenate([tree.start[kept], treelets.start[single]])
    depth = np.concatenate([tree.depth[kept], np.full(len(single), -1, np.int64)])
    order = np.lexsort((depth, start, page))
    local = np.empty(len(order), np.int64)
    counts = np.bincount(page, minlength=len(page_start))
    local[order] = np.arange(len(order)) - np.repeat(np.cumsum(counts) - counts, counts)
    local_kept = np.full(len(children), -1, np.int64)
    local_kept[kept] = local[: len(kept)]
    box_lo = np.zeros((len(order), 2, 3), lo.dtype)  # (grid indices when quantized)
    box_hi = np.zeros((len(order), 2, 3), hi.dtype)
    refs = np.full((len(order), 2), NO_CHILD, np.int64)
    k = len(kept)
    box_lo[:k], box_hi[:k] = lo[kept], hi[kept]
    base = page_start[page[:k]]
    for s in range(2):
        c = children[kept, s]
        big = (c >= 0) & (tree.slot_count[kept, s] > LEAF_TRIANGLES)
        leaf = _leaf_ref(tree.slot_start[kept, s] - base, tree.slot_count[kept, s])
        refs[:k, s] = np.where(big, local_kept[np.maximum(c, 0)], leaf)
    if len(single):  # one node holding the treelet's leaf, with the box its parent holds for it
        one_lo, one_hi = _treelet_boxes(treelets.parent[single], treelets.side[single], lo, hi)
        box_lo[k:, 0] = box_lo[k:, 1] = one_lo
        box_hi[k:, 0] = box_hi[k:, 1] = one_hi
        refs[k:, 0] = _leaf_ref(treelets.start[single] - page_start[page[k:]], treelets.count[single])
    root = np.where(inner_roots, local_kept[np.maximum(treelets.node, 0)], -1)
    root[single] = local[k:]
    root_depth = np.where(inner_roots, tree.depth[np.maximum(treelets.node, 0)], 0)
    levels = int((tree.depth[kept] - root_depth[treelet_of[kept]]).max(initial=0)) + 1
    return _PageNodes(page, local, box_lo, box_hi, refs, root, levels)
