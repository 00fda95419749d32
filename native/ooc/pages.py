"""A mesh's BVH and triangles as fixed-size pages: treelets (connected subtrees with their triangles) packed so
that one ray's walk touches few pages, under a small top tree that always stays resident.

Why this layout: a ray that enters a treelet finishes it inside one page, so a page fault costs one upload and the
ray's next fault is in another part of the scene. The cut is top down over the tree a builder made: a node
whose subtree (nodes, triangles, their distinct vertices) fits in a page is a treelet root; the nodes above the
roots are the top tree. Treelets are packed into pages in depth-first order, so neighbours share pages.
Subtrees of at most ``LEAF_TRIANGLES`` triangles become one leaf (fewer nodes a page).

Quantized pages (``quantize=True``) store positions as 16-bit offsets on one grid for the whole mesh: a
vertex is O + N h with N integer (O the mesh box's low corner, h a power of two, N below 2^24 so the float
result of the one formula every page uses is the same), and a page keeps N less its own origin in 16 bits. A
vertex shared by several pages therefore dequantizes to the same float in all of them: intersection stays
watertight. h is the smallest power of two that fits every page's extent in 16 bits. The snapped mesh is what
is traced: every box (nodes in pages, 16-bit grid offsets rounded outwards, and the float top tree) is refit
from the snapped triangles, so no hit of the snapped mesh is lost.

A page is ``page_words`` 32-bit words:
    header   [node count, triangle count, vertex count, nodes at, triangles at, vertices at, quantized, 0,
              O xyz (float bits), h (float bits), page origin N xyz, 0]
    nodes    per child: its box, then its reference: >= 0 a node of this page, < 0 a leaf ~(first triangle << 4 |
             (count - 1)) of this page's triangles, ``NO_CHILD`` none (a treelet of one leaf). The box is lo xyz,
             hi xyz as float bits (7 words a child), or, quantized, 16-bit offsets lo.x|lo.y, lo.z|hi.x,
             hi.y|hi.z (4 words a child)
    triangles 2 words each: the three corners' vertex indices in this page (10 bits each) and the mesh's
             triangle id
    vertices 3 words each (float bits), or 2 quantized (x | y << 16, z)
References in the top tree and on the traversal stack: a top node t >= 0, or ``page_ref(page, node)`` < 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..bvh.layout import HostBvh2, LEAF_COUNT_BITS, LEAF_COUNT_MASK

HEADER_WORDS = 16
TRIANGLE_WORDS = 2
FLOAT_CHILD_WORDS, QUANTIZED_CHILD_WORDS = 7, 4
FLOAT_VERTEX_WORDS, QUANTIZED_VERTEX_WORDS = 3, 2
LEAF_TRIANGLES = 4  # a subtree of at most this many triangles is one leaf
MAX_PAGE_VERTICES = 1 << 10  # a corner's index in its page has 10 bits
NODES_PER_PAGE_REF = 1 << 12  # page_ref packs the page's node index in 12 bits
NO_CHILD = 0x7FFFFFFF
QUANTIZED_RANGE = 65535  # largest 16-bit offset from a page's origin
GRID_LIMIT = 1 << 24  # grid indices below this are exact in float32
DEFAULT_PAGE_BYTES = 64 * 1024


def page_ref(page: int, node: int) -> int:
    return -(1 + page * NODES_PER_PAGE_REF + node)


def unpack_page_ref(ref: int) -> tuple[int, int]:
    code = -ref - 1
    return code // NODES_PER_PAGE_REF, code % NODES_PER_PAGE_REF


@dataclass
class PagedMesh:
    """A mesh cut into pages (host arrays: the pages are what the cache uploads, the top tree stays resident)."""

    pages: np.ndarray  # uint32 [P, page_words]
    top_children: np.ndarray  # int32 [N, 2]: references (top node or page_ref)
    top_lo: np.ndarray  # float32 [N, 2, 3]: each child's box
    top_hi: np.ndarray
    root: int  # the reference a ray starts from (top node 0, or the one page's root)
    triangle_count: int
    quantized: bool
    positions: np.ndarray  # float32 [V, 3]: what the pages hold (the snapped positions when quantized)
    grid_step: float = 0.0  # h (quantized)
    verify: object = None  # verify(page ids, their gathered words): a page file's checksum test (page_file.py)

    @property
    def page_words(self) -> int:
        return int(self.pages.shape[1])

    @property
    def page_count(self) -> int:
        return int(self.pages.shape[0])

    @property
    def paged_bytes(self) -> int:
        return int(self.pages.nbytes)

    @property
    def top_bytes(self) -> int:
        return int(self.top_children.nbytes + self.top_lo.nbytes + self.top_hi.nbytes)

    def bytes_per_triangle(self) -> float:
        """Everything a render holds for the mesh (pages and top tree), per triangle."""
        return (self.paged_bytes + self.top_bytes) / max(self.triangle_count, 1)


class _Tree:
    """The builder's tree as the pager sees it: internal nodes, and leaves as triangle lists."""

    def __init__(self, host: HostBvh2):
        self.children = host.children
        self.prim_order = host.prim_order
        # One depth-first walk lists the triangles so that every internal node's are one slice of ``ordered``
        # (``span``), and gives each node's triangle count.
        chunks, self.span, self.count, self.depth = [], {}, {}, {0: 0}
        at, order, stack = 0, [], [("node", 0)]
        while stack:
            kind, x = stack.pop()
            if kind == "exit":
                self.span[x] = (self.span[x], at)
                self.count[x] = at - self.span[x][0]
            elif kind == "leaf":
                tris = self.leaf_triangles(x)
                chunks.append(tris)
                at += len(tris)
            else:
                self.span[x] = at
                order.append(x)
                stack.append(("exit", x))
                for c in reversed(self.children[x]):  # (popped in order: child 0's triangles first)
                    if c >= 0:
                        self.depth[int(c)] = self.depth[x] + 1
                    stack.append(("node", int(c)) if c >= 0 else ("leaf", int(c)))
        self.ordered = np.concatenate(chunks)
        self.post_order = order[::-1]  # (pre-order reversed: every node after its descendants)

    def leaf_triangles(self, child: int) -> np.ndarray:
        code = ~int(child)
        first, count = code >> LEAF_COUNT_BITS, (code & LEAF_COUNT_MASK) + 1
        return self.prim_order[first:first + count]

    def triangles_under(self, item: int) -> np.ndarray:
        if item < 0:
            return self.leaf_triangles(item)
        start, end = self.span[item]
        return self.ordered[start:end]

    def collapsed_nodes(self, item: int) -> int:
        """Nodes a treelet rooted at ``item`` keeps once subtrees of LEAF_TRIANGLES are leaves."""
        if item < 0:
            return 1  # (one node holding the leaf)
        if not hasattr(self, "_collapsed"):
            self._collapsed = {}
            for n in self.post_order:  # children first
                inner = [int(c) for c in self.children[n] if c >= 0 and self.count[int(c)] > LEAF_TRIANGLES]
                self._collapsed[n] = 1 + sum(self._collapsed[c] for c in inner)
        return 1 if self.count[item] <= LEAF_TRIANGLES else self._collapsed[item]


def build_pages(host: HostBvh2, positions: np.ndarray, triangles: np.ndarray,
                page_bytes: int = DEFAULT_PAGE_BYTES, quantize: bool = False) -> PagedMesh:
    """Cut ``host`` (a builder's tree over ``triangles``) into pages of ``page_bytes`` (module docstring)."""
    page_words = page_bytes // 4
    child_words = QUANTIZED_CHILD_WORDS if quantize else FLOAT_CHILD_WORDS
    vertex_words = QUANTIZED_VERTEX_WORDS if quantize else FLOAT_VERTEX_WORDS
    node_words = 2 * child_words
    capacity = page_words - HEADER_WORDS
    smallest = node_words + LEAF_TRIANGLES * (TRIANGLE_WORDS + 3 * vertex_words)
    if capacity < smallest:
        raise ValueError(f"a page of {page_bytes} bytes cannot hold one leaf: use at least "
                         f"{4 * (HEADER_WORDS + smallest)}")
    positions = np.asarray(positions, np.float32)
    triangles = np.asarray(triangles, np.int64).reshape(-1, 3)
    tree = _Tree(host)

    def fitting(item: int):
        tris = tree.triangles_under(item)
        vertices = len(np.unique(triangles[tris]))
        nodes = tree.collapsed_nodes(item)
        words = nodes * node_words + len(tris) * TRIANGLE_WORDS + vertices * vertex_words
        ok = words <= capacity and vertices <= MAX_PAGE_VERTICES and nodes < NODES_PER_PAGE_REF
        return (words, vertices) if ok else None

    # Top-down cut: a child whose subtree fits is a treelet; the others are top nodes.
    treelets: list[tuple[int, int, int]] = []  # (node, or a leaf's code; words; vertices), depth first
    top_nodes: list[int] = []
    root_fit = fitting(0)
    stack = [] if root_fit is not None else [0]
    if root_fit is not None:
        treelets.append((0, *root_fit))
    while stack:
        node = stack.pop()
        top_nodes.append(node)
        for c in reversed(tree.children[node]):  # (reversed: the children leave the stack in order)
            fit = fitting(int(c))
            if fit is None:
                stack.append(int(c))
            else:
                treelets.append((int(c), *fit))
    pages_content: list[list[int]] = [[]]
    used, used_vertices = 0, 0
    for item, words, vertices in treelets:  # packed depth first
        if pages_content[-1] and (used + words > capacity or used_vertices + vertices > MAX_PAGE_VERTICES):
            pages_content.append([])
            used, used_vertices = 0, 0
        pages_content[-1].append(item)
        used, used_vertices = used + words, used_vertices + vertices
    page_of = {item: p for p, items in enumerate(pages_content) for item in items}
    grid = None
    if quantize:
        positions, grid = _snap(positions, triangles, tree, pages_content)
    lo, hi = _refit_boxes(tree, host, positions, triangles)
    pages = np.zeros((len(pages_content), page_words), np.uint32)
    local_root: dict[int, int] = {}
    for p, items in enumerate(pages_content):
        local_root.update(_write_page(pages[p], tree, items, positions, triangles, lo, hi, grid))
    top_index = {n: i for i, n in enumerate(top_nodes)}
    top_children = np.zeros((len(top_nodes), 2), np.int32)
    top_lo = np.zeros((len(top_nodes), 2, 3), np.float32)
    top_hi = np.zeros((len(top_nodes), 2, 3), np.float32)
    for i, node in enumerate(top_nodes):
        for side in range(2):
            c = int(tree.children[node, side])
            top_children[i, side] = top_index[c] if c in top_index else page_ref(page_of[c], local_root[c])
            top_lo[i, side], top_hi[i, side] = lo[node, side], hi[node, side]
    root = 0 if top_nodes else page_ref(page_of[0], local_root[0])
    return PagedMesh(pages, top_children, top_lo, top_hi, root, len(triangles), quantize, positions,
                     0.0 if grid is None else grid[1])


def _snap(positions, triangles, tree: _Tree, pages_content):
    """Positions on the mesh's grid (module docstring) and the grid (O, h)."""
    origin = positions.min(axis=0).astype(np.float32)
    extent = 0.0
    for items in pages_content:
        tris = np.concatenate([tree.triangles_under(i) for i in items])
        corners = positions[triangles[tris].reshape(-1)]
        extent = max(extent, float((corners.max(axis=0) - corners.min(axis=0)).max()))
    span = float((positions.max(axis=0) - origin).max())
    # the smallest power of two that keeps every page within 16 bits (with one step of rounding to spare)
    step = 2.0 ** np.ceil(np.log2(max(extent, 1e-30) / (QUANTIZED_RANGE - 2)))
    step = max(step, 2.0 ** np.ceil(np.log2(max(span, 1e-30) / (GRID_LIMIT - 2))))
    index = np.rint((positions.astype(np.float64) - origin) / step).astype(np.int64)
    snapped = dequantize(index, origin, np.float32(step))
    return snapped, (origin, np.float32(step), index)


def dequantize(index: np.ndarray, origin: np.ndarray, step: np.float32) -> np.ndarray:
    """O + N h in float32, as the tracer computes it (one product, one sum, each rounded once)."""
    return (index.astype(np.float32) * np.float32(step) + origin.astype(np.float32)).astype(np.float32)


def _refit_boxes(tree: _Tree, host: HostBvh2, positions, triangles):
    """Every child slot's box over ``positions`` (float32 [I, 2, 3]): leaf slots at once, then internal slots
    a depth at a time from the deepest (numpy over each level)."""
    tri_lo = positions[triangles].min(axis=1)
    tri_hi = positions[triangles].max(axis=1)
    children = tree.children
    lo = np.zeros((len(children), 2, 3), np.float32)
    hi = np.zeros((len(children), 2, 3), np.float32)
    nodes = np.fromiter(tree.post_order, np.int64)
    for side in range(2):
        leaf = nodes[children[nodes, side] < 0]
        code = ~children[leaf, side].astype(np.int64)
        first, count = code >> LEAF_COUNT_BITS, (code & LEAF_COUNT_MASK) + 1
        single = count == 1
        tris = tree.prim_order[first[single]]
        lo[leaf[single], side], hi[leaf[single], side] = tri_lo[tris], tri_hi[tris]
        for n, f, k in zip(leaf[~single], first[~single], count[~single]):  # (builders emit one a leaf)
            tris = tree.prim_order[f:f + k]
            lo[n, side], hi[n, side] = tri_lo[tris].min(axis=0), tri_hi[tris].max(axis=0)
    depth = np.array([tree.depth[int(n)] for n in nodes])
    for d in range(int(depth.max()), -1, -1):
        level = nodes[depth == d]
        for side in range(2):
            c = children[level, side]
            inner = c >= 0
            lo[level[inner], side] = lo[c[inner]].min(axis=1)
            hi[level[inner], side] = hi[c[inner]].max(axis=1)
    return lo, hi


def _write_page(words: np.ndarray, tree: _Tree, items: list[int], positions: np.ndarray, triangles: np.ndarray,
                lo: np.ndarray, hi: np.ndarray, grid) -> dict[int, int]:
    """Serialise a page's treelets (module docstring); returns each treelet's local root index."""
    nodes: list[list] = []  # per local node: [(lo, hi, ref), (lo, hi, ref)]
    tris: list[int] = []
    roots: dict[int, int] = {}

    def leaf(tri_ids) -> int:
        first = len(tris)
        tris.extend(int(t) for t in tri_ids)
        return ~((first << LEAF_COUNT_BITS) | (len(tri_ids) - 1))

    def emit(node: int) -> int:
        """Local index of ``node``'s collapsed copy (children emitted after it, depth first)."""
        index = len(nodes)
        nodes.append([None, None])
        for side in range(2):
            c = int(tree.children[node, side])
            box = (lo[node, side], hi[node, side])
            if c < 0 or tree.count[c] <= LEAF_TRIANGLES:
                nodes[index][side] = (*box, leaf(tree.triangles_under(c)))
            else:
                nodes[index][side] = (*box, emit(c))
        return index

    for item in items:
        if item < 0 or tree.count[item] <= LEAF_TRIANGLES:  # a treelet of one leaf: one node holding it
            tri_ids = tree.triangles_under(item)
            corners = positions[triangles[tri_ids].reshape(-1)]
            box_lo, box_hi = corners.min(axis=0), corners.max(axis=0)
            roots[item] = len(nodes)
            nodes.append([(box_lo, box_hi, leaf(tri_ids)), (box_lo, box_hi, NO_CHILD)])
        else:
            roots[item] = emit(item)
    tri_ids = np.asarray(tris, np.int64)
    vertex_ids, local = np.unique(triangles[tri_ids].reshape(-1), return_inverse=True)
    local = local.reshape(-1, 3)
    child_words = FLOAT_CHILD_WORDS if grid is None else QUANTIZED_CHILD_WORDS
    vertex_words = FLOAT_VERTEX_WORDS if grid is None else QUANTIZED_VERTEX_WORDS
    at_nodes = HEADER_WORDS
    at_tris = at_nodes + 2 * child_words * len(nodes)
    at_verts = at_tris + TRIANGLE_WORDS * len(tris)
    end = at_verts + vertex_words * len(vertex_ids)
    assert end <= len(words) and len(vertex_ids) <= MAX_PAGE_VERTICES, "page overflow"
    words[:7] = [len(nodes), len(tris), len(vertex_ids), at_nodes, at_tris, at_verts, int(grid is not None)]
    rows = np.zeros((len(nodes), 2, child_words), np.uint32)
    refs = np.array([[pair[0][2], pair[1][2]] for pair in nodes], np.int64).astype(np.int32).view(np.uint32)
    box_lo = np.array([[pair[0][0], pair[1][0]] for pair in nodes], np.float32)
    box_hi = np.array([[pair[0][1], pair[1][1]] for pair in nodes], np.float32)
    if grid is None:
        rows[..., 0:3] = box_lo.view(np.uint32)
        rows[..., 3:6] = box_hi.view(np.uint32)
        rows[..., 6] = refs
        words[at_verts:end] = positions[vertex_ids].view(np.uint32).reshape(-1)
    else:
        origin, step, index = grid
        page_index = index[vertex_ids]
        base = page_index.min(axis=0)
        offsets = page_index - base
        assert offsets.max() <= QUANTIZED_RANGE, "a page wider than its grid"
        words[8:11] = origin.astype(np.float32).view(np.uint32)
        words[11] = np.float32(step).view(np.uint32)
        words[12:15] = base.astype(np.int64).astype(np.uint32)
        # boxes on the grid, rounded outwards (a box over snapped vertices sits on grid points already)
        q_lo = np.clip(np.floor((box_lo.astype(np.float64) - origin) / step) - base, 0, QUANTIZED_RANGE)
        q_hi = np.clip(np.ceil((box_hi.astype(np.float64) - origin) / step) - base, 0, QUANTIZED_RANGE)
        q_lo, q_hi = q_lo.astype(np.uint32), q_hi.astype(np.uint32)
        rows[..., 0] = q_lo[..., 0] | (q_lo[..., 1] << 16)
        rows[..., 1] = q_lo[..., 2] | (q_hi[..., 0] << 16)
        rows[..., 2] = q_hi[..., 1] | (q_hi[..., 2] << 16)
        rows[..., 3] = refs
        vertex_rows = np.stack([offsets[:, 0] | (offsets[:, 1] << 16), offsets[:, 2]], axis=1)
        words[at_verts:end] = vertex_rows.astype(np.uint32).reshape(-1)
    words[at_nodes:at_tris] = rows.reshape(-1)
    packed = (local[:, 0] | (local[:, 1] << 10) | (local[:, 2] << 20)).astype(np.uint32)
    words[at_tris:at_verts] = np.stack([packed, tri_ids.astype(np.uint32)], axis=1).reshape(-1)
    return roots
