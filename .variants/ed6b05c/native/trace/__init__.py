"""Traversal: robust intersection primitives and the two-level closest/any-hit query."""

from .intersect import RayFrame, intersect_box, intersect_triangle, make_ray_frame, offset_ray_origin
from .traverse import NO_HIT, Hit, SceneGeometry, trace_ray

__all__ = ["RayFrame", "intersect_box", "intersect_triangle", "make_ray_frame", "offset_ray_origin", "NO_HIT",
           "Hit", "SceneGeometry", "trace_ray"]
