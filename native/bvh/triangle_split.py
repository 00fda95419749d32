"""Triangle splitting under a fixed reference budget, before a top-down SAH build.

Long thin or diagonal triangles have boxes that are mostly empty space. The extra references are shared
out in proportion to ``priority_i``, the box's surface area beyond that of the triangle itself (twice its
area), by rounding a running sum: triangle i gets ``floor(C_i) - floor(C_{i-1})`` with
``C_i = extra * prefix_sum(priority)_i / sum(priority)`` clamped to ``extra``, so the shares telescope to at
most the budget fixed before the build (``budget * triangles`` references in all) and small shares are not
all rounded away. A triangle with k shares is cut into k + 1
equal slabs across its box's longest axis; each reference's box is the box of the triangle clipped to its
slab, so the references of a triangle cover exactly that triangle.
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile

MAX_PIECES = 16  # per triangle, to keep one triangle from taking the whole budget
OPEN_PLANE = 1.0e30
FLOAT_EPSILON = 1.1920929e-07  # float32 spacing at 1
CLIP_PAD_ULPS = 4.0  # a clipped point's rounding is within about two ulps per coordinate


@wp.kernel
def compute_split_priority(positions: wp.array(dtype=wp.vec3), triangles: wp.array2d(dtype=wp.int32),
                           priority: wp.array(dtype=float)):
    t = wp.tid()
    a = positions[triangles[t, 0]]
    b = positions[triangles[t, 1]]
    c = positions[triangles[t, 2]]
    d = wp.max(wp.max(a, b), c) - wp.min(wp.min(a, b), c)
    box_area = 2.0 * (d[0] * d[1] + d[1] * d[2] + d[2] * d[0])
    tri_area = wp.length(wp.cross(b - a, c - a))  # twice the triangle's area: both sides
    p = wp.max(box_area - tri_area, 0.0)
    priority[t] = p


@wp.func
def running_share(cumulative: wp.array(dtype=float), i: int, extra: float) -> float:
    total = cumulative[cumulative.shape[0] - 1]
    if i < 0 or total <= 0.0:
        return 0.0
    return wp.floor(wp.min(extra * (cumulative[i] / total), extra))


@wp.kernel
def assign_pieces(cumulative: wp.array(dtype=float), extra: float, pieces: wp.array(dtype=int)):
    t = wp.tid()
    share = int(running_share(cumulative, t, extra) - running_share(cumulative, t - 1, extra))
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
    if budget < 1.0:
        raise ValueError(f"split budget {budget} must be at least 1 (one reference per triangle)")
    device = positions.device
    n = int(triangles.shape[0])
    priority = wp.empty(n, dtype=float, device=device)
    cumulative = wp.empty(n, dtype=float, device=device)
    pieces = wp.empty(n, dtype=int, device=device)
    offsets = wp.empty(n, dtype=int, device=device)
    extra = float(np.floor((budget - 1.0) * n))
    wp.launch(compute_split_priority, dim=n, inputs=[positions, triangles, priority], device=device)
    wp.utils.array_scan(priority, cumulative, inclusive=True)
    wp.launch(assign_pieces, dim=n, inputs=[cumulative, extra, pieces], device=device)
    wp.utils.array_scan(pieces, offsets, inclusive=False)
    refs = int(offsets[n - 1:n].numpy()[0] + pieces[n - 1:n].numpy()[0])
    ref_lo = wp.empty(refs, dtype=wp.vec3, device=device)
    ref_hi = wp.empty(refs, dtype=wp.vec3, device=device)
    ref_triangle = wp.empty(refs, dtype=int, device=device)
    wp.launch(emit_references, dim=n, inputs=[positions, triangles, pieces, offsets, ref_lo, ref_hi, ref_triangle],
              device=device)
    return ref_lo, ref_hi, ref_triangle
