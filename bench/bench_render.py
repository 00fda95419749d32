"""Path-tracing speed of the renderer itself (what an F12 render or the rendered viewport pays per sample), by
tree width and by the path-tracing kernel's register cap, same scene, same seed, same run; each image's
relMSE against the first variant's beside its time (the same paths up to the order of equal hits: a
variant that changes the image shows here).

    python3 -m bench.bench_render --device cuda --scenes dragon --collapses sah,wide8 --caps 0,96,128

A scene is one bench mesh (``bench_bvh.SCENES``) in a sun's light and a grey world, 1280x720, two bounces,
viewed as ``bench_bvh``'s interactive timing views it. Each variant renders a warm-up pass, then ``--passes``
passes of ``--samples`` samples; the median pass gives Msamples/s (pixel samples, each a path of up to
``max_bounces`` bounces with a shadow ray per bounce). Prints a table last; writes bench_render.json under --out.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--scenes", default="dragon")
    parser.add_argument("--builder", default="grid_sah")
    parser.add_argument("--collapses", default="sah,wide8", help="the geometry pool's collapses (tree widths)")
    parser.add_argument("--caps", default="0,96,128", help="PATH_TRACE_MAX_REGISTERS values (0: no cap)")
    parser.add_argument("--size", default="1280x720")
    parser.add_argument("--samples", type=int, default=4, help="samples per pixel of each timed pass")
    parser.add_argument("--passes", type=int, default=5)
    parser.add_argument("--bounces", type=int, default=2)
    parser.add_argument("--out", default=os.environ.get("OUT", "out/bench"))
    args = parser.parse_args(argv)
    import warp as wp

    wp.config.quiet = True
    from bench.bench_bvh import SCENES
    import native.integrator.pathtracer as pathtracer
    from native.render.renderer import Renderer
    from native.scene import Camera, Light, LightType, RenderSettings
    from native.scene.procedural import look_at, single_mesh_scene

    width, height = (int(v) for v in args.size.split("x"))
    rows = []
    for scene_name in args.scenes.split(","):
        positions, triangles = SCENES[scene_name]()
        scene = single_mesh_scene(positions, triangles)
        lo, hi = positions.min(0), positions.max(0)
        center, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
        scene.lights = [Light("sun", LightType.SUN, (3.0, 3.0, 3.0), direction=(0.3, 0.2, -1.0))]
        scene.world_color = (0.2, 0.2, 0.2)
        scene.settings = RenderSettings(width, height, args.samples, max_bounces=args.bounces)
        scene.camera = Camera(to_world=look_at(center + radius * np.array([0, -2.5, 0.8]), center))
        reference = None
        for collapse in args.collapses.split(","):
            r = Renderer(args.device, args.builder, collapse)
            r.update(scene)
            for cap in (int(c) for c in args.caps.split(",")):
                pathtracer.PATH_TRACE_MAX_REGISTERS = cap
                r.set_camera(scene.camera)
                r.render(samples=args.samples)  # compiles and loads this kernel
                seconds = []
                for _ in range(args.passes):
                    r.set_camera(scene.camera)
                    t0 = time.perf_counter()
                    r.render(samples=args.samples)
                    wp.synchronize_device(r.device)
                    seconds.append(time.perf_counter() - t0)
                image = r.image()[..., :3].astype(np.float64)
                if reference is None:
                    reference = image
                rel_mse = float(np.mean((image - reference) ** 2 / (reference ** 2 + 1e-2)))
                median = statistics.median(seconds)
                row = {"scene": scene_name, "triangles": int(len(triangles)), "builder": args.builder,
                       "collapse": collapse, "width": r.pool.width, "max_registers": cap,
                       "pass_ms": 1e3 * median, "msamples_per_s": width * height * args.samples / median / 1e6,
                       "rel_mse_vs_first": rel_mse, "mean_radiance": float(image.mean()), "device": str(r.device)}
                rows.append(row)
                print(json.dumps(row), flush=True)
            r.release()
        pathtracer.PATH_TRACE_MAX_REGISTERS = 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_render.json").write_text(json.dumps(rows, indent=1))
    print(f"scene | tree | register cap | ms a pass of {args.samples} spp | Msamples/s | relMSE against the first row")
    for row in rows:
        print(f"{row['scene']} | {row['width']}-wide ({row['collapse']}) | {row['max_registers'] or 'none'} | "
              f"{row['pass_ms']:.2f} | {row['msamples_per_s']:.1f} | {row['rel_mse_vs_first']:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
