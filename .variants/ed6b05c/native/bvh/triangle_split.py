"""Triangle splitting under a fixed reference budget, before a top-down SAH build.

Long thin or diagonal triangles have boxes that are mostly empty space; a big one inflates every node above
it. The budget (``budget * triangles`` references in all, fixed before the build) is a cap, not a target: a
triangle is split only where its box's empty area (its surface area beyond that of the triangle itself, twice
its area) exceeds m > 1 cells of a uniform subdivision of the scene's box into as many cells as triangles
(cells of ``PIECE_AREA_SCALE * A_scene / T^(2/3)``), into ceil(sqrt(m)) pieces (at most ``MAX_PIECES``). Why
not spend the whole budget: a duplicate reference costs a leaf test and a node wherever its box is already no
larger than its neighbours', and on scanned meshes (every triangle small, none thin) the budget spent in full
raised grid SAH's cost by 4-6% (teapot, dragon11k, bunny) and the teapot's steps per ray by up to 3.8%, while
taking 30% more leaf memory; and why the square root: m pieces (one cell each) made small rotated-room scenes
up to 4.6% worse by the SAH than no splits, where sqrt(m) gains 1.3-9.9% on every one (BENCHMARKS.md, session
13). Where the wanted pieces exceed the budget, the extra references are shared out in proportion to them by
rounding a running sum: triangle i gets ``floor(C_i) - floor(C_{i-1})`` with ``C_i = extra *
prefix_sum(wanted)_i / sum(wanted)``, so the shares telescope to at most the budget and small shares are not
all rounded away. A triangle with k pieces is cut into k equal slabs across its box's longest axis; each
reference's box is the box of the triangle clipped to its slab, so the references of a triangle cover exactly
that triangle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..intrinsics import aggregated_grow_box

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

MAX_PIECES = 16  # per triangle, to keep one triangle from taking the whole budget
# The cell of the module docstring, in units of A_scene / T^(2/3). Chosen on the CPU (budget 1.3; session 13;
# nodes visited plus triangles tested per ray, four-wide trees, camera / diffuse rays): at 0.5 the rotated
# rooms (4,032 and 100,800 triangles) take 15% / 15% and 19% / 20% fewer steps than unsplit (1.0: 9% / 10%,
# 13% / 16%; the whole budget spent, as before: 12% / 11%, 19% / 21%), scanned meshes stay unsplit but the teapot
# (2.5% more references, +0.3% steps; the whole budget: +1.5% / +3.8%).
PIECE_AREA_SCALE = 0.5
MAX_TRIANGLES = (1 << 31) // MAX_PIECES  # the wanted pieces' prefix sum is int32
SCENE_CHUNK = 256  # triangles folded per thread into the scene's box
OPEN_PLANE = 1.0e30
FLOAT_EPSILON = 1.1920929e-07  # float32 spacing at 1
CLIP_PAD_ULPS = 4.0  # a clipped point's rounding is within about two ulps per coordinate


@wp.func
def triangle_box(positions: wp.array(dtype=wp.vec3), triangles: wp.array2d(dtype=wp.int32), t: int):
    a = positions[triangles[t, 0]]
    b = positions[triangles[t, 1]]
    c = positions[triangles[t, 2]]
    return wp.min(wp.min(a, b), c), wp.max(wp.max(a, b), c)


@wp.kernel
def reduce_scene_box(positions: wp.array(dtype=wp.vec3), triangles: wp.array2d(dtype=wp.int32), count: int,
                     threads: int, scene_lo: wp.array(dtype=wp.vec3), scene_hi: wp.array(dtype=wp.vec3)):
    """The triangles' box (unreferenced vertices play no part), as ``lbvh.reduce_centroid_bounds``."""
    lo = wp.vec3(OPEN_PLANE)
    hi = wp.vec3(-OPEN_PLANE)
    for t in range(wp.tid(), count, threads):
        t_lo, t_hi = triangle_box(positions, triangles, t)
        lo = wp.min(lo, t_lo)
        hi = wp.max(hi, t_hi)
    aggregated_grow_box(scene_lo, scene_hi, 0, lo, hi)


@wp.kernel
def compute_wanted_pieces(positions: wp.array(dtype=wp.vec3), triangles: wp.array2d(dtype=wp.int32),
                          scene_lo: wp.array(dtype=wp.vec3), scene_hi: wp.array(dtype=wp.vec3),
                          cells: float, piece_area_scale: float, wanted: wp.array(dtype=int)):
    """Extra pieces triangle t wants: ceil(sqrt(m)) - 1 for an empty area of m > 1 cells (module docstring)."""
    t = wp.tid()
    a = positions[triangles[t, 0]]
    b = positions[triangles[t, 1]]
    c = positions[triangles[t, 2]]
    d = wp.max(wp.max(a, b), c) - wp.min(wp.min(a, b), c)
    box_area = 2.0 * (d[0] * d[1] + d[1] * d[2] + d[2] * d[0])
    tri_area = wp.length(wp.cross(b - a, c - a))  # twice the triangle's area: both sides
    s = scene_hi[0] - scene_lo[0]
    cell_area = piece_area_scale * 2.0 * (s[0] * s[1] + s[1] * s[2] + s[2] * s[0]) / cells
    extra = 0
    empty = box_area - tri_area
    if cell_area > 0.0 and empty > cell_area:
        extra = int(wp.min(wp.ceil(wp.sqrt(empty / cell_area)) - 1.0, float(MAX_PIECES - 1)))
    wanted[t] = extra


@wp.func
def running_share(cumulative: wp.array(dtype=int), i: int, extra: int) -> int:
    """floor(C_i) of the module's running sum; every wanted piece while the budget holds them all."""
    total = cumulative[cumulative.shape[0] - 1]
    if i < 0 or total <= 0:
        return 0
    if total <= extra:
        return cumulative[i]
    return int(wp.floor(wp.float64(extra) * wp.float64(cumulative[i]) / wp.float64(total)))


@wp.kernel
def assign_pieces(cumulative: wp.array(dtype=int), extra: int, pieces: wp.array(dtype=int)):
    t = wp.tid()
    share = running_share(cumulative, t, extra) - running_share(cumulative, t - 1, extra)
    pieces[t] = 1 + wp.clamp(share, 0, MAX_PIECES - 1)


@wp.func
def clip_edge(p: wp.vec3, q: wp.vec3, axis: int, lo_plane: float, hi_plane: float, box_lo: wp.vec3,
              box_hi: wp.vec3):
    """Grow the box by the part of segment pq inside the slab [lo_plane, hi_plane] along axis."""
    pa = wp.where(axis == 0, p[0], wp.where(axis == 1, p[1], p[2]))
    qa = wp.where(axis == 0, q[0], wp.where(axis == 1, q[1], q[2]))
    if pa >= lo_plane and pa <= hi_plane:
        box_lo = wp.min(box_lo, p)
        box_hi = wp.max(box_hi, p)
    if pa != qa:
        for k in range(2):
            plane = wp.where(k == 0, lo_plane, hi_plane)
            s = (plane - pa) / (qa - pa)
            if s >= 0.0 and s <= 1.0:  # never beyond the outer slabs' planes (at +-OPEN_PLANE)
                x = p + s * (q - p)
                box_lo = wp.min(box_lo, x)
                box_hi = wp.max(box_hi, x)
    return box_lo, box_hi


@wp.kernel
def emit_references(positions: wp.array(dtype=wp.vec3), triangles: wp.array2d(dtype=wp.int32),
                    pieces: wp.array(dtype=int), offsets: wp.array(dtype=int), ref_lo: wp.array(dtype=wp.vec3),
                    ref_hi: wp.array(dtype=wp.vec3), ref_triangle: wp.array(dtype=int)):
    t = wp.tid()
    a = positions[triangles[t, 0]]
    b = positions[triangles[t, 1]]
    c = positions[triangles[t, 2]]
    lo = wp.min(wp.min(a, b), c)
    hi = wp.max(wp.max(a, b), c)
    count = pieces[t]
    base = offsets[t]
    if count == 1:
        ref_lo[base] = lo
        ref_hi[base] = hi
        ref_triangle[base] = t
        return
    d = hi - lo
    axis = int(0)
    if d[1] > d[axis]:
        axis = 1
    if d[2] > wp.where(axis == 0, d[0], d[1]):
        axis = 2
    start = wp.where(axis == 0, lo[0], wp.where(axis == 1, lo[1], lo[2]))
    extent = wp.where(axis == 0, d[0], wp.where(axis == 1, d[1], d[2]))
    magnitude = wp.max(wp.max(wp.abs(lo[0]), wp.abs(hi[0])),
                       wp.max(wp.max(wp.abs(lo[1]), wp.abs(hi[1])), wp.max(wp.abs(lo[2]), wp.abs(hi[2]))))
    pad = wp.vec3(CLIP_PAD_ULPS * FLOAT_EPSILON * magnitude)
    for k in range(count):
        # The outer slabs are open: start + extent can round below the box's top (and a crossing parameter to
        # 1), which once dropped the corners lying on it from the last piece.
        plane_lo = start + extent * float(k) / float(count)
        plane_hi = start + extent * float(k + 1) / float(count)
        if k == 0:
            plane_lo = -OPEN_PLANE
        if k == count - 1:
            plane_hi = OPEN_PLANE
        box_lo = wp.vec3(1.0e30)
        box_hi = wp.vec3(-1.0e30)
        box_lo, box_hi = clip_edge(a, b, axis, plane_lo, plane_hi, box_lo, box_hi)
        box_lo, box_hi = clip_edge(b, c, axis, plane_lo, plane_hi, box_lo, box_hi)
        box_lo, box_hi = clip_edge(c, a, axis, plane_lo, plane_hi, box_lo, box_hi)
        # Clipping points are rounded, either way (and differently where the compiler fuses p + s (q - p)):
        # pad each piece by a few units in the last place of the triangle's coordinates so that the pieces
        # still cover the whole triangle, then keep it inside the triangle's (exact) box and non-empty (a
        # slab of a continuous triangle always holds part of it).
        box_lo = wp.max(wp.min(box_lo - pad, hi), lo)
        box_hi = wp.min(wp.max(box_hi + pad, box_lo), hi)
        ref_lo[base + k] = box_lo
        ref_hi[base + k] = box_hi
        ref_triangle[base + k] = t


def split_triangles(positions: wp.array, triangles: wp.array, budget: float):
    """(ref_lo, ref_hi, ref_triangle) with at most floor(budget * T) references (budget >= 1)."""
    return split_references(positions, triangles, split_pieces(positions, triangles, budget))[:3]


def split_pieces(positions: wp.array, triangles: wp.array, budget: float,
                 piece_area_scale: float | None = None) -> wp.array:
    """How many references each triangle becomes (int [T], each 1..MAX_PIECES, at most floor(budget * T) in
    all): as many as it wants (module docstring) while the budget holds them. ``piece_area_scale``: the
    empty area a piece may keep, in cells (default ``PIECE_AREA_SCALE``, read at the call)."""
    if piece_area_scale is None:
        piece_area_scale = PIECE_AREA_SCALE
    if budget < 1.0:
        raise ValueError(f"split budget {budget} must be at least 1 (one reference per triangle)")
    device = positions.device
    n = int(triangles.shape[0])
    if n > MAX_TRIANGLES:
        raise ValueError(f"triangle splitting: {n} triangles, at most {MAX_TRIANGLES}")
    scene_lo = wp.full(1, wp.vec3(np.inf), dtype=wp.vec3, device=device)
    scene_hi = wp.full(1, wp.vec3(-np.inf), dtype=wp.vec3, device=device)
    threads = max(1, (n + SCENE_CHUNK - 1) // SCENE_CHUNK)
    wp.launch(reduce_scene_box, dim=threads, inputs=[positions, triangles, n, threads, scene_lo, scene_hi],
              device=device)
    wanted = wp.empty(n, dtype=int, device=device)
    wp.launch(compute_wanted_pieces, dim=n, device=device,
              inputs=[positions, triangles, scene_lo, scene_hi, float(n) ** (2.0 / 3.0), piece_area_scale, wanted])
    cumulative = wp.empty(n, dtype=int, device=device)
    wp.utils.array_scan(wanted, cumulative, inclusive=True)
    pieces = wp.empty(n, dtype=int, device=device)
    extra = int(np.floor(budget * n)) - n  # not floor((budget - 1) * n): 0.2 * 500 rounds below 100
    wp.launch(assign_pieces, dim=n, inputs=[cumulative, extra, pieces], device=device)
    return pieces


@dataclass
class SplitReferences:
    """How a tree's triangles were cut: kept by trees over split triangles, so a refit cuts the moved
    triangles into the same pieces (slabs across each one's current longest axis: any slabs cover it) and
    its leaves keep the pieces' boxes, not the whole triangles' ones, which would overlap every sibling."""

    pieces: wp.array  # int [T]: references of each triangle
    offsets: wp.array  # int [T]: each triangle's first reference
    leaf_references: wp.array  # int [R]: the reference each leaf slot holds (the tree's prim_order names triangles)

    @property
    def count(self) -> int:  # R
        return int(self.leaf_references.shape[0])

    @property
    def nbytes(self) -> int:
        return self.pieces.capacity + self.offsets.capacity + self.leaf_references.capacity


def split_references(positions: wp.array, triangles: wp.array, pieces: wp.array):
    """(ref_lo, ref_hi, ref_triangle, offsets): triangle t cut into ``pieces[t]`` slabs (``emit_references``),
    its first reference at ``offsets[t]``."""
    device = positions.device
    n = int(triangles.shape[0])
    offsets = wp.empty(n, dtype=int, device=device)
    wp.utils.array_scan(pieces, offsets, inclusive=False)
    refs = int(offsets[n - 1:n].numpy()[0] + pieces[n - 1:n].numpy()[0])
    return (*cut_triangles(positions, triangles, pieces, offsets, refs), offsets)


def reference_boxes(positions: wp.array, triangles: wp.array, references: SplitReferences):
    """(ref_lo, ref_hi) of the triangles at ``positions`` cut as before (a refit's leaf boxes)."""
    lo, hi, _ = cut_triangles(positions, triangles, references.pieces, references.offsets, references.count)
    return lo, hi


def cut_triangles(positions: wp.array, triangles: wp.array, pieces: wp.array, offsets: wp.array, refs: int):
    """(ref_lo, ref_hi, ref_triangle) [refs]: triangle t's ``pieces[t]`` slab boxes from ``offsets[t]`` on."""
    device = positions.device
    ref_lo = wp.empty(refs, dtype=wp.vec3, device=device)
    ref_hi = wp.empty(refs, dtype=wp.vec3, device=device)
    ref_triangle = wp.empty(refs, dtype=int, device=device)
    wp.launch(emit_references, dim=int(triangles.shape[0]), device=device,
              inputs=[positions, triangles, pieces, offsets, ref_lo, ref_hi, ref_triangle])
    return ref_lo, ref_hi, ref_triangle
