"""Lantern: a path-tracing render engine for animated and massive scenes (Warp kernels on CUDA or CPU)."""

from __future__ import annotations

import bpy
from bpy.app.handlers import persistent

from . import engine, kernels, properties, ui
from .session import release_all_sessions


@persistent
def _release_on_file_change(*_args):
    """A new or loaded file closes every scene: drop their cached BVHs and device buffers."""
    release_all_sessions()


def register():
    bpy.utils.register_class(properties.LanternSceneSettings)
    bpy.utils.register_class(engine.LanternRenderEngine)
    ui.register()
    bpy.app.handlers.load_pre.append(_release_on_file_change)
    kernels.start()  # compile in the background now, not in front of the first render


def unregister():
    if _release_on_file_change in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.remove(_release_on_file_change)
    ui.unregister()
    bpy.utils.unregister_class(engine.LanternRenderEngine)
    bpy.utils.unregister_class(properties.LanternSceneSettings)
    release_all_sessions()
