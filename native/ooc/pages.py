"""A mesh's BVH and triangles as fixed-size pages: treelets (connected subtrees with their triangles) packed so
that one ray's walk touches few pages, under a small top tree that always stays resident.

Why this layout: a ray that enters a treelet finishes it inside one page, so a page fault costs one upload and the
ray's next fault is in another part of the scene. The cut is top down over the tree a builder made: a node
whose subtree (nodes, triangles, their distinct vertices) fits in a page is a treelet root; the nodes above the
roots are the top tree. Treelets are packed into pages in depth-first order, so neighbours share pages.
Subtrees of at most ``LEAF_TRIANGLES`` triangles become one leaf (fewer nodes a page).

A page is ``page_words`` 32-bit words:
    header   [node count, triangle count, vertex count, nodes at, triangles at, vertices at, 0, 0]
    nodes    14 words each: for each of two children its box (lo xyz, hi xyz as float bits) and its reference:
             >= 0 a node of this page, < 0 a leaf ~(first triangle << 4 | (count - 1)) of this page's triangles,
             ``NO_CHILD`` none (a treelet of one leaf)
    triangles 2 words each: the three corners' vertex indices in this page (10 bits each) and the mesh's
             triangle id
    vertices 3 words each (float bits)
References in the top tree and on the traversal stack: a top node t >= 0, or ``page_ref(page, node)`` < 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..bvh.layout import HostBvh2, LEAF_COUNT_BITS, LEAF_COUNT_MASK

HEADER_WORDS = 8
NODE_WORDS = 14
TRIANGLE_WORDS = 2
VERTEX_WORDS = 3
LEAF_TRIANGLES = 4  # a subtree of at most this many triangles is one leaf
MAX_PAGE_VERTICES = 1 << 10  # a corner's index in its page has 10 bits
NODES_PER_PAGE_REF = 1 << 12  # page_ref packs the page's node index in 12 bits
NO_CHILD = 0x7FFFFFFF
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
    root_lo: np.ndarray  # the mesh's box
    root_hi: np.ndarray
    triangle_count: int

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
        self.lo, self.hi = host.child_boxes()
        self.prim_order = host.prim_order
        self.count = {}  # triangles under an internal node

    def leaf_triangles(self, child: int) -> np.ndarray:
        code = ~int(child)
        first, count = code >> LEAF_COUNT_BITS, (code & LEAF_COUNT_MASK) + 1
        return self.prim_order[first:first + count]

    def triangles_under(self, node: int) -> np.ndarray:
        out, stack = [], [node]
        while stack:
            n = stack.pop()
            for c in self.children[n]:
                if c >= 0:
                    stack.append(int(c))
                else:
                    out.append(self.leaf_triangles(c))
        return np.concatenate(out)

    def counts(self, root: int) -> None:
        """Triangles under every internal node (post order, no recursion)."""
        order, stack = [], [root]
        while stack:
            n = stack.pop()
            order.append(n)
            stack.extend(int(c) for c in self.children[n] if c >= 0)
        for n in reversed(order):
            total = 0
            for c in self.children[n]:
                total += self.count[int(c)] if c >= 0 else len(self.leaf_triangles(c))
            self.count[n] = total


def _subtree_words(tree: _Tree, node: int, triangles: np.ndarray) -> int:
    """Words a treelet rooted at ``node`` takes (its collapsed nodes, triangles and distinct vertices)."""
    tris = tree.triangles_under(node)
    vertices = len(np.unique(triangles[tris]))
    return _collapsed_nodes(tree, node) * NODE_WORDS + len(tris) * TRIANGLE_WORDS + vertices * VERTEX_WORDS, vertices


def _collapsed_nodes(tree: _Tree, node: int) -> int:
    if tree.count[node] <= LEAF_TRIANGLES:
        return 1  # (a root that small holds its triangles as one node's two leaves)
    total, stack = 0, [node]
    while stack:
        n = stack.pop()
        total += 1
        stack.extend(int(c) for c in tree.children[n] if c >= 0 and tree.count[int(c)] > LEAF_TRIANGLES)
    return total


def build_pages(host: HostBvh2, positions: np.ndarray, triangles: np.ndarray,
                page_bytes: int = DEFAULT_PAGE_BYTES) -> PagedMesh:
    """Cut ``host`` (a builder's tree over ``triangles``) into pages of ``page_bytes`` (module docstring)."""
    page_words = page_bytes // 4
    capacity = page_words - HEADER_WORDS
    if capacity < NODE_WORDS + LEAF_TRIANGLES * (TRIANGLE_WORDS + 3 * VERTEX_WORDS):
        raise ValueError(f"a page of {page_bytes} bytes cannot hold one leaf: use at least "
                         f"{4 * (HEADER_WORDS + NODE_WORDS + LEAF_TRIANGLES * (TRIANGLE_WORDS + 3 * VERTEX_WORDS))}")
    positions = np.asarray(positions, np.float32)
    triangles = np.asarray(triangles, np.int64).reshape(-1, 3)
    tree = _Tree(host)
    tree.counts(0)
    # Top-down cut: a child whose subtree fits is a treelet root; the others are top nodes.
    treelets: list[tuple[int, int, int]] = []  # (node or leaf code, words, vertices), depth-first order
    top_nodes: list[int] = []
    fits: dict[int, tuple[int, int]] = {}

    def fitting(child: int):
        if child < 0:
            tris = tree.leaf_triangles(child)
            return NODE_WORDS + len(tris) * TRIANGLE_WORDS + len(np.unique(triangles[tris])) * VERTEX_WORDS, \
                len(np.unique(triangles[tris]))
        words, vertices = _subtree_words(tree, child, triangles)
        return (words, vertices) if words <= capacity and vertices <= MAX_PAGE_VERTICES and \
            _collapsed_nodes(tree, child) < NODES_PER_PAGE_REF else None

    root_fit = fitting(0)
    stack = [] if root_fit is not None else [0]
    if root_fit is not None:
        treelets.append((0, *root_fit))
    while stack:
        node = stack.pop()
        top_nodes.append(node)
        for c in reversed(tree.children[node]):  # (reversed: children leave the stack in order)
            c = int(c)
            fit = fitting(c)
            if fit is None:
                stack.append(c)
            else:
                fits[c] = fit
                treelets.append((c, *fit))
    # Pack treelets into pages, depth first.
    page_of: dict[int, int] = {}
    pages_content: list[list[int]] = [[]]
    used, used_vertices = 0, 0
    for item, words, vertices in treelets:
        if pages_content[-1] and (used + words > capacity or used_vertices + vertices > MAX_PAGE_VERTICES):
            pages_content.append([])
            used, used_vertices = 0, 0
        pages_content[-1].append(item)
        page_of[item] = len(pages_content) - 1
        used, used_vertices = used + words, used_vertices + vertices
    pages = np.zeros((len(pages_content), page_words), np.uint32)
    local_root: dict[int, int] = {}
    for p, items in enumerate(pages_content):
        local_root.update(_write_page(pages[p], tree, items, positions, triangles))
    # The top tree, its references resolved.
    top_index = {n: i for i, n in enumerate(top_nodes)}
    top_children = np.zeros((len(top_nodes), 2), np.int32)
    top_lo = np.zeros((len(top_nodes), 2, 3), np.float32)
    top_hi = np.zeros((len(top_nodes), 2, 3), np.float32)
    for i, node in enumerate(top_nodes):
        for side in range(2):
            c = int(tree.children[node, side])
            top_children[i, side] = top_index[c] if c in top_index else page_ref(page_of[c], local_root[c])
            top_lo[i, side], top_hi[i, side] = tree.lo[node, side], tree.hi[node, side]
    root = 0 if top_nodes else page_ref(page_of[0], local_root[0])
    return PagedMesh(pages, top_children, top_lo, top_hi, root, host.root_box[0].astype(np.float32),
                     host.root_box[1].astype(np.float32), len(triangles))


def _write_page(words: np.ndarray, tree: _Tree, items: list[int], positions: np.ndarray,
                triangles: np.ndarray) -> dict[int, int]:
    """Serialise a page's treelets (module docstring); returns each treelet's local root index."""
    nodes: list[list] = []  # per local node: [(lo, hi, ref), (lo, hi, ref)]
    tris: list[int] = []
    roots: dict[int, int] = {}

    def leaf(tri_ids) -> int:
        first = len(tris)
        tris.extend(int(t) for t in tri_ids)
        return ~((first << LEAF_COUNT_BITS) | (len(tri_ids) - 1))

    def leaf_box(tri_ids):
        corners = positions[triangles[tri_ids].reshape(-1)]
        return corners.min(axis=0), corners.max(axis=0)

    def emit(node: int) -> int:
        """Local index of ``node``'s collapsed copy (children emitted after it, depth first)."""
        index = len(nodes)
        nodes.append([None, None])
        for side in range(2):
            c = int(tree.children[node, side])
            box = (tree.lo[node, side], tree.hi[node, side])
            if c < 0:
                nodes[index][side] = (*box, leaf(tree.leaf_triangles(c)))
            elif tree.count[c] <= LEAF_TRIANGLES:
                nodes[index][side] = (*box, leaf(tree.triangles_under(c)))
            else:
                nodes[index][side] = (*box, emit(c))
        return index

    for item in items:
        if item < 0 or tree.count.get(item, 0) <= LEAF_TRIANGLES:
            # A treelet of one leaf: one node holding it (and an empty second slot).
            tri_ids = tree.leaf_triangles(item) if item < 0 else tree.triangles_under(item)
            roots[item] = len(nodes)
            lo, hi = leaf_box(tri_ids)
            nodes.append([(lo, hi, leaf(tri_ids)), (lo, hi, NO_CHILD)])
        else:
            roots[item] = emit(item)
    tri_ids = np.asarray(tris, np.int64)
    corners = triangles[tri_ids]
    vertex_ids, local = np.unique(corners.reshape(-1), return_inverse=True)
    local = local.reshape(-1, 3)
    at_nodes = HEADER_WORDS
    at_tris = at_nodes + NODE_WORDS * len(nodes)
    at_verts = at_tris + TRIANGLE_WORDS * len(tris)
    end = at_verts + VERTEX_WORDS * len(vertex_ids)
    assert end <= len(words) and len(vertex_ids) <= MAX_PAGE_VERTICES, "page overflow"
    words[:6] = [len(nodes), len(tris), len(vertex_ids), at_nodes, at_tris, at_verts]
    node_rows = np.zeros((len(nodes), NODE_WORDS), np.uint32)
    for i, pair in enumerate(nodes):
        for side, (lo, hi, ref) in enumerate(pair):
            base = side * 7
            node_rows[i, base:base + 3] = np.asarray(lo, np.float32).view(np.uint32)
            node_rows[i, base + 3:base + 6] = np.asarray(hi, np.float32).view(np.uint32)
            node_rows[i, base + 6] = np.int32(ref).view(np.uint32)
    words[at_nodes:at_tris] = node_rows.reshape(-1)
    packed = (local[:, 0] | (local[:, 1] << 10) | (local[:, 2] << 20)).astype(np.uint32)
    tri_rows = np.stack([packed, tri_ids.astype(np.uint32)], axis=1)
    words[at_tris:at_verts] = tri_rows.reshape(-1)
    words[at_verts:end] = positions[vertex_ids].astype(np.float32).view(np.uint32).reshape(-1)
    return roots
