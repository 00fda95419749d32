"""The demo: build the animated showcase (``showcase.py``: textured glTF assets, a skinned fox, a gold dragon,
an HDRI and an area light) in headless bpy, register the add-on, render every frame with Lantern (GPU when
Warp sees one, else CPU), write PNG + EXR per frame under ``out/``."""

from __future__ import annotations

import argparse
from pathlib import Path


def run_demo(out_dir: Path, argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="build.py demo")
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--width", type=int, default=480)
    parser.add_argument("--height", type=int, default=270)
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--device", default="AUTO", choices=("AUTO", "GPU", "CPU"))
    args = parser.parse_args(argv)

    import bpy

    import addon
    from blend_scenes.showcase import build_showcase

    scene, notes = build_showcase(args.frames, args.width, args.height, args.samples, cache_dir=out_dir / "caches")
    for note in notes:
        print(f"Demo: {note}")
    addon.register()
    try:
        scene.render.engine = "LANTERN"
        scene.lantern.samples = args.samples
        scene.lantern.device = args.device
        out_dir.mkdir(parents=True, exist_ok=True)
        bpy.ops.wm.save_as_mainfile(filepath=str(out_dir / "demo.blend"))
        settings = scene.render.image_settings
        for frame in range(scene.frame_start, scene.frame_end + 1):
            scene.frame_set(frame)
            bpy.ops.render.render()
            result = bpy.data.images["Render Result"]
            for fmt, ext, depth in (("OPEN_EXR", "exr", "32"), ("PNG", "png", "8")):
                settings.file_format, settings.color_depth = fmt, depth
                path = out_dir / ext / f"frame_{frame:04d}.{ext}"
                path.parent.mkdir(parents=True, exist_ok=True)
                result.save_render(filepath=str(path), scene=scene)
    finally:
        addon.unregister()
    print(f"Demo done: frames in {out_dir}/png and {out_dir}/exr")
    return 0
