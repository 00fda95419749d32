"""Builders behind one interface, chosen by name (as Embree's build qualities or tinybvh's Build*).

Every builder takes primitive boxes on a device and returns a ``Bvh2`` on that device.
"""

from __future__ import annotations

from typing import Callable

import warp as wp

from .grid_clusters import build_clustered_grid_sah
from .grid_sah import as_triangles, build_grid_sah
from .hlbvh2 import build_hlbvh2
from .layout import Bvh2
from .leaves import collapse_leaves
from .lbvh import build_lbvh
from .refit import compute_triangle_bounds
from .triangle_split import MAX_TRIANGLES, SplitReferences, split_pieces, split_references

BUILDERS: dict[str, Callable[[wp.array, wp.array], Bvh2]] = {
    "lbvh": build_lbvh,  # one primitive per leaf (Karras as published)
    # Contiguous ranges of up to 4 collapsed into leaves without a cost model: measured slower on the GPU
    # (dragon camera rays 1193 vs 1387 Mrays/s on an H100, BENCHMARKS.md); kept for comparison.
    "lbvh4": lambda lo, hi: build_lbvh(lo, hi, max_leaf_size=4),
    # Garanzha et al. 2011: SAH over 15-bit Morton clusters above radix-tree bottom levels, those built by
    # one bottom-up climb with their boxes (default) or, as in the paper, level by level from a work queue.
    "hlbvh2": build_hlbvh2,
    "hlbvh2_queue": lambda lo, hi: build_hlbvh2(lo, hi, bottom="queue"),
    # Leaves of up to four primitives, as the paper's trees: a third of the nodes and memory.
    "hlbvh2_4": lambda lo, hi: build_hlbvh2(lo, hi, max_leaf_size=4),
    "grid_sah": build_grid_sah,  # Garanzha et al. CGI 2011: binned SAH on a uniform grid's cell planes
    # Subtrees of up to four primitives become leaves where the SAH says so (bvh/leaves.py).
    "grid_sah_4": lambda lo, hi: collapse_leaves(build_grid_sah(lo, hi), lo, hi, 4),
    # The same with its top levels over the grid's coarse cells (15 Morton bits, as HLBVH2's clusters), the
    # level loop starting below them at every cluster at once (bvh/grid_clusters.py).
    "grid_sah_clustered": build_clustered_grid_sah,
}
# Builders that split triangles into several references: (positions, triangles, budget) → Bvh2.
SPLITTING_BUILDERS = ("grid_sah_split",)
DEFAULT_SPLIT_BUDGET = 1.3


def build_bvh(prim_lo: wp.array, prim_hi: wp.array, builder: str = "lbvh", **options) -> Bvh2:
    """``options``: keyword arguments of the builder's own function (e.g. hlbvh2's ``top_levels``)."""
    try:
        build = BUILDERS[builder]
    except KeyError:
        raise ValueError(f"unknown BVH builder '{builder}'; choose one of {sorted(BUILDERS)}") from None
    return build(prim_lo, prim_hi, **options)


def build_triangle_bvh(positions: wp.array, triangles: wp.array, builder: str = "lbvh",
                       split_budget: float = DEFAULT_SPLIT_BUDGET, **options) -> Bvh2:
    """A Bvh2 over a mesh's triangles: by box (every builder; ``options`` as ``build_bvh``'s), or grid SAH
    over split references (``grid_sah_split``: at most ``split_budget`` references per triangle on average;
    a mesh none of whose triangles is worth splitting gets grid SAH's own tree)."""
    if builder == "grid_sah_split" and int(triangles.shape[0]) > MAX_TRIANGLES:
        builder = "grid_sah"  # too many triangles for the wanted pieces' int32 prefix sum: no splits
    if builder == "grid_sah_split":
        pieces = split_pieces(positions, triangles, split_budget)
        ref_lo, ref_hi, ref_triangle, offsets = split_references(positions, triangles, pieces)
        tree = build_grid_sah(ref_lo, ref_hi, **options)
        if ref_lo.shape[0] == triangles.shape[0]:  # one reference a triangle, each the triangle's own box
            return tree
        leaf_references = tree.prim_order
        tree = as_triangles(tree, ref_triangle)
        tree.split_references = SplitReferences(pieces, offsets, leaf_references)
        return tree
    return build_bvh(*triangle_bounds(positions, triangles), builder, **options)


def triangle_bounds(positions: wp.array, triangles: wp.array) -> tuple[wp.array, wp.array]:
    """Per-triangle boxes (vec3 lo, hi) of ``triangles`` int32 [T,3] over ``positions`` vec3 [V]."""
    n = int(triangles.shape[0])
    lo = wp.empty(n, dtype=wp.vec3, device=positions.device)
    hi = wp.empty(n, dtype=wp.vec3, device=positions.device)
    wp.launch(compute_triangle_bounds, dim=n, inputs=[positions, triangles, lo, hi], device=positions.device)
    return lo, hi
