"""The viewport's worker after a camera move (issue 23's GPU goals): a terrain of ``--triangles`` under a sun,
rendered through render/interactive.py at ``--width`` x ``--height`` with unlimited samples. After the scene is
built and its kernels loaded, ``--moves`` camera moves are submitted one at a time; per move: milliseconds from
the submission to its first image (the coarsest pass), to its first full-resolution pass, and full-resolution
refinements a second over the following ``--seconds``. Also: the submission's own cost (what the UI thread pays).

    .venv/bin/python -m bench.bench_interactive [--triangles 10000000] [--width 1920] [--height 1080] [--device cuda]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np


def wait_for(live, generation: int, pixel_size: int | None, timeout: float = 120.0) -> float:
    """Seconds until a frame of ``generation`` (at ``pixel_size`` or finer, or any) is published."""
    start = time.perf_counter()
    while time.perf_counter() - start < timeout:
        frame = live.latest()
        if frame is not None and frame.generation == generation and (pixel_size is None
                                                                     or frame.pixel_size <= pixel_size):
            return time.perf_counter() - start
        time.sleep(0.0005)
    raise TimeoutError(f"no frame of submission {generation}")


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--triangles", type=int, default=10_000_000)
    parser.add_argument("--width", type=int, default=1920)
    parser.add_argument("--height", type=int, default=1080)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--moves", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)

    from native.device import init_warp

    init_warp()
    import warp as wp

    from bench.bench_paged_render import terrain_scene
    from native.render.interactive import InteractiveRender
    from native.render.renderer import Renderer
    from native.scene.procedural import look_at

    scene = terrain_scene(args.triangles, args.width, args.height)
    scene.settings = dataclasses.replace(scene.settings, samples=1 << 20)
    renderer = Renderer(args.device)
    t0 = time.perf_counter()
    renderer.update(scene)
    renderer.render(samples=1)  # the kernels loaded (compiled or from the cache) before timing
    wp.synchronize_device(renderer.device)
    build_s = time.perf_counter() - t0
    live = InteractiveRender(renderer)
    size = (args.width, args.height)
    live.submit(camera=scene.camera, size=size, samples=1 << 20)
    wait_for(live, 1, 1)
    rows, submit_ms = [], []
    for move in range(args.moves):
        eye = (12.0 * np.sin(0.3 * move), -60.0 + 3.0 * move, 35.0)
        camera = dataclasses.replace(scene.camera, to_world=look_at(eye, (0.0, 0.0, 0.0)))
        t = time.perf_counter()
        live.submit(camera=camera)
        submit_ms.append(1e3 * (time.perf_counter() - t))
        generation = move + 2
        first = wait_for(live, generation, None)
        full = wait_for(live, generation, 1)
        samples_at_full, frames_at_full = live.latest().samples, live.frames
        time.sleep(args.seconds)
        frame = live.latest()
        rows.append({"first_image_ms": 1e3 * first, "first_full_ms": 1e3 * full,
                     "refinements_per_s": (live.frames - frames_at_full) / args.seconds,
                     "samples_per_s": (frame.samples - samples_at_full) / args.seconds, "samples": frame.samples})
    live.close()
    result = {"device": str(renderer.device), "triangles": int(scene.meshes[0].triangle_count),
              "size": list(size), "build_and_first_pass_s": build_s, "submit_ms_worst": max(submit_ms),
              "moves": rows,
              "median_first_image_ms": float(np.median([r["first_image_ms"] for r in rows])),
              "median_first_full_ms": float(np.median([r["first_full_ms"] for r in rows])),
              "median_refinements_per_s": float(np.median([r["refinements_per_s"] for r in rows])),
              "median_samples_per_s": float(np.median([r["samples_per_s"] for r in rows]))}
    renderer.release()
    print(json.dumps(result, indent=1))
    if args.out:
        args.out.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
