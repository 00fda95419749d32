"""One full-resolution pass of bench_interactive's scene, timed in parts (render, image read-back)."""
import sys, time
import warp as wp
from native.device import init_warp
init_warp()
from bench.bench_paged_render import terrain_scene
from native.render.renderer import Renderer
tri, w, h = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
scene = terrain_scene(tri, w, h)
r = Renderer("auto")
r.update(scene)
r.render(samples=1)
for i in range(3):
    r.set_camera(scene.camera); wp.synchronize_device(r.device)
    t = time.perf_counter(); r.render(samples=1); wp.synchronize_device(r.device); a = time.perf_counter() - t
    t = time.perf_counter(); r.image(); b = time.perf_counter() - t
    t = time.perf_counter(); r.render(samples=4); wp.synchronize_device(r.device); c = time.perf_counter() - t
    print(f"1 spp {a*1e3:.1f} ms, image {b*1e3:.1f} ms, 4 spp {c*1e3:.1f} ms", flush=True)
