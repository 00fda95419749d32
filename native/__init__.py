"""Lantern's native core: scene arrays, BVHs, traversal and the path tracer, as Warp kernels.

Nothing here imports ``bpy``: the core renders a saved scene file on a machine without Blender.
"""

from .errors import BudgetError, SceneError

__all__ = ["BudgetError", "SceneError"]
