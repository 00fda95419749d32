"""Serialising the pages the builder (``page_builder.py``) cut: every page's header, nodes, triangles, ids and
vertices written at once with numpy, in ``pages.py``'s layout."""

from __future__ import annotations

import numpy as np

from .pages import (CORNER_WORDS, FLOAT_CHILD_WORDS, FLOAT_VERTEX_HALVES, FLOAT_VERTEX_WORDS, HEADER_WORDS,
                    ID_DELTAS, ID_WORDS, MAX_PAGE_VERTICES, QUANTIZED_CHILD_WORDS, QUANTIZED_RANGE,
                    QUANTIZED_VERTEX_HALVES, dequantize, triangle_words, vertex_words)
from .ranges import id_range


def write_pages(pages, nodes, page_start, page_tris, first_vertex, page_vertices, vertex_ids, local,
           coding, positions, grid, float_page) -> None:
    """Serialise every page at once (``pages.py``'s layout): quantized pages on ``grid`` (O, h, N), and float
    pages where ``grid`` is None or ``float_page`` says (leaves wider than 16 bits on the grid: their boxes
    the grid points, their vertices the snapped positions, so they meet the quantized pages watertight)."""
    page_count, page_words = pages.shape
    is_float = np.ones(page_count, bool) if grid is None else np.asarray(float_page, bool)
    child_words = np.where(is_float, FLOAT_CHILD_WORDS, QUANTIZED_CHILD_WORDS)
    halves = np.where(is_float, FLOAT_VERTEX_HALVES, QUANTIZED_VERTEX_HALVES)
    node_count = nodes.per_page(page_count)
    ordered = coding.ids
    id_low, id_high = id_range(ordered, page_start, page_tris)
    page_coding = coding.coding(page_start, page_start + page_tris, id_low, id_high)
    at_tris = HEADER_WORDS + 2 * child_words * node_count
    at_ids = at_tris + CORNER_WORDS * page_tris
    at_verts = at_tris + triangle_words(page_tris, page_coding)
    end = at_verts + vertex_words(page_vertices, halves)
    assert (end <= page_words).all() and (page_vertices <= MAX_PAGE_VERTICES).all(), "page overflow"
    pages[:, :8] = np.stack([node_count, page_tris, page_vertices, np.full(page_count, HEADER_WORDS), at_tris,
                             at_verts, (~is_float).astype(np.int64), page_coding], axis=1)
    pages[:, 15] = id_low.astype(np.uint32)
    flat = pages.reshape(-1)
    vertex_page = np.repeat(np.arange(page_count), page_vertices)
    refs = nodes.refs.astype(np.int32).view(np.uint32)
    node_float = is_float[nodes.page]
    box_lo, box_hi = nodes.box_lo, nodes.box_hi
    if grid is not None:  # (float nodes: the grid points their indices name, as the top tree's)
        origin, step, index = grid
        box_lo = dequantize(box_lo[node_float], origin, step)
        box_hi = dequantize(box_hi[node_float], origin, step)
    rows = np.zeros((int(node_float.sum()), 2, FLOAT_CHILD_WORDS), np.uint32)
    rows[..., 0:3] = box_lo.astype(np.float32).view(np.uint32)
    rows[..., 3:6] = box_hi.astype(np.float32).view(np.uint32)
    rows[..., 6] = refs[node_float]
    _write_rows(flat, nodes.page[node_float] * page_words + HEADER_WORDS + nodes.local[node_float] * 2 *
                FLOAT_CHILD_WORDS, rows)
    vertex_float = is_float[vertex_page]
    within = np.arange(len(vertex_ids)) - np.repeat(first_vertex, page_vertices)
    at = vertex_page * page_words + at_verts[vertex_page] + FLOAT_VERTEX_WORDS * within
    _write_rows(flat, at[vertex_float], positions[vertex_ids[vertex_float]].view(np.uint32))
    if grid is not None and not is_float.all():
        page_index = index[vertex_ids]
        base = np.minimum.reduceat(page_index, first_vertex, axis=0)
        offsets = page_index - base[vertex_page]
        assert offsets[~vertex_float].max() <= QUANTIZED_RANGE, "a page wider than its grid"
        pages[:, 8:11] = origin.astype(np.float32).view(np.uint32)
        pages[:, 11] = np.float32(step).view(np.uint32)
        pages[:, 12:15] = base.astype(np.uint32)
        quantized = ~node_float
        node_base = base[nodes.page[quantized]][:, None, :]
        # (a box reaching past the page's vertices is clipped to them: the page's triangles lie within)
        q_lo = np.clip(nodes.box_lo[quantized] - node_base, 0, QUANTIZED_RANGE).astype(np.uint32)
        q_hi = np.clip(nodes.box_hi[quantized] - node_base, 0, QUANTIZED_RANGE).astype(np.uint32)
        rows = np.zeros((int(quantized.sum()), 2, QUANTIZED_CHILD_WORDS), np.uint32)
        rows[..., 0] = q_lo[..., 0] | (q_lo[..., 1] << 16)
        rows[..., 1] = q_lo[..., 2] | (q_hi[..., 0] << 16)
        rows[..., 2] = q_hi[..., 1] | (q_hi[..., 2] << 16)
        rows[..., 3] = refs[quantized]
        _write_rows(flat, nodes.page[quantized] * page_words + HEADER_WORDS + nodes.local[quantized] * 2 *
                    QUANTIZED_CHILD_WORDS, rows)
        # vertex w's halves are the page's 3w, 3w + 1, 3w + 2: half h in word h // 2, low 16 bits when h is even
        q = ~vertex_float
        half = (3 * within[q][:, None] + np.arange(3)).reshape(-1)
        at = np.repeat(vertex_page[q] * page_words + at_verts[vertex_page[q]], 3) + half // 2
        value = offsets[q].astype(np.uint32).reshape(-1)
        low = half % 2 == 0
        flat[at[low]] = value[low]
        flat[at[~low]] |= value[~low] << 16  # (each word's high half once: no index repeats)
    packed = (local[0::3] | (local[1::3] << 10) | (local[2::3] << 20)).astype(np.uint32)
    tri_page = np.repeat(np.arange(page_count), page_tris)
    within = np.arange(len(ordered)) - np.repeat(page_start, page_tris)
    flat[tri_page * page_words + at_tris[tri_page] + CORNER_WORDS * within] = packed
    tri_coding = page_coding[tri_page]
    full = np.flatnonzero(tri_coding == ID_WORDS)
    flat[tri_page[full] * page_words + at_ids[tri_page[full]] + within[full]] = ordered[full].astype(np.uint32)
    short = np.flatnonzero(tri_coding == ID_DELTAS)  # offset k in word k // 2, the low 16 bits when k is even
    offset = (ordered[short].astype(np.int64) - id_low[tri_page[short]]).astype(np.uint32)
    at = tri_page[short] * page_words + at_ids[tri_page[short]] + within[short] // 2
    low = within[short] % 2 == 0
    flat[at[low]] = offset[low]
    flat[at[~low]] |= offset[~low] << 16


def _write_rows(flat: np.ndarray, at: np.ndarray, rows: np.ndarray) -> None:
    """Each row of ``rows`` (its words, flattened) at its word offset ``at`` of the pages."""
    width = int(np.prod(rows.shape[1:])) if rows.ndim > 1 else 1
    flat[(np.asarray(at)[:, None] + np.arange(width)).reshape(-1)] = rows.reshape(-1)
