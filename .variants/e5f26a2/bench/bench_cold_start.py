"""The first F12 after a fresh install (issue 23): headless Blender, an empty Warp kernel cache, the add-on
registered (which starts preparing kernels), then F12 of Suzanne (subdivided twice, 15.7K triangles) under a
point light at 320x240, 16 samples: at once, and after the preparation has finished, and at once with the
kernels shipped compiled (``shipped``: what the extension zip carries, native/kernel_binaries.py; and
``shipped_after``, the preparation over them finished first), each in a fresh process, against the second F12 of
the same process (warm).

    .venv/bin/python -m bench.bench_cold_start [--native --device cuda]

``--native`` (the GPU machine, which has no Blender): the same in the core alone, a 15.7K-triangle sphere under a
point light in the default Principled material, ``native.warmup.Warmup`` in place of the add-on's registration.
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
    import json, os, sys, time
    sys.path.insert(0, sys.argv[1])
    wait_first = sys.argv[2] in ("after", "shipped_after")
    if sys.argv[2] == "none":
        os.environ["LANTERN_WARMUP"] = "0"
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
    warmup = kernels._warmup
    prepared = time.perf_counter() - t_register
    times = []
    for _ in range(2):
        start = time.perf_counter()
        bpy.ops.render.render()
        times.append(time.perf_counter() - start)
    print(json.dumps({"first_f12_s": times[0], "second_f12_s": times[1], "since_register_s": prepared,
                      "warmup_s": warmup.status.seconds if warmup is not None and warmup.finished else None}))
""")


NATIVE_CHILD = textwrap.dedent("""
    import json, sys, time
    sys.path.insert(0, sys.argv[1])
    mode, device = sys.argv[2], sys.argv[3]
    import warp as wp
    wp.config.quiet = True
    from bench.bench_cold_start import native_scene
    from native.render.renderer import Renderer
    from native.warmup import Warmup
    scene = native_scene()
    t_start = time.perf_counter()
    install = None
    if mode.startswith("shipped"):
        from native.kernel_binaries import install_binaries
        d = wp.get_device(device)
        install = lambda: install_binaries(sys.argv[4], "native", d.arch if d.is_cuda else None)
    warmup = Warmup(device, install=install).start() if mode != "none" else None
    if mode in ("after", "shipped_after"):
        warmup.wait()
    times = []
    for _ in range(2):
        start = time.perf_counter()
        r = Renderer(device, "grid_sah")
        if warmup is not None:
            warmup.hold()  # (as the add-on does from the start of a render)
        r.update(scene)
        if warmup is not None:
            warmup.prepare_render(r.features())
        r.render()
        wp.synchronize_device(r.device)
        if warmup is not None:
            warmup.release()
        r.release()
        times.append(time.perf_counter() - start)
    print(json.dumps({"first_f12_s": times[0], "second_f12_s": times[1],
                      "warmup_s": warmup.status.seconds if warmup is not None and warmup.finished else None}))
""")


def native_scene():
    """The native runs' scene: a 15.7K-triangle sphere under a point light in the default Principled material,
    320x240, 16 samples."""
    import numpy as np

    from native.scene import Camera, Closure, Light, LightType, Material, MeshArrays, RenderSettings, SceneArrays
    from native.scene.procedural import look_at, uv_sphere

    p, t = uv_sphere(90, 88, 1.0)
    return SceneArrays([MeshArrays("sphere", p, t, np.zeros(len(t), np.int32))], np.zeros(1, np.int32),
                       np.eye(4, dtype=np.float32)[None, :3],
                       [Material("principled", closures=[Closure(base_color=(0.8, 0.8, 0.8), roughness=0.5)])],
                       [Light("point", LightType.POINT, (1000.0,) * 3, position=(4, -4, 6), radius=0.1)],
                       Camera(to_world=look_at((0, -6, 2), (0, 0, 0))), (0.05, 0.05, 0.05),
                       RenderSettings(width=320, height=240, samples=16))


def run(mode: str, native: bool = False, device: str = "cpu", kernels: Path | None = None) -> dict:
    env = dict(os.environ, WARP_CACHE_PATH=tempfile.mkdtemp(prefix="lantern-cold-"))
    if mode.startswith("shipped"):
        env["LANTERN_KERNELS_DIR"] = str(kernels)
    args = [NATIVE_CHILD, str(ROOT), mode, device, str(kernels)] if native else [CHILD, str(ROOT), mode]
    out = subprocess.run([sys.executable, "-c", *args], capture_output=True, text=True, env=env, timeout=1800)
    if out.returncode != 0:
        raise RuntimeError(f"{mode} exited {out.returncode}: {out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("--native", action="store_true")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default=str(ROOT / "out" / "bench"))
    ap.add_argument("--kernels", type=Path, help="compiled kernels to ship (default: compile this machine's "
                                                 "target into build_cache, as the packaging does)")
    ap.add_argument("--modes", default="none,at_once,after,shipped")
    args = ap.parse_args()
    kernels = args.kernels
    if kernels is None and "shipped" in args.modes:
        from packaging_tools.extension import compile_kernels

        kernels = Path(tempfile.mkdtemp(prefix="lantern-shipped-"))
        compile_kernels(ROOT, kernels, [90] if args.device.startswith("cuda") else [], ptx=False)
    rows = {}
    for mode in args.modes.split(","):
        rows[mode] = run(mode, args.native, args.device, kernels)
        r = rows[mode]
        print(f"{mode}: first F12 {r['first_f12_s']:.2f} s, second {r['second_f12_s']:.2f} s "
              f"({r['first_f12_s'] / r['second_f12_s']:.2f}x), warmup {r['warmup_s']}", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"cold_start{'_native' if args.native else ''}_{args.device}.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
