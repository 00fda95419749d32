"""Builders behind one interface, chosen by name (as Embree's build qualities or tinybvh's Build*).

Every builder takes primitive boxes on a device and returns a ``Bvh2`` on that device.
"""

from __future__ import annotations

from typing import Callable

import warp as wp

from .hlbvh2 import build_hlbvh2
from .layout import Bvh2
from .lbvh import build_lbvh
from .refit import compute_triangle_bounds

BUILDERS: dict[str, Callable[[wp.array, wp.array], Bvh2]] = {
    "lbvh": build_lbvh,  # one primitive per leaf (Karras as published)
    # Contiguous ranges of up to 4 collapsed into leaves without a cost model: measured slower on the GPU
    # (dragon camera rays 1193 vs 1387 Mrays/s on an H100, BENCHMARKS.md); kept for comparison.
    "lbvh4": lambda lo, hi: build_lbvh(lo, hi, max_leaf_size=4),
    "hlbvh2": build_hlbvh2,  # Garanzha et al. 2011: SAH over 15-bit Morton clusters, work-queue bottom levels
}


def build_bvh(prim_lo: wp.array, prim_hi: wp.array, builder: str = "lbvh") -> Bvh2:
    try:
        build = BUILDERS[builder]
    except KeyError:
        raise ValueError(f"unknown BVH builder '{builder}'; choose one of {sorted(BUILDERS)}") from None
    return build(prim_lo, prim_hi)


def triangle_bounds(positions: wp.array, triangles: wp.array) -> tuple[wp.array, wp.array]:
    """Per-triangle boxes (vec3 lo, hi) of ``triangles`` int32 [T,3] over ``positions`` vec3 [V]."""
    n = int(triangles.shape[0])
    lo = wp.empty(n, dtype=wp.vec3, device=positions.device)
    hi = wp.empty(n, dtype=wp.vec3, device=positions.device)
    wp.launch(compute_triangle_bounds, dim=n, inputs=[positions, triangles, lo, hi], device=positions.device)
    return lo, hi
