"""BVH construction and update, in pipeline order: primitive boxes → a builder by name (``builders``: lbvh,
hlbvh2, grid_sah) → the binary layout every builder emits (``layout``) → the tracer's four-wide collapse
(``wide``, ``wide_sah``) → refits of moved primitives (``refit``)."""

from .builders import BUILDERS, build_bvh, build_triangle_bvh, triangle_bounds
from .layout import Bvh2, HostBvh2, sah_cost
from .refit import refit_bottom_up

__all__ = ["BUILDERS", "build_bvh", "build_triangle_bvh", "triangle_bounds", "Bvh2", "HostBvh2", "sah_cost",
           "refit_bottom_up"]
