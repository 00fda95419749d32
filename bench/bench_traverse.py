"""Build time and trace speed of several versions of the core's traversal on the same rays, same card, same run: each
version is a folder holding a ``native/`` package (an older commit's, unpacked with ``git archive``), run in
its own process so its kernels are its own. Next to them, Warp's ``wp.mesh_query_ray`` over Warp's SAH tree.

    python3 -m bench.bench_traverse --versions .variants/base,.variants/nested,. --scenes dragon --builders lbvh

A builder may name the working tree's wide collapse after an @ (``grid_sah@greedy``, ``grid_sah@wide8`` for the
eight-wide trees; older versions take none). Prints a table last; writes bench_traverse.json under --out.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def capped_cast_kernel(max_registers: int, block_dim: int, stack_size: int, width: dict):
    """The working tree's cast kernel compiled with a register cap (``cast.capped_cast_kernel``), launched
    with ``block_dim`` threads per block. Returns the kernel and a launcher like ``cast_rays``."""
    import warp as wp

    from native.trace.cast import capped_cast_kernel as make
    from native.trace.cast import cast_threads

    kernel = make(max_registers, stack_size, **width)  # (width: {} for four-wide trees, as older versions)

    def cast(geo, o, d):
        n = int(o.shape[0])
        outs = (wp.empty(n, dtype=float, device=o.device), wp.empty(n, dtype=int, device=o.device),
                wp.empty(n, dtype=int, device=o.device))
        threads = cast_threads(n, o.device)
        wp.launch(kernel, dim=threads, inputs=[geo, o, d, 0.0, 1.0e30, 0, threads, *outs], device=o.device,
                  block_dim=block_dim)
        return outs

    return kernel, cast


def measure(version: str, scene: str, builders: list[str], device: str, shapes=()) -> dict:
    """Runs in a child process whose sys.path puts ``version``'s native/ first."""
    import numpy as np
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    from bench.bench_bvh import SCENES, camera_rays, diffuse_rays, timed
    from native.render.geometry import GeometryPool
    from native.scene.procedural import single_mesh_scene
    from native.trace.cast import cast_rays

    dev = wp.get_device(device)
    positions, triangles = SCENES[scene]()
    o, d = camera_rays(positions)
    row = {"version": version, "scene": scene, "triangles": int(len(triangles))}
    rays = None
    from native.bvh import build_triangle_bvh

    mesh_positions = wp.array(positions, dtype=wp.vec3, device=dev)
    mesh_triangles = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=dev)
    for builder in builders:
        name, _, collapse = builder.partition("@")
        row[f"{builder}_build_ms"] = 1e3 * timed(lambda: build_triangle_bvh(mesh_positions, mesh_triangles, name), dev)
        pool = GeometryPool(dev, name, collapse) if collapse else GeometryPool(dev, name)
        pool.update(single_mesh_scene(positions, triangles))
        width = {"width": pool.width} if getattr(pool, "width", 4) != 4 else {}  # (older versions: four-wide only)
        if rays is None:
            wo, wd = wp.array(o, dtype=wp.vec3, device=dev), wp.array(d, dtype=wp.vec3, device=dev)
            t, inst, tri = cast_rays(pool.geometry, wo, wd, **width)
            hit_tri = np.where(inst.numpy() >= 0, tri.numpy(), -1)
            rays = {"camera": (o, d), "diffuse": diffuse_rays(positions, triangles, o, d, t.numpy(), hit_tri)}
        for name, (ro, rd) in rays.items():
            wo, wd = wp.array(ro, dtype=wp.vec3, device=dev), wp.array(rd, dtype=wp.vec3, device=dev)
            seconds = timed(lambda: cast_rays(pool.geometry, wo, wd, **width), dev)
            t, inst, tri = cast_rays(pool.geometry, wo, wd, **width)
            row[f"{builder}_{name}_mrays"] = len(ro) / seconds / 1e6
            row[f"{builder}_{name}_hits"] = int((inst.numpy() >= 0).sum())
            for max_registers, block_dim, stack_size in shapes:  # same rays and tree, other kernel shapes
                kernel, cast = capped_cast_kernel(max_registers, block_dim, stack_size, width)
                seconds = timed(lambda: cast(pool.geometry, wo, wd), dev)
                hits = cast(pool.geometry, wo, wd)[1]
                tag = f"r{max_registers}b{block_dim}s{stack_size}"
                key = f"{builder}_{name}_{tag}"
                row[key + "_mrays"] = len(ro) / seconds / 1e6
                row[key + "_hits_equal"] = bool((hits.numpy() == inst.numpy()).all())
                row.update({f"{tag}_{k}": v
                            for k, v in kernel_resources(kernel, dev).items()})
        pool.release()
    from native.trace import cast

    row.update(kernel_resources(cast.cast_rays_kernel, dev))
    if hasattr(cast, "cast_rays_kernel_wide8") and any(b.endswith("@wide8") for b in builders):
        row.update({f"wide8_{k}": v for k, v in kernel_resources(cast.cast_rays_kernel_wide8, dev).items()})
    return row


def kernel_resources(kernel, dev) -> dict:
    """Registers and local (spilled / stack) bytes per thread of a loaded CUDA kernel, from the driver."""
    import ctypes

    if not dev.is_cuda:
        return {}
    try:
        hooks = kernel.module.get_kernel_hooks(kernel, dev)
        cuda = ctypes.CDLL("libcuda.so.1")
        out = {}
        for name, attribute in (("registers", 4), ("local_bytes", 3)):  # CU_FUNC_ATTRIBUTE_NUM_REGS, LOCAL_SIZE_BYTES
            value = ctypes.c_int(0)
            if cuda.cuFuncGetAttribute(ctypes.byref(value), attribute, ctypes.c_void_p(hooks.forward)) == 0:
                out[name] = value.value
        return out
    except Exception as error:  # a diagnostic only: never fail the benchmark for it
        return {"resources_error": str(error)[:200]}


def warp_row(scene: str, device: str) -> dict:
    import warp as wp

    from bench.bench_bvh import SCENES, _warp_trace_kernel, camera_rays, diffuse_rays, trace_warp, warp_mesh_side

    dev = wp.get_device(device)
    positions, triangles = SCENES[scene]()
    o, d = camera_rays(positions)
    kernel = _warp_trace_kernel()
    _, mesh = warp_mesh_side(dev, positions, triangles, "sah")
    seconds, t, f = trace_warp(dev, mesh, o, d, kernel)
    row = {"version": "warp mesh_query_ray (sah)", "scene": scene, "camera_mrays": len(o) / seconds / 1e6}
    od, dd = diffuse_rays(positions, triangles, o, d, t, f)
    seconds, _, _ = trace_warp(dev, mesh, od, dd, kernel)
    row["diffuse_mrays"] = len(od) / seconds / 1e6
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--versions", default=".")
    parser.add_argument("--scenes", default="dragon")
    parser.add_argument("--builders", default="lbvh")
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--shapes", default="", help="for the working tree: kernel shapes to time besides "
                        "the default one, REGISTERSxBLOCKxSTACK (0 registers: no cap), e.g. 64x256x96,0x256x64")
    parser.add_argument("--out", default=os.environ.get("OUT", "out/bench"))
    parser.add_argument("--child", nargs=2, metavar=("VERSION", "SCENE"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    builders = args.builders.split(",")
    if args.child:
        version, scene = args.child
        if version not in (".", "warp"):  # python -m put the repository first on sys.path: this version wins
            sys.path.insert(0, str((REPO / version).resolve()))
        shapes = [tuple(int(v) for v in s.split("x")) for s in args.shapes.split(",") if s] if version == "." else []
        row = warp_row(scene, args.device) if version == "warp" else measure(version, scene, builders, args.device,
                                                                            shapes)
        print("ROW " + json.dumps(row), flush=True)
        return 0
    rows = []
    for scene in args.scenes.split(","):
        for version in ["warp", *[v for v in args.versions.split(",") if v]]:
            proc = subprocess.run([sys.executable, "-m", "bench.bench_traverse", "--child", version, scene,
                                   "--builders", args.builders, "--device", args.device, "--shapes", args.shapes],
                                  cwd=REPO, capture_output=True, text=True)
            lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("ROW ")]
            if proc.returncode or not lines:
                print(f"{version} on {scene} failed:\n{proc.stderr[-3000:]}", flush=True)
                continue
            rows.append(json.loads(lines[-1][4:]))
            (Path(args.out) / "bench_traverse.partial.json").parent.mkdir(parents=True, exist_ok=True)
            (Path(args.out) / "bench_traverse.partial.json").write_text(json.dumps(rows, indent=1))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_traverse.json").write_text(json.dumps(rows, indent=1))
    print("scene | version | " + " | ".join(f"{b} build ms, camera / diffuse Mrays/s" for b in builders)
          + " | registers, local bytes")
    for r in rows:
        if "camera_mrays" in r:
            cells = [f"{r['camera_mrays']:.4g} / {r['diffuse_mrays']:.4g}"]
        else:
            cells = [f"{r[f'{b}_build_ms']:.3g}, {r[f'{b}_camera_mrays']:.4g} / {r[f'{b}_diffuse_mrays']:.4g}"
                     for b in builders]
        cells.append(f"{r.get('registers', '-')}, {r.get('local_bytes', '-')}")
        print(f"{r['scene']} | {r['version']} | " + " | ".join(cells))
        for key in sorted(k for k in r if k.endswith("_mrays") and "_r" in k and k.count("_") >= 3):
            print(f"    {key}: {r[key]:.4g} Mrays/s (hits equal: {r[key[:-6] + '_hits_equal']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
