"""One farm task: render frames a..b of an exported animation (one Lantern scene file a frame) with one renderer,
each frame's mesh changes found against the previous frame (so trees refit, restructure or rebuild by the update
policy as in a single process), every image written atomically (a temporary file, then a rename) and frames
already on disk skipped: a retried task resumes at its first unfinished frame, and a task killed mid-frame leaves
no half-written image."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from ..imageio import write_image
from ..scene import ChangeKind, SceneArrays, load_scene


def scene_path(scenes: Path, frame: int) -> Path:
    return Path(scenes) / f"frame_{frame:05d}.npz"


def image_path(images: Path, frame: int) -> Path:
    return Path(images) / f"frame_{frame:05d}.exr"


def mark_changes(previous: SceneArrays | None, scene: SceneArrays) -> None:
    """Each mesh's ChangeKind against the previous frame's mesh of the same key (scene files keep none)."""
    before = {m.key: m for m in previous.meshes} if previous is not None else {}
    for mesh in scene.meshes:
        old = before.get(mesh.key)
        if old is None:
            mesh.change = ChangeKind.ADDED
        elif old.triangles.shape != mesh.triangles.shape or not np.array_equal(old.triangles, mesh.triangles):
            mesh.change = ChangeKind.TOPOLOGY
        elif not np.array_equal(old.positions, mesh.positions):
            mesh.change = ChangeKind.POSITIONS
        elif not (np.array_equal(old.material_indices, mesh.material_indices)
                  and _same(old.corner_normals, mesh.corner_normals) and _same(old.corner_uvs, mesh.corner_uvs)):
            mesh.change = ChangeKind.SHADING
        else:
            mesh.change = ChangeKind.UNCHANGED


def _same(a, b) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))


def write_atomically(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.stem}.{os.getpid()}.partial{path.suffix}")
    try:
        write_image(str(temporary), image)
        os.replace(temporary, path)
    finally:
        if temporary.exists():
            temporary.unlink()


def render_chunk(scenes: str, images: str, first: int, last: int, device: str = "cpu",
                 builder: str = "hlbvh2", cpu_threads: int | None = None) -> list[dict]:
    """Render the frames of first..last not on disk yet; one log row a frame rendered. ``cpu_threads``: the
    CPU backend's launch threads (default every core; a machine's farm workers share its cores)."""
    from ..render.renderer import Renderer

    scenes, images = Path(scenes), Path(images)
    todo = [f for f in range(first, last + 1) if not image_path(images, f).exists()]
    rows = []
    if not todo:
        return rows
    renderer = Renderer(device, builder, cpu_threads)
    previous = None  # (a fresh renderer builds every mesh at its first frame)
    try:
        for frame in todo:
            start = time.perf_counter()
            scene = load_scene(scene_path(scenes, frame))
            mark_changes(previous, scene)
            stats = renderer.update(scene)
            report = renderer.render()
            write_atomically(image_path(images, frame), renderer.image())
            rows.append({"frame": frame, "seconds": time.perf_counter() - start, "modes": stats.modes(),
                         "samples": report.samples, "worker": os.getpid()})
            previous = scene
    finally:
        renderer.release()
    return rows
