"""BVH construction and update: node layout, builders (by name), refit, quality metrics."""

from .builders import BUILDERS, SPLITTING_BUILDERS, build_bvh, build_triangle_bvh, triangle_bounds
from .layout import Bvh2, HostBvh2, sah_cost
from .refit import refit_bottom_up

__all__ = ["BUILDERS", "SPLITTING_BUILDERS", "build_bvh", "build_triangle_bvh", "triangle_bounds", "Bvh2", "HostBvh2", "sah_cost", "refit_bottom_up"]
