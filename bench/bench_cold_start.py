"""The first F12 after a fresh install (issue 23): headless Blender, an empty Warp kernel cache, the add-on
registered (which starts preparing kernels), then F12 of Suzanne (subdivided twice, 15.7K triangles) under a
point light at 320x240, 16 samples: at once, and after the preparation has finished, each in a fresh process,
against the second F12 of the same process (warm).

    .venv/bin/python -m bench.bench_cold_start
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = textwrap.dedent("""
    import json, sys, time
    sys.path.insert(0, sys.argv[1])
    wait_first = sys.argv[2] == "after"
    import bpy
    import addon
    t_register = time.perf_counter()
    addon.register()
    bpy.ops.wm.read_factory_settings(use_empty=False)
    scene = bpy.context.scene
    for o in list(scene.objects):
        if o.type == "MESH":
            bpy.data.objects.remove(o)
    bpy.ops.mesh.primitive_monkey_add()
    bpy.context.active_object.modifiers.new("Subdivision", "SUBSURF").levels = 2
    scene.render.engine = "LANTERN"
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 320, 240, 100
    scene.lantern.samples = 16
    scene.lantern.device = "CPU"
    from addon import kernels
    if wait_first:
        kernels._warmup.wait()
    prepared = time.perf_counter() - t_register
    times = []
    for _ in range(2):
        start = time.perf_counter()
        bpy.ops.render.render()
        times.append(time.perf_counter() - start)
    print(json.dumps({"first_f12_s": times[0], "second_f12_s": times[1], "since_register_s": prepared,
                      "warmup_s": kernels._warmup.status.seconds if kernels._warmup.finished else None}))
""")


def run(mode: str) -> dict:
    env = dict(os.environ, WARP_CACHE_PATH=tempfile.mkdtemp(prefix="lantern-cold-"))
    out = subprocess.run([sys.executable, "-c", CHILD, str(ROOT), mode], capture_output=True, text=True, env=env,
                         timeout=1800)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-3000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    rows = {}
    for mode in ("at_once", "after"):
        rows[mode] = run(mode)
        r = rows[mode]
        print(f"{mode}: first F12 {r['first_f12_s']:.2f} s, second {r['second_f12_s']:.2f} s "
              f"({r['first_f12_s'] / r['second_f12_s']:.2f}x), warmup {r['warmup_s']}", flush=True)
    (ROOT / "out" / "bench").mkdir(parents=True, exist_ok=True)
    (ROOT / "out" / "bench" / "cold_start.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
