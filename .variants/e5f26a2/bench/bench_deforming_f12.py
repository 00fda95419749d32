"""An F12 animation of a deforming scene of over 1M triangles through the add-on, end to end per frame
(export, BVH update, render, result), with Lantern's BVH policy against a rebuild every frame (grid SAH, the
final-render builder, and HLBVH2, the fast one), at equal image error, beside Cycles on the same machine.

The scene: the Stanford dragon (871K triangles) and a 162K-triangle sheet, each bent by a Wave modifier every
frame (Blender rebuilds Cycles' BVH for such meshes every frame), a sun and a grey world, 320x240 at 1 sample
a pixel, as the issue's Cycles anchor. Error: each frame's relMSE against a 64-sample Lantern render of that
frame (rebuild mode: a tree as fresh as can be), first and last frames; equal seeds, so modes whose trees
are equivalent give equal errors.

    .venv/bin/python bench/bench_deforming_f12.py [--frames 8] [--out out/bench]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import bpy
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from blend_scenes.materials import aimed_camera, constant_world  # noqa: E402
from blend_scenes.showcase import shared_scenes  # noqa: E402
from native.imageio import read_image  # noqa: E402

WIDTH, HEIGHT, SAMPLES, REFERENCE_SAMPLES = 320, 240, 1, 64
MODES = (("policy, grid SAH", "AUTO", "GRID_SAH"), ("rebuild every frame, grid SAH", "REBUILD", "GRID_SAH"),
         ("policy, HLBVH2", "AUTO", "HLBVH2"),
         ("rebuild every frame, HLBVH2", "REBUILD", "HLBVH2"))


def build_scene(frames: int):
    """The dragon and the sheet, both waving; None when the dragon is not in ../shared/scenes."""
    from mathutils import Vector

    path = shared_scenes() / "dragon_vrip_binary.ply"
    if not path.exists():
        return None
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    bpy.ops.wm.ply_import(filepath=str(path))
    dragon = bpy.context.selected_objects[0]
    dragon.rotation_euler = (np.pi / 2, 0.0, 0.0)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=286, y_subdivisions=286, size=0.5, location=(0.0, 0.0, -0.002))
    sheet = bpy.context.active_object
    for obj, height, width in ((dragon, 0.006, 0.03), (sheet, 0.01, 0.06)):
        # Blender's defaults are sized for a 2 m plane: scaled to these 0.2-0.5 m meshes, started at the mesh's
        # centre 20 frames before the first, cyclic (ring after ring), a ring travelling its width in 4 frames.
        corners = np.array([tuple(c) for c in obj.bound_box])
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        wave = obj.modifiers.new("Wave", "WAVE")
        # (the pulse is exp(-(d x narrowness)^2) less its value at d = width: narrowness scales as 1 / width)
        wave.height, wave.width, wave.narrowness, wave.speed = height, width, 2.25 / width, width / 4.0
        wave.start_position_x, wave.start_position_y = float(lo[0] + hi[0]) / 2, float(lo[1] + hi[1]) / 2
        wave.time_offset, wave.use_normal, wave.use_cyclic = -20.0, False, True
    aimed_camera(scene, Vector((0.05, -0.32, 0.2)), Vector((0.0, 0.0, 0.07)))
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.rotation_euler, sun.data.energy = (0.7, 0.2, 0.6), 3.0
    scene.collection.objects.link(sun)
    constant_world(scene, (0.25, 0.25, 0.28))
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = WIDTH, HEIGHT, 100
    scene.frame_start, scene.frame_end = 1, frames
    scene.view_settings.view_transform = "Standard"
    return scene


def render(scene, path: Path) -> tuple[float, np.ndarray]:
    start = time.perf_counter()
    bpy.ops.render.render()
    seconds = time.perf_counter() - start
    bpy.data.images["Render Result"].save_render(filepath=str(path), scene=scene)
    return seconds, read_image(path)[..., :3].astype(np.float64)


def rel_mse(image: np.ndarray, ref: np.ndarray) -> float:
    return float(np.mean((image - ref) ** 2 / (ref ** 2 + 1e-2)))


def lantern(scene, update: str, builder: str, samples: int) -> None:
    scene.render.engine = "LANTERN"
    scene.lantern.samples, scene.lantern.bvh_update, scene.lantern.bvh_builder = samples, update, builder
    scene.lantern.device = "CPU"


def cycles(scene) -> None:
    scene.render.engine = "CYCLES"
    scene.cycles.device, scene.cycles.samples, scene.cycles.use_denoising = "CPU", SAMPLES, False
    scene.cycles.use_adaptive_sampling = False
    scene.render.threads_mode = "AUTO"


def run(frames: int, folder: Path) -> dict | None:
    import addon
    from addon.session import release_all_sessions

    scene = build_scene(frames)
    if scene is None:
        print("dragon_vrip_binary.ply is not in ../shared/scenes: skipped")
        return None
    addon.register()
    triangles = sum(len(o.evaluated_get(bpy.context.evaluated_depsgraph_get()).data.loop_triangles)
                    for o in scene.objects if o.type == "MESH")
    try:
        checked = (1, frames)
        references = {}
        lantern(scene, "REBUILD", "GRID_SAH", REFERENCE_SAMPLES)
        for frame in checked:
            scene.frame_set(frame)
            references[frame] = render(scene, folder / f"reference_{frame}.exr")[1]
        rows = []
        for label, update, builder in MODES + (("Cycles", None, None),):
            if update is None:
                cycles(scene)
            else:
                lantern(scene, update, builder, SAMPLES)
            release_all_sessions()  # each mode starts from nothing, as a fresh F12 animation
            seconds, errors = [], []
            for frame in range(1, frames + 1):
                scene.frame_set(frame)
                took, image = render(scene, folder / f"{label[:6]}_{frame}.exr")
                seconds.append(took)
                if frame in checked:
                    errors.append(rel_mse(image, references[frame]))
            rows.append({"mode": label, "first_frame_s": seconds[0], "later_frame_s": float(np.mean(seconds[1:])),
                         "total_s": float(np.sum(seconds)), "rel_mse": float(np.mean(errors))})
            print(f"  {label}: {rows[-1]}", flush=True)
    finally:
        addon.unregister()
    return {"triangles": int(triangles), "frames": frames, "rows": rows}


def table(result: dict) -> str:
    lines = [f"{result['triangles']:,} triangles, {result['frames']} frames, {WIDTH}x{HEIGHT}, {SAMPLES} sample",
             "mode | first frame s | later frames s (mean) | total s | relMSE vs 64-sample Lantern (frames 1, last)"]
    for r in result["rows"]:
        lines.append(f"{r['mode']} | {r['first_frame_s']:.2f} | {r['later_frame_s']:.2f} | {r['total_s']:.1f} | "
                     f"{r['rel_mse']:.4f}")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bench_deforming_f12")
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--out", default=str(ROOT / "out" / "bench"))
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as folder:
        result = run(args.frames, Path(folder))
    if result is None:
        return 0
    result["commit"] = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                      text=True).stdout.strip()
    result["date"] = time.strftime("%Y-%m-%d")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "deforming_f12.json").write_text(json.dumps(result, indent=1))
    print("\n" + table(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
