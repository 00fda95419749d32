"""Path-tracing speed of the renderer itself (what an F12 render or the rendered viewport pays per sample), per
mesh builder, same scene, same seed, same run; each image's relMSE against the first builder's beside its
time (the same paths up to the order of equal hits: a change of tree that changes the image shows here).

    python3 build.py bench --sections render [--gpu]

A scene is one bench mesh (``bench_bvh.SCENES``) in a sun's light and a grey world, two bounces, viewed as
``bench_bvh``'s interactive timing views it. Each builder renders a warm-up pass, then ``passes`` passes of
``samples`` samples; the median pass gives Msamples/s (pixel samples, each a path of up to ``bounces``
bounces with a shadow ray per bounce).
"""

from __future__ import annotations

import statistics
import time

import numpy as np


def render_rows(device, scenes, builders, size=(1280, 720), samples=4, passes=5, bounces=2) -> list[dict]:
    import warp as wp

    from bench.bench_bvh import SCENES
    from native.render.renderer import Renderer
    from native.scene import Camera, Light, LightType, RenderSettings
    from native.scene.procedural import look_at, single_mesh_scene

    width, height = size
    rows = []
    for scene_name in scenes:
        positions, triangles = SCENES[scene_name]()
        scene = single_mesh_scene(positions, triangles)
        lo, hi = positions.min(0), positions.max(0)
        center, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
        scene.lights = [Light("sun", LightType.SUN, (3.0, 3.0, 3.0), direction=(0.3, 0.2, -1.0))]
        scene.world_color = (0.2, 0.2, 0.2)
        scene.settings = RenderSettings(width, height, samples, max_bounces=bounces)
        scene.camera = Camera(to_world=look_at(center + radius * np.array([0, -2.5, 0.8]), center))
        reference = None
        for builder in builders:
            r = Renderer(device, builder)
            r.update(scene)
            r.set_camera(scene.camera)
            r.render(samples=samples)  # compiles and loads the kernel
            seconds = []
            for _ in range(passes):
                r.set_camera(scene.camera)
                t0 = time.perf_counter()
                r.render(samples=samples)
                wp.synchronize_device(r.device)
                seconds.append(time.perf_counter() - t0)
            image = r.image()[..., :3].astype(np.float64)
            reference = image if reference is None else reference
            median = statistics.median(seconds)
            rows.append({"scene": scene_name, "triangles": int(len(triangles)), "builder": builder,
                         "size": f"{width}x{height}", "samples": samples, "pass_ms": 1e3 * median,
                         "msamples_per_s": width * height * samples / median / 1e6,
                         "rel_mse_vs_first": float(np.mean((image - reference) ** 2 / (reference ** 2 + 1e-2))),
                         "mean_radiance": float(image.mean()), "device": str(r.device)})
            r.release()
    return rows


def print_render(rows: list[dict]) -> None:
    print("\nscene | size | builder | ms a pass | Msamples/s | relMSE against the first row")
    for row in rows:
        print(f"{row['scene']} | {row['size']}, {row['samples']} spp | {row['builder']} | {row['pass_ms']:.2f} | "
              f"{row['msamples_per_s']:.2f} | {row['rel_mse_vs_first']:.2e}")
