"""Lantern's native core: scene arrays, BVHs, traversal and the path tracer, as Warp kernels.

Nothing here imports ``bpy``: the core renders a saved scene file on a machine without Blender.
"""

import warp as _warp

from .errors import BudgetError, SceneError

# Keep Warp's banner and per-module load lines out of Blender's console and test logs; warnings still show.
_warp.config.quiet = True
_warp.config.log_level = _warp.LOG_WARNING

__all__ = ["BudgetError", "SceneError"]
