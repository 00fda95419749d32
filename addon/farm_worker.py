"""The farm's other way to feed workers (issue 24): each task opens the .blend in its worker's headless Blender
(``bpy``) and exports frame by frame as it renders, keeping one export cache and one renderer across its chunk,
as an F12 animation does. Images go where ``native/farm/chunk.py`` puts them, written the same atomic way."""

from __future__ import annotations

import os
import time
from pathlib import Path


def render_blend_chunk(blend: str, images: str, first: int, last: int, device: str = "cpu",
                       builder: str = "hlbvh2", cpu_threads: int | None = None) -> list[dict]:
    """Render the frames of first..last not on disk yet from ``blend``; one log row a frame rendered."""
    import bpy

    from .core import native
    from .export_scene import ExportCache, ExportMessages, export_depsgraph, render_settings

    chunk = __import__(f"{native.__name__}.farm.chunk", fromlist=["image_path"])
    renderer_module = __import__(f"{native.__name__}.render.renderer", fromlist=["Renderer"])
    images = Path(images)
    todo = [f for f in range(first, last + 1) if not chunk.image_path(images, f).exists()]
    rows = []
    if not todo:
        return rows
    if not hasattr(bpy.types.Scene, "lantern"):  # a fresh worker process: the add-on's settings, once
        os.environ["LANTERN_WARMUP"] = "0"  # (this task loads the kernels it launches, alone)
        from . import register

        register()
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    scene = bpy.context.scene
    renderer = renderer_module.Renderer(device, builder, cpu_threads)
    cache = ExportCache()
    try:
        for frame in todo:
            start = time.perf_counter()
            scene.frame_set(frame)
            arrays = export_depsgraph(bpy.context.evaluated_depsgraph_get(), cache,
                                      render_settings(scene, scene.lantern), ExportMessages())
            stats = renderer.update(arrays)
            report = renderer.render()
            chunk.write_atomically(chunk.image_path(images, frame), renderer.image())
            rows.append({"frame": frame, "seconds": time.perf_counter() - start, "modes": stats.modes(),
                         "samples": report.samples, "worker": os.getpid()})
    finally:
        renderer.release()
    return rows
