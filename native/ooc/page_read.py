"""How a kernel reads a resident page (``pages.py``'s layout): its header as a ``PageView``, a node's children,
a triangle's corners and id, the positions on the mesh's grid. The paged traversal (``trace.py``) is its user;
kept apart so the walk's module holds the walk."""

from __future__ import annotations

import warp as wp

from ..intrinsics import int_as_float, load_word_read_only, load_words4_read_only
from .pages import CORNER_WORDS, FLOAT_CHILD_WORDS, FLOAT_VERTEX_WORDS, HEADER_WORDS, ID_DELTAS, ID_IMPLICIT, \
    QUANTIZED_CHILD_WORDS


@wp.func
def word_float(arena: wp.array(dtype=wp.uint32), i: int) -> float:
    return int_as_float(load_word_read_only(arena, i))


@wp.struct
class PageView:
    """Where one resident page's parts start in the arena, and how its positions are stored."""

    nodes_at: int
    tris_at: int
    verts_at: int
    quantized: int
    child_words: int
    origin: wp.vec3  # quantized: O, the mesh's grid origin
    step: float  # h
    base: wp.vec3i  # the page's grid origin N


@wp.func
def page_view(arena: wp.array(dtype=wp.uint32), base: int) -> PageView:
    v = PageView()
    v.nodes_at = base + load_word_read_only(arena, base + 3)
    v.tris_at = base + load_word_read_only(arena, base + 4)
    v.verts_at = base + load_word_read_only(arena, base + 5)
    v.quantized = load_word_read_only(arena, base + 6)
    v.child_words = wp.where(v.quantized != 0, QUANTIZED_CHILD_WORDS, FLOAT_CHILD_WORDS)
    v.origin = wp.vec3(word_float(arena, base + 8), word_float(arena, base + 9), word_float(arena, base + 10))
    v.step = word_float(arena, base + 11)
    v.base = wp.vec3i(load_word_read_only(arena, base + 12), load_word_read_only(arena, base + 13),
                      load_word_read_only(arena, base + 14))
    return v


@wp.func
def on_grid(v: PageView, qx: int, qy: int, qz: int) -> wp.vec3:
    """O + (N_page + q) h in float32: exact product, one rounding, the same in every page (pages.py)."""
    return wp.vec3(float(v.base[0] + qx) * v.step + v.origin[0], float(v.base[1] + qy) * v.step + v.origin[1],
                   float(v.base[2] + qz) * v.step + v.origin[2])


@wp.func
def page_child(arena: wp.array(dtype=wp.uint32), v: PageView, node: int, side: int):
    """(lo, hi, reference) of a node's child."""
    at = v.nodes_at + (2 * node + side) * v.child_words
    if v.quantized != 0:  # (one 128-bit load: a page's nodes start 16-byte aligned, 4 words a child)
        w = load_words4_read_only(arena, at)
        lo = on_grid(v, w[0] & 65535, (w[0] >> 16) & 65535, w[1] & 65535)
        hi = on_grid(v, (w[1] >> 16) & 65535, w[2] & 65535, (w[2] >> 16) & 65535)
        return lo, hi, w[3]
    lo = wp.vec3(word_float(arena, at), word_float(arena, at + 1), word_float(arena, at + 2))
    hi = wp.vec3(word_float(arena, at + 3), word_float(arena, at + 4), word_float(arena, at + 5))
    return lo, hi, load_word_read_only(arena, at + 6)


@wp.func
def page_half(arena: wp.array(dtype=wp.uint32), at: int, half: int) -> int:
    """16-bit half ``half`` of the words from ``at``: the low bits of word half // 2 when it is even."""
    return (load_word_read_only(arena, at + half // 2) >> ((half % 2) * 16)) & 65535


@wp.func
def page_triangle_id(arena: wp.array(dtype=wp.uint32), v: PageView, index: int) -> int:
    """The mesh's id of the page's triangle ``index`` (pages.py: none, the page's lowest id plus ``index``;
    16-bit offsets from the lowest; or a word each), read from the header only for a hit: a page entered reads
    no more than its parts' offsets."""
    base = v.nodes_at - HEADER_WORDS
    coding = load_word_read_only(arena, base + 7)
    if coding == ID_IMPLICIT:
        return load_word_read_only(arena, base + 15) + index
    ids_at = v.tris_at + CORNER_WORDS * load_word_read_only(arena, base + 1)
    if coding == ID_DELTAS:
        return load_word_read_only(arena, base + 15) + page_half(arena, ids_at, index)
    return load_word_read_only(arena, ids_at + index)


@wp.func
def page_vertex(arena: wp.array(dtype=wp.uint32), v: PageView, index: int) -> wp.vec3:
    if v.quantized != 0:  # three 16-bit halves from half 3 * index of the vertex block (pages.py): two words
        h = 3 * index
        w0 = load_word_read_only(arena, v.verts_at + h // 2)
        w1 = load_word_read_only(arena, v.verts_at + h // 2 + 1)
        if h % 2 == 0:
            return on_grid(v, w0 & 65535, (w0 >> 16) & 65535, w1 & 65535)
        return on_grid(v, (w0 >> 16) & 65535, w1 & 65535, (w1 >> 16) & 65535)
    at = v.verts_at + index * FLOAT_VERTEX_WORDS
    return wp.vec3(word_float(arena, at), word_float(arena, at + 1), word_float(arena, at + 2))
