"""A mesh's BVH and triangles as fixed-size pages (the layout; ``page_builder.py`` cuts a builder's tree into
them): treelets, connected subtrees with their triangles, packed so that one ray's walk touches few pages, under
a small top tree that always stays resident.

Quantized pages store positions as 16-bit offsets on one grid for the whole mesh: a vertex is O + N h with N
integer (O the mesh box's low corner, h a power of two, N below GRID_LIMIT so the float result of the one formula
every page uses, ``dequantize``, is the same), and a page keeps N less its own origin in 16 bits. A vertex shared
by several pages therefore dequantizes to the same float in all of them: intersection stays watertight. A
quantized mesh's few leaves too wide for 16 bits on its grid are float pages (header word 6 is 0) holding the
grid's points, so they meet the quantized ones watertight too.

A page is ``page_words`` 32-bit words:
    header   [node count, triangle count, vertex count, nodes at, triangles at, vertices at, quantized,
              id coding, O xyz (float bits), h (float bits), page origin N xyz, lowest triangle id]
    nodes    per child: its box, then its reference: >= 0 a node of this page, < 0 a leaf ~(first triangle << 4 |
             (count - 1)) of this page's triangles, ``NO_CHILD`` none (a treelet of one leaf). The box is lo xyz,
             hi xyz as float bits (7 words a child), or, quantized, 16-bit offsets lo.x|lo.y, lo.z|hi.x,
             hi.y|hi.z (4 words a child)
    triangles a word each: the three corners' vertex indices in this page (10 bits each); then their mesh
             triangle ids, coded as header word 7 says: ``ID_IMPLICIT``, none: the page's triangles are the ids
             lowest, lowest + 1, ... in order (a mesh renumbered in page order, ``build_pages``' ``renumber``: 4
             bytes a triangle); ``ID_DELTAS``, the page's ids span at most ID_DELTA_RANGE: 16-bit offsets from the
             lowest, two a word, an even one in the low bits (6 bytes; a mesh of many parts, each ordered by its
             own surface: 94% of the boulder field's pages at 16 KiB); else ``ID_WORDS``, a word each (8 bytes)
    vertices 3 words each (float bits), or quantized three 16-bit halves x, y, z each, packed two vertices to 3
             words (vertex w's halves are the vertex block's 3w, 3w + 1, 3w + 2; an even half is a word's low 16
             bits)
The top tree is four-wide (``TOP_WIDTH`` children a node, ``NO_CHILD`` where fewer): the builder's binary top
levels collapsed two to one (``top_tree.widen_top``), so a ray walks half as many top nodes.
References in the top tree and on the traversal stack: a top node t >= 0, or ``page_ref(page, node)`` < 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .page_source import PageSource

HEADER_WORDS = 16
CORNER_WORDS = 1  # a triangle's corners: one word
ID_DELTA_RANGE = 65535  # the widest span of a page's triangle ids that 16-bit offsets hold
ID_WORDS, ID_DELTAS, ID_IMPLICIT = 0, 1, 2  # a page's id coding (header word 7)
FLOAT_CHILD_WORDS, QUANTIZED_CHILD_WORDS = 7, 4
FLOAT_VERTEX_WORDS = 3
FLOAT_VERTEX_HALVES, QUANTIZED_VERTEX_HALVES = 6, 3  # 16-bit halves of a word a vertex takes
MAX_PAGE_VERTICES = 1 << 10  # a corner's index in its page has 10 bits
NODES_PER_PAGE_REF = 1 << 12  # page_ref packs the page's node index in 12 bits
NO_CHILD = 0x7FFFFFFF
TOP_WIDTH = 4  # children a top node holds
STACK_DEPTH = 64  # references the paged traversal's stack holds (``trace.py``); the builder keeps walks within it
MAX_DEFERRED = 8  # absent pages a walk may set aside (in registers, back on the stack when it parks)
QUANTIZED_RANGE = 65535  # largest 16-bit offset from a page's origin
GRID_LIMIT = 1 << 24  # grid indices below this are exact in float32
# A page holds at most MAX_PAGE_VERTICES vertices (10-bit corner indices), about 1,800 triangles of a closed
# surface: about 16 KiB of quantized pages at 11 bytes a triangle. Larger pages stay that full and waste the rest
# (64 KiB pages: about 39 bytes a triangle on the 1M boulder field, 25% full, against 11-12 at 16 KiB).
DEFAULT_PAGE_BYTES = 16 * 1024


def id_words(count, coding):
    """Words the ids of ``count`` triangles take in ``coding`` (ID_WORDS, ID_DELTAS, ID_IMPLICIT)."""
    return np.where(coding == ID_WORDS, count, np.where(coding == ID_DELTAS, (count + 1) // 2, 0))


def triangle_words(count, coding):
    """Words ``count`` triangles take, their ids in ``coding``."""
    return CORNER_WORDS * count + id_words(count, coding)


def triangle_ids(words: np.ndarray) -> np.ndarray:
    """A page's triangle ids, in its order (host decode of the layout, for tests and tools)."""
    n, at_tris = int(words[1]), int(words[4])
    at = at_tris + CORNER_WORDS * n
    if int(words[7]) == ID_IMPLICIT:
        return int(words[15]) + np.arange(n, dtype=np.int64)
    if int(words[7]) == ID_WORDS:
        return words[at:at + n].astype(np.int64)
    halves = words[at:at + (n + 1) // 2].astype(np.int64)
    offsets = np.stack([halves & 65535, halves >> 16], axis=1).reshape(-1)[:n]
    return int(words[15]) + offsets


def vertex_words(count, halves: int):
    """Words ``count`` vertices of ``halves`` 16-bit halves each take (two quantized vertices share 3 words)."""
    return (count * halves + 1) // 2


def page_ref(page: int, node: int) -> int:
    return -(1 + page * NODES_PER_PAGE_REF + node)


def unpack_page_ref(ref: int) -> tuple[int, int]:
    code = -ref - 1
    return code // NODES_PER_PAGE_REF, code % NODES_PER_PAGE_REF


@dataclass
class PagedMesh(PageSource):
    """A mesh cut into pages (host arrays: the pages are what the cache uploads, the top tree stays resident)."""

    pages: np.ndarray  # uint32 [P, page_words]
    top_children: np.ndarray  # int32 [N, TOP_WIDTH]: references (top node or page_ref), NO_CHILD
    top_lo: np.ndarray  # float32 [N, TOP_WIDTH, 3]: each child's box
    top_hi: np.ndarray
    root: int  # the reference a ray starts from (top node 0, or the one page's root)
    triangle_count: int
    quantized: bool
    positions: np.ndarray  # float32 [V, 3]: what the pages hold (the snapped positions when quantized)
    grid_step: float = 0.0  # h (quantized)
    # int64 [T]: the triangle each id the pages hold named before ``build_pages`` renumbered ranges of them
    # in page order (None: ids are the triangles' own)
    triangle_order: np.ndarray | None = None
    verify: object = None  # verify(page ids, their gathered words): a page file's checksum test (page_file.py)

    @property
    def paged_bytes(self) -> int:
        return int(self.pages.nbytes)

    @property
    def top_bytes(self) -> int:
        return int(self.top_children.nbytes + self.top_lo.nbytes + self.top_hi.nbytes)

    def bytes_per_triangle(self) -> float:
        """Everything a render holds for the mesh (pages and top tree), per triangle."""
        return (self.paged_bytes + self.top_bytes) / max(self.triangle_count, 1)


def dequantize(index: np.ndarray, origin: np.ndarray, step: np.float32) -> np.ndarray:
    """O + N h in float32, as the tracer computes it (one product, one sum, each rounded once)."""
    return (index.astype(np.float32) * np.float32(step) + origin.astype(np.float32)).astype(np.float32)
