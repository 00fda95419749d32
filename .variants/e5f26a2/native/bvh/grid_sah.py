"""Grid-based binned SAH (after Garanzha, Premoze, Bely and Galaktionov, "Grid-based SAH BVH construction
on a GPU", CGI 2011), optionally over split triangle references (``triangle_split``): the builder's entry
points, which pick its driver.

A uniform grid of ``GRID_CELLS`` cells per axis spans the centroid bounds; every reference is assigned to
its centroid's cell once (``grid_cells``). A node owns a box of grid cells; its candidate splits are the
cell planes inside it, grouped into at most ``MAX_BINS`` bins per axis, so each node costs a bounded amount
of work per reference (``grid_node_steps``) and the tree is built breadth first, one level per round of
launches (``grid_levels``):
  clear bins → bin references (atomics into their node's bins) → choose splits (SAH sweep per node and
  axis) → partition references (atomic cursors per child) into the other buffer, where references
  already in leaves are copied to the same places.
A node whose references share one bin on every axis is split at its middle reference (any partition is
valid). References that reach a leaf are final; the rounds repeat while nodes remain, driven on the device
(``level_loop``: one CUDA graph for the whole loop where the driver allows). Nodes of a few references are
finished by one thread each (``grid_small_nodes``); builds over a few thousand references (HLBVH2's
clusters, small meshes) run as one thread block instead of the level loop (``grid_one_block``).

Final renders build with it (``builders``: over split references where splitting pays): the best trees here
(dragon SAH 51.9 against HLBVH2's 56.7 and LBVH's 60.8) for a few times HLBVH2's build time.
"""

from __future__ import annotations

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from .grid_cells import BIG, assign_cells, assign_counted_cells, counted_centroid_bounds
from .grid_levels import level_loop_hierarchy, seed_counted_root, set_root
from .grid_node_steps import SMALL_TASK_REFS, GridSahHierarchy, SmallTasks, TaskLevel
from .grid_one_block import ONE_BLOCK_REFS, hierarchy_in_one_block
from .layout import Bvh2, check_build_inputs
from .lbvh import build_lbvh, centroid_bounds
from .level_loop import LevelLoop
from .refit import refit_bottom_up

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

HAND_OVER_REFS = SMALL_TASK_REFS  # nodes of this many references or fewer go to one thread each


def build_grid_sah(prim_lo: wp.array, prim_hi: wp.array, ref_triangle: wp.array | None = None) -> Bvh2:
    """A Bvh2 over reference boxes (vec3 [R]). With ``ref_triangle`` (references of split triangles) the
    leaves' ``prim_order`` holds triangle ids (``build_triangle_bvh`` keeps the references for refits)."""
    device = prim_lo.device
    n = int(prim_lo.shape[0])
    check_build_inputs("build_grid_sah", n)
    if n < 2:
        return as_triangles(build_lbvh(prim_lo, prim_hi), ref_triangle)
    h = grid_sah_hierarchy(prim_lo, prim_hi)
    tree = Bvh2(wp.empty((3 * h.node_count, 4), dtype=float, device=device), h.children, h.prim_order,
                h.node_parent, wp.empty(2, dtype=wp.vec3, device=device), "grid_sah", n)
    refit_bottom_up(tree, prim_lo, prim_hi)
    return as_triangles(tree, ref_triangle)


def grid_sah_hierarchy(prim_lo: wp.array, prim_hi: wp.array, weights: wp.array | None = None,
                       count: wp.array | None = None, small_task_refs: int = HAND_OVER_REFS) -> GridSahHierarchy:
    """The grid-SAH topology over R >= 2 reference boxes (see ``build_grid_sah``), without node boxes, one
    reference per leaf. ``weights`` (int [R], default 1) is what the SAH counts per reference: HLBVH2 gives
    each cluster its size. ``count`` (int [1] on the device): how many of the R references exist, for callers
    that know it only on the device (HLBVH2's clusters); the result then has R - 1 node slots, of which the
    first count - 1 are the tree's. Nothing is read back, so the build can be recorded in a CUDA graph.
    Nodes of at most ``small_task_refs`` (<= SMALL_TASK_REFS; tests vary it) references are finished by one
    thread each.

    The driver: builds of at most ONE_BLOCK_REFS references run as one launch of one thread block
    (``grid_one_block``: four barriers a level where the level loop spends a round of launches), except while
    a graph is being recorded, whose replays run the level loop's rounds over every SM without the host
    (HLBVH2's top levels, H200 session 10: dragon 1.49 against 2.52 ms replayed); larger ones by the level
    loop (``grid_levels``)."""
    device = prim_lo.device
    n = int(prim_lo.shape[0])
    check_build_inputs("grid_sah_hierarchy", n)
    if n < 2:
        raise ValueError(f"grid_sah_hierarchy: needs at least two references, got {n}")
    if not 1 <= small_task_refs <= SMALL_TASK_REFS:
        raise ValueError(f"grid SAH: small_task_refs {small_task_refs} must be in 1..{SMALL_TASK_REFS}")
    if weights is None:
        weights = wp.empty(0, dtype=int, device=device)
    if n <= ONE_BLOCK_REFS and not device.is_capturing:
        return hierarchy_in_one_block(prim_lo, prim_hi, weights, small_task_refs, count)
    if count is None:
        def seed(level: TaskLevel, loop: LevelLoop, small: SmallTasks, node_counter: wp.array, children: wp.array,
                 node_parent: wp.array) -> list:
            """Level 0's one task: the root over every reference, each in its own grid cell."""
            centroid_lo, centroid_hi = centroid_bounds(prim_lo, prim_hi)
            wp.launch(assign_cells, dim=n, device=device,
                      inputs=[prim_lo, prim_hi, centroid_lo, centroid_hi, level.cell, level.order, level.task])
            set_root(level, n)
            return [centroid_lo, centroid_hi]
    else:
        def seed(level: TaskLevel, loop: LevelLoop, small: SmallTasks, node_counter: wp.array, children: wp.array,
                 node_parent: wp.array) -> list:
            """Level 0's root over the first ``count[0]`` references, all read on the device."""
            centroid_lo = wp.full(1, wp.vec3(BIG), dtype=wp.vec3, device=device)
            centroid_hi = wp.full(1, wp.vec3(-BIG), dtype=wp.vec3, device=device)
            wp.launch(counted_centroid_bounds, dim=n, device=device, inputs=[prim_lo, prim_hi, count, centroid_lo,
                                                                             centroid_hi])
            wp.launch(assign_counted_cells, dim=n, device=device,
                      inputs=[prim_lo, prim_hi, count, centroid_lo, centroid_hi, level.cell, level.order,
                              level.task])
            wp.launch(seed_counted_root, dim=1, device=device,
                      inputs=[count, loop.level_counts, level.node, level.first, level.last, level.cell_lo,
                              level.cell_hi])
            return [centroid_lo, centroid_hi]
    return level_loop_hierarchy(prim_lo, prim_hi, weights, small_task_refs, seed,
                                root_tasks=1 if count is None else 0)


def as_triangles(tree: Bvh2, ref_triangle: wp.array | None) -> Bvh2:
    """Leaves of split references name their triangle, which is what traversal intersects."""
    if ref_triangle is None:
        return tree
    mapped = wp.empty_like(tree.prim_order)
    wp.launch(map_references, dim=tree.prim_order.shape[0], inputs=[tree.prim_order, ref_triangle, mapped],
              device=tree.prim_order.device)
    tree.prim_order = mapped
    tree.builder += "+splits"
    return tree


@wp.kernel
def map_references(order: wp.array(dtype=int), ref_triangle: wp.array(dtype=int), out: wp.array(dtype=int)):
    i = wp.tid()
    out[i] = ref_triangle[order[i]]
