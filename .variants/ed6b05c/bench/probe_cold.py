"""Where a first render's time goes with shipped kernels (issue 23): bench_cold_start's native scene, each step
of the first and second render timed apart, in a fresh process with an empty kernel cache.

    python3 bench/probe_cold.py KERNELS_DIR [--device cuda]
"""
import sys
import tempfile
import time

import warp as wp

wp.config.quiet = True
wp.config.kernel_cache_dir = tempfile.mkdtemp(prefix="lantern-probe-")
t = time.perf_counter()
wp.init()
print(f"wp.init {time.perf_counter() - t:.3f} s", flush=True)
from bench.bench_cold_start import native_scene  # noqa: E402
from native.kernel_binaries import install_binaries  # noqa: E402
from native.render.renderer import Renderer  # noqa: E402
from native.warmup import Warmup  # noqa: E402

device = sys.argv[sys.argv.index("--device") + 1] if "--device" in sys.argv else "cuda"
d = wp.get_device(device)
scene = native_scene()
warmup = Warmup(device, install=lambda: install_binaries(sys.argv[1], "native", d.arch if d.is_cuda else None))
warmup.start()
for attempt in range(2):
    marks = [("start", time.perf_counter())]

    def mark(name):
        wp.synchronize_device(d)
        marks.append((name, time.perf_counter()))

    r = Renderer(device, "grid_sah")
    mark("Renderer()")
    warmup.hold()
    mark("hold (install)")
    r.update(scene)
    mark("update")
    warmup.prepare_render(r.features())
    mark("prepare")
    r.render()
    mark("render")
    warmup.release()
    r.release()
    print(f"render {attempt + 1}: " + ", ".join(f"{b[0]} {1e3 * (b[1] - a[1]):.0f} ms" for a, b in zip(marks, marks[1:])),
          flush=True)
