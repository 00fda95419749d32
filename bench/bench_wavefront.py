"""The wavefront integrator against the megakernel it replaces: the same image (bit for bit, same seeds) and
seconds per sample, on the Cornell box (diffuse only) and the material box (every feature but textures).

    .venv/bin/python -m bench.bench_wavefront [--device cpu] [--size 256] [--samples 8]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import warp as wp

from native.integrator.pathtracer import path_trace_kernel
from native.integrator.wavefront import Wave, WaveBuffers, run_wave, shadow_slots
from native.render.renderer import Renderer
from native.scene.procedural import cornell_box, material_box


def render_once(r: Renderer, integrator: str, buffers: WaveBuffers) -> tuple[np.ndarray, float]:
    s = r.scene.settings
    r.film.reset()
    features, path, pixels = r.features(), r._path_settings(), s.width * s.height
    wp.synchronize_device(r.device)
    t0 = time.perf_counter()
    if integrator == "megakernel":
        wp.launch(path_trace_kernel(features), dim=pixels, device=r.device,
                  inputs=[r.pool.geometry, r._shading, r._lights, r._camera, r._filter_table, s.width, s.height, 0, 0,
                          s.samples, path, s.seed, r.film.sums, r.film.transparency])
    else:
        w = Wave()
        w.width, w.height, w.pixel_start, w.sample_start, w.samples, w.seed = s.width, s.height, 0, 0, s.samples, s.seed
        w.slots, w.cone_spread = shadow_slots(r._lights, features), r._camera.pixel_spread
        run_wave(features, buffers, r.pool.geometry, r._shading, r._lights, r._camera, r._filter_table, path, w,
                 pixels, r.film.sums, r.film.transparency)
    wp.synchronize_device(r.device)
    return r.film.sums.numpy().copy(), time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="auto")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rows = []
    for name, make in (("cornell", cornell_box), ("material_box", material_box)):
        r = Renderer(args.device)
        r.update(make(args.size, args.size, args.samples))
        buffers = WaveBuffers(r.device)
        images = {k: render_once(r, k, buffers)[0] for k in ("megakernel", "wavefront")}  # compile, load
        best = {"megakernel": [], "wavefront": []}
        for _ in range(args.repeats):
            for k in best:
                best[k].append(render_once(r, k, buffers)[1])
        mega, wave = min(best["megakernel"]), min(best["wavefront"])
        row = {"scene": name, "device": str(r.device), "pixels": args.size ** 2, "samples": args.samples,
               "identical": bool(np.array_equal(images["megakernel"], images["wavefront"])),
               "max_abs_diff": float(np.abs(images["megakernel"] - images["wavefront"]).max()),
               "megakernel_s": mega, "wavefront_s": wave, "ratio": wave / mega,
               "wave_buffer_mb": buffers.nbytes / 2 ** 20}
        print(json.dumps(row), flush=True)
        rows.append(row)
        r.release()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
