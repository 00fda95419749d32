"""A .blend's animation exported frame by frame into Lantern scene files (headless ``bpy``), for the render farm's
workers, which render them without Blender (``native/farm``). Frames whose scene file exists are kept; each file
is written under a temporary name and renamed, so an interrupted export leaves no half-written scene."""

from __future__ import annotations

import os
from pathlib import Path

import bpy

from .core import scene as core_scene
from .export_scene import ExportCache, ExportMessages, export_depsgraph, render_settings


def frame_range(blend: Path, first: int | None, last: int | None) -> tuple[int, int]:
    """The frames to render: the scene's own range unless given; an error naming the range when outside it."""
    scene = bpy.context.scene
    first = scene.frame_start if first is None else first
    last = scene.frame_end if last is None else last
    if first > last or first < scene.frame_start or last > scene.frame_end:
        raise ValueError(f"{blend.name}: frames {first}-{last} are outside its scene's range "
                         f"{scene.frame_start}-{scene.frame_end}")
    return first, last


def blend_range(blend: Path, first: int | None, last: int | None) -> tuple[int, int]:
    """Open ``blend`` and check the frame range against its scene's (the farm's Blender-fed workers)."""
    if not blend.is_file():
        raise FileNotFoundError(f"no such .blend file: {blend}")
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    return frame_range(blend, first, last)


def export_frames(blend: Path, folder: Path, first: int | None = None, last: int | None = None,
                  scene_path=None) -> tuple[int, int, list[str]]:
    """Open ``blend`` and write the scene file of every frame first..last missing from ``folder``; returns the
    range and the export's warnings (each once)."""
    if not blend.is_file():
        raise FileNotFoundError(f"no such .blend file: {blend}")
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    first, last = frame_range(blend, first, last)
    scene = bpy.context.scene
    folder.mkdir(parents=True, exist_ok=True)
    cache, warnings = ExportCache(), []
    for frame in range(first, last + 1):
        path = Path(scene_path(folder, frame))
        if path.exists():
            continue
        scene.frame_set(frame)
        messages = ExportMessages()
        arrays = export_depsgraph(bpy.context.evaluated_depsgraph_get(), cache, render_settings(scene, scene.lantern),
                                  messages)
        warnings += [w for w in messages.warnings if w not in warnings]
        temporary = path.with_name(f".{path.stem}.partial.npz")
        core_scene.save_scene(arrays, temporary)
        os.replace(temporary, path)
    return first, last, warnings
