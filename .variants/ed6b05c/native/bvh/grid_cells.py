"""The uniform grid of grid-based SAH builds (Garanzha et al., CGI 2011): ``GRID_CELLS`` cells per axis over
the references' centroid bounds, each reference assigned to its centroid's cell once, the cell packed in one
int that travels with the reference through every partition (so a level reads cells in order, and the
one-thread builder keeps a third of the local memory).
"""

from __future__ import annotations

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..intrinsics import aggregated_grow_box

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

CELL_BITS = 10
GRID_CELLS = 1 << CELL_BITS  # cells per axis
CELL_MASK = (1 << CELL_BITS) - 1
NO_TASK = -1
BIG = 1.0e30


@wp.func
def pack_cell(c: wp.vec3i) -> int:
    """A grid cell (each coordinate below GRID_CELLS = 2^10) in one int: the one-thread builder's references
    keep a third of the local memory."""
    return c[0] | (c[1] << CELL_BITS) | (c[2] << (2 * CELL_BITS))


@wp.func
def unpack_cell(p: int) -> wp.vec3i:
    return wp.vec3i(p & CELL_MASK, (p >> CELL_BITS) & CELL_MASK, p >> (2 * CELL_BITS))


@wp.func
def cell_on_axis(p: int, axis: int) -> int:
    return (p >> (CELL_BITS * axis)) & CELL_MASK


@wp.func
def centroid_cell(c: wp.vec3, lo: wp.vec3, hi: wp.vec3) -> wp.vec3i:
    """The grid cell of centroid c: GRID_CELLS a axis over the centroid bounds [lo, hi]."""
    extent = hi - lo
    cell = wp.vec3i(0, 0, 0)
    for k in range(3):
        if extent[k] > 0.0:
            cell[k] = wp.clamp(int((c[k] - lo[k]) / extent[k] * float(GRID_CELLS)), 0, GRID_CELLS - 1)
    return cell


@wp.func
def assign_cell(i: int, ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3), lo: wp.vec3, hi: wp.vec3,
                cell_at: wp.array(dtype=int), order: wp.array(dtype=int), task: wp.array(dtype=int)):
    """Reference i's grid cell in the centroid bounds [lo, hi] (packed); it starts in the root task, in
    place. Cells travel with their references through the partitions, so the levels read them in order."""
    cell_at[i] = pack_cell(centroid_cell(0.5 * (ref_lo[i] + ref_hi[i]), lo, hi))
    order[i] = i
    task[i] = 0


@wp.kernel
def assign_cells(ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                 centroid_lo: wp.array(dtype=wp.vec3), centroid_hi: wp.array(dtype=wp.vec3),
                 cell_at: wp.array(dtype=int), order: wp.array(dtype=int), task: wp.array(dtype=int)):
    assign_cell(wp.tid(), ref_lo, ref_hi, centroid_lo[0], centroid_hi[0], cell_at, order, task)


@wp.kernel
def counted_centroid_bounds(ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                            ref_count: wp.array(dtype=int), centroid_lo: wp.array(dtype=wp.vec3),
                            centroid_hi: wp.array(dtype=wp.vec3)):
    """The centroid bounds of the first ``ref_count[0]`` references (the box starts empty: BIG, -BIG)."""
    i = wp.tid()
    if i >= ref_count[0]:
        return
    c = 0.5 * (ref_lo[i] + ref_hi[i])
    aggregated_grow_box(centroid_lo, centroid_hi, 0, c, c)


@wp.kernel
def assign_counted_cells(ref_lo: wp.array(dtype=wp.vec3), ref_hi: wp.array(dtype=wp.vec3),
                         ref_count: wp.array(dtype=int), centroid_lo: wp.array(dtype=wp.vec3),
                         centroid_hi: wp.array(dtype=wp.vec3), cell_at: wp.array(dtype=int),
                         order: wp.array(dtype=int), task: wp.array(dtype=int)):
    """``assign_cells`` for the first ``ref_count[0]`` references; those beyond it are in no task (every
    round copies them across, in place)."""
    i = wp.tid()
    if i < ref_count[0]:
        assign_cell(i, ref_lo, ref_hi, centroid_lo[0], centroid_hi[0], cell_at, order, task)
    else:
        cell_at[i] = 0
        order[i] = i
        task[i] = NO_TASK
