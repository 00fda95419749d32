"""UI-thread time of the rendered viewport on a 1M-triangle scene (issue 23's goal: at most 16 ms a
``view_update`` and ``view_draw``), measured through the engine's own timing (``ViewportSession.timer``), with
the viewport driven as Blender drives it (tests/addon/viewport_harness.py: headless Blender has no window).

Scene: ``--objects`` grids of about 1M / objects triangles each, a sun. Per step: the worst and the total
UI-thread milliseconds, the view_update calls, and the worker's time to the step's first image. Steps: the
first export (sliced over calls), moving one object, editing a material, orbiting the camera (draws), resizing
the view, and editing the geometry of one 1M-triangle mesh (the case slicing cannot bound: one mesh is read in
one call).

    .venv/bin/python -m bench.bench_viewport [--triangles 1000000] [--objects 64]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def build_scene(triangles: int, objects: int):
    import bpy

    from tests.addon.conftest import add_camera, use_lantern

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = use_lantern(bpy.context.scene, 640, 360, 16)
    scene.lantern.preview_samples = 0  # unlimited, as a viewport refines
    add_camera(scene, location=(0.0, -14.0, 8.0))
    cuts = max(2, int(round((triangles / objects / 2) ** 0.5)) + 1)
    side = int(objects ** 0.5 + 0.999)
    for i in range(objects):
        bpy.ops.mesh.primitive_grid_add(x_subdivisions=cuts, y_subdivisions=cuts, size=1.0,
                                        location=(1.2 * (i % side - side / 2), 1.2 * (i // side - side / 2), 0.0))
    material = bpy.data.materials.new("paint")
    material.use_nodes = True
    for obj in bpy.data.objects:
        if obj.type == "MESH":
            obj.data.materials.append(material)
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    scene.collection.objects.link(sun)
    return scene


def first_image_ms(view, generation_before: int, timeout: float = 300.0) -> float:
    start = time.perf_counter()
    while time.perf_counter() - start < timeout:
        frame = view.session.live.latest()
        if frame is not None and frame.generation > generation_before:
            return 1e3 * (time.perf_counter() - start)
        time.sleep(0.001)
    raise TimeoutError


def step(view, name: str, action) -> dict:
    live = view.session.live
    before = live.latest().generation if live.latest() is not None else 0
    timer = view.session.timer
    counts = {k: len(v) for k, v in timer.seconds.items()}
    start = time.perf_counter()
    calls = action()
    after_ui = time.perf_counter()
    image_ms = first_image_ms(view, before)
    row = {"step": name, "calls": calls, "image_after_ui_ms": image_ms,
           "wall_ms": 1e3 * (after_ui - start)}
    for kind, seconds in timer.seconds.items():
        new = seconds[counts.get(kind, 0):]
        if new:
            row[f"{kind}_worst_ms"] = 1e3 * max(new)
            row[f"{kind}_total_ms"] = 1e3 * sum(new)
    print(json.dumps(row), flush=True)
    return row


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--triangles", type=int, default=1_000_000)
    parser.add_argument("--objects", type=int, default=64)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    import bpy

    import addon
    from tests.addon.viewport_harness import Viewport

    addon.register()
    scene = build_scene(args.triangles, args.objects)
    rows = []
    view = Viewport(scene, scene.camera, 640, 360)
    rows.append(step(view, "first export", view.update))

    def move():
        return view.edit(lambda: setattr(bpy.data.objects["Grid.005"], "location", (0.3, 0.2, 0.5)))

    def material():
        return view.edit(lambda: setattr(bpy.data.materials["paint"], "diffuse_color", (0.2, 0.7, 0.3, 1.0)))

    def orbit():
        cam = bpy.data.objects["Camera"]
        for i in range(20):
            cam.location.x += 0.05
            view.draw()
        return 20

    def resize():
        for i in range(20):
            view.width = 640 + 8 * i
            view.draw()
        return 20

    rows.append(step(view, "move one object", move))
    rows.append(step(view, "edit a material", material))
    rows.append(step(view, "orbit the camera (20 draws)", orbit))
    rows.append(step(view, "resize the view (20 draws)", resize))
    view.stop()
    addon.session.release_all_sessions()

    # One mesh of all the triangles: its geometry edit is one read, however it is sliced.
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = build_scene(args.triangles, 1)
    view = Viewport(scene, scene.camera, 640, 360)
    step(view, "first export, one mesh", view.update)

    def deform():
        grid = bpy.data.objects["Grid"]
        return view.edit(lambda: (grid.data.vertices[0].co.__setattr__("z", 0.1), grid.data.update()))

    rows.append(step(view, "edit the 1M-triangle mesh", deform))
    view.stop()
    addon.session.release_all_sessions()
    result = {"triangles": args.triangles, "objects": args.objects, "rows": rows}
    if args.out:
        args.out.write_text(json.dumps(result, indent=1))
    addon.unregister()
    return result


if __name__ == "__main__":
    main()
