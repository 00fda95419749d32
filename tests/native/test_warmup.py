"""Kernels prepared in the background (native/warmup.py), with an empty kernel cache: an update and render that
ask for their modules first (``prepare_render``: the kernel modules, then the scene's stages) compile nothing
themselves, and the first render takes about as long as a second one; every module of the preparation loads,
none twice."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

CHILD = textwrap.dedent("""
    import json, sys, tempfile, time
    sys.path.insert(0, sys.argv[1])
    import warp as wp
    wp.config.kernel_cache_dir = tempfile.mkdtemp(prefix="lantern-warmup-")
    wp.config.quiet = True
    import warp._src.context as context
    loads, phase = [], ["warmup"]
    original = context.Module.load

    def load(self, device, block_dim=None, *a, **k):  # record every load that had no executable yet
        fresh = self.execs.get((wp.get_device(device).context, block_dim or self.options["block_dim"])) is None
        result = original(self, device, block_dim, *a, **k)
        if fresh:
            loads.append((phase[0], self.name))
        return result

    context.Module.load = load
    import numpy as np
    from native.render.renderer import Renderer
    from native.scene import Closure, Light, LightType, Material, MeshArrays, RenderSettings, SceneArrays, Camera
    from native.scene.procedural import look_at, uv_sphere
    from native.warmup import Warmup
    p, t = uv_sphere(24, 32, 1.0)
    normals = (p[t] / np.linalg.norm(p[t], axis=2, keepdims=True)).astype(np.float32)
    scene = SceneArrays([MeshArrays("ball", p, t, np.zeros(len(t), np.int32), corner_normals=normals)],
                        np.zeros(1, np.int32), np.eye(4, dtype=np.float32)[None, :3],
                        [Material("principled", closures=[Closure(base_color=(0.8, 0.8, 0.8), roughness=0.5),
                                                          Closure(base_color=(0.2, 0.3, 0.8), weight=0.3)])],
                        [Light("point", LightType.POINT, (1000.0,) * 3, position=(4, -4, 6), radius=0.1)],
                        Camera(to_world=look_at((0, -6, 2), (0, 0, 0))), (0.05, 0.05, 0.05),
                        RenderSettings(width=32, height=24, samples=4))
    warmup = Warmup("cpu").start()
    assert warmup.prepare_render(timeout=600)
    times = []
    for _ in range(2):
        r = Renderer("cpu", "grid_sah")
        phase[0] = "update"
        r.update(scene)
        phase[0] = "warmup"
        assert warmup.prepare_render(r.features(), timeout=600)  # (two closures: not a feature set it had)
        phase[0] = "render"
        start = time.perf_counter()
        r.render()
        times.append(time.perf_counter() - start)
        r.release()
        phase[0] = "warmup"
    assert warmup.wait(600)
    print(json.dumps({"render_loads": [f"{p}: {n}" for p, n in loads if p != "warmup"], "times": times,
                      "loaded": [n for p, n in loads], "errors": warmup.status.errors,
                      "done": warmup.status.done, "total": warmup.status.total}))
""")


def test_a_render_that_asks_first_compiles_nothing_itself():
    out = subprocess.run([sys.executable, "-c", CHILD, str(ROOT)], capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["render_loads"] == [], f"the render compiled {result['render_loads']}"
    assert result["errors"] == [] and result["done"] == result["total"]
    twice = sorted({n for n in result["loaded"] if result["loaded"].count(n) > 1})
    assert not twice, f"loaded twice: {twice}"
    first, second = result["times"]
    assert first < 1.5 * second + 0.5, result["times"]
