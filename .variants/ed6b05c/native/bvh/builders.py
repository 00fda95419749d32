"""The mesh BVH builders by name, one call for every caller (as Embree's build qualities or tinybvh's Build*).

    lbvh      Karras' Morton radix tree (``lbvh``): the top level over instances, and the tests' reference.
    hlbvh2    Garanzha et al. 2011 (``hlbvh2``): the fast builder, for the viewport and per-frame rebuilds.
              Dragon (871K triangles), H200: 3.55 ms direct, 1.49 replayed (``captured``); SAH 56.7.
    grid_sah  Garanzha et al. CGI 2011 (``grid_sah``) over triangles split where their boxes are mostly
              empty (``triangle_split``, at most ``split_budget`` references a triangle): the quality builder
              for final renders. Dragon SAH 51.9 (no split pays there: grid SAH's own tree); rotated rooms 15-22%
              fewer steps a ray than without splits.

Every builder emits a ``Bvh2`` with one primitive per leaf on the inputs' device; the tracer's wide collapse
(``wide``) chooses multi-primitive leaves by the SAH.
"""

from __future__ import annotations

from typing import Callable

import warp as wp

from .grid_sah import as_triangles, build_grid_sah
from .hlbvh2 import build_hlbvh2
from .layout import Bvh2
from .lbvh import build_lbvh
from .refit import compute_triangle_bounds
from .triangle_split import MAX_TRIANGLES, SplitReferences, split_pieces, split_references

BUILDERS: dict[str, Callable[..., Bvh2]] = {"lbvh": build_lbvh, "hlbvh2": build_hlbvh2, "grid_sah": build_grid_sah}
# At most this many references a triangle on average (1.0: no splits): grid SAH's splits (BENCHMARKS.md).
DEFAULT_SPLIT_BUDGET = 1.3


def check_builder(builder: str) -> None:
    if builder not in BUILDERS:
        raise ValueError(f"unknown BVH builder '{builder}'; choose one of {sorted(BUILDERS)}")


def build_bvh(prim_lo: wp.array, prim_hi: wp.array, builder: str = "lbvh", **options) -> Bvh2:
    """A Bvh2 over primitive boxes; ``options``: keyword arguments of the builder's own function (e.g.
    hlbvh2's ``cluster_bits``)."""
    check_builder(builder)
    return BUILDERS[builder](prim_lo, prim_hi, **options)


def build_triangle_bvh(positions: wp.array, triangles: wp.array, builder: str = "lbvh",
                       split_budget: float = DEFAULT_SPLIT_BUDGET, **options) -> Bvh2:
    """A Bvh2 over a mesh's triangles (``triangles`` int32 [3T] or [T,3] over ``positions`` vec3 [V]).
    ``grid_sah`` builds over split references (at most ``split_budget`` a triangle on average); a mesh none
    of whose triangles is worth splitting, or one beyond the splitting limit (MAX_TRIANGLES), gets grid SAH
    over whole triangles. The others build over the triangles' boxes (``options`` as ``build_bvh``'s)."""
    check_builder(builder)
    if builder != "grid_sah" or split_budget <= 1.0 or int(triangles.shape[0]) > MAX_TRIANGLES:
        return build_bvh(*triangle_bounds(positions, triangles), builder, **options)
    pieces = split_pieces(positions, triangles, split_budget)
    ref_lo, ref_hi, ref_triangle, offsets = split_references(positions, triangles, pieces)
    tree = build_grid_sah(ref_lo, ref_hi)
    if ref_lo.shape[0] == triangles.shape[0]:  # one reference a triangle, each the triangle's own box
        return tree
    leaf_references = tree.prim_order
    tree = as_triangles(tree, ref_triangle)
    tree.split_references = SplitReferences(pieces, offsets, leaf_references)
    return tree


def triangle_bounds(positions: wp.array, triangles: wp.array) -> tuple[wp.array, wp.array]:
    """Per-triangle boxes (vec3 lo, hi) of ``triangles`` int32 [T,3] over ``positions`` vec3 [V]."""
    n = int(triangles.shape[0])
    lo = wp.empty(n, dtype=wp.vec3, device=positions.device)
    hi = wp.empty(n, dtype=wp.vec3, device=positions.device)
    wp.launch(compute_triangle_bounds, dim=n, inputs=[positions, triangles, lo, hi], device=positions.device)
    return lo, hi
