"""Kernels prepared in the background (native/warmup.py): with an empty kernel cache, once the preparation is
done a first render compiles nothing (Warp's cache gains no entry) and takes about as long as a second one; a
render holds the rest of the preparation, which then goes on."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

CHILD = textwrap.dedent("""
    import json, os, sys, tempfile, time
    sys.path.insert(0, sys.argv[1])
    import warp as wp
    cache = tempfile.mkdtemp(prefix="lantern-warmup-")
    wp.config.kernel_cache_dir = cache
    wp.config.quiet = True
    import numpy as np
    from native.render.renderer import Renderer
    from native.scene import Closure, Light, LightType, Material, MeshArrays, RenderSettings, SceneArrays, Camera
    from native.scene.procedural import look_at, uv_sphere
    from native.warmup import Warmup
    p, t = uv_sphere(24, 32, 1.0)
    scene = SceneArrays([MeshArrays("ball", p, t, np.zeros(len(t), np.int32))], np.zeros(1, np.int32),
                        np.eye(4, dtype=np.float32)[None, :3],
                        [Material("principled", closures=[Closure(base_color=(0.8, 0.8, 0.8), roughness=0.5)])],
                        [Light("point", LightType.POINT, (1000.0,) * 3, position=(4, -4, 6), radius=0.1)],
                        Camera(to_world=look_at((0, -6, 2), (0, 0, 0))), (0.05, 0.05, 0.05),
                        RenderSettings(width=32, height=24, samples=4))
    warmup = Warmup("cpu").start()
    assert warmup.wait_essential(600)
    warmup.hold()  # a render arrives: the rest waits
    held_at = warmup.status.done
    entries = lambda: sorted(os.listdir(cache))
    before = entries()
    times = []
    for _ in range(2):
        start = time.perf_counter()
        r = Renderer("cpu", "grid_sah"); r.update(scene); r.render(); r.release()
        times.append(time.perf_counter() - start)
    compiled = [e for e in entries() if e not in before]
    still_held = warmup.status.done - held_at
    warmup.release()
    assert warmup.wait(600)
    print(json.dumps({"compiled": compiled, "times": times, "moved_while_held": still_held,
                      "errors": warmup.status.errors, "done": warmup.status.done, "total": warmup.status.total}))
""")


def test_a_first_render_after_the_warmup_compiles_nothing():
    out = subprocess.run([sys.executable, "-c", CHILD, str(ROOT)], capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["compiled"] == [], f"the render compiled {result['compiled']}"
    assert result["moved_while_held"] <= 1  # (at most the module loading when the hold came)
    assert result["errors"] == [] and result["done"] == result["total"]
    first, second = result["times"]
    assert first < 1.5 * second + 0.5, result["times"]
