"""Lantern's native core: scene arrays, BVHs, traversal and the path tracer, as Warp kernels.

Nothing here imports ``bpy``: the core renders a saved scene file on a machine without Blender.
"""

import warp as _warp

from .errors import BudgetError, SceneError

_warp.config.quiet = True  # keep Warp's banner out of Blender's console and test logs

__all__ = ["BudgetError", "SceneError"]
