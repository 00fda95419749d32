"""BVH quality: SAH cost of every builder next to a full float64 binned-SAH sweep (32 bins per axis at every
node, tests/native/bvh/sah_reference.py), on real meshes and rotated rooms; build times beside it are the
Warp CPU backend's (one core), not the GPU's.

    python3 build.py bench --sections quality
"""

from __future__ import annotations

import time

import numpy as np

MESHES = {"teapot": "teapot.obj", "dragon11k": "dragon_vrip_res4.ply.gz", "dragon48k": "dragon_vrip_res3.ply.gz",
          "bunny": "stanford-bunny.obj"}
BUILDERS = ("lbvh", "hlbvh2", "grid_sah")


def quality_rows(scenes) -> list[dict]:
    import warp as wp

    from bench.bench_bvh import SHARED
    from native.bvh import build_triangle_bvh, sah_cost, triangle_bounds
    from native.meshio import load_mesh
    from native.scene.procedural import rotated_rooms
    from tests.native.bvh.sah_reference import binned_sah_reference_cost

    device = wp.get_device("cpu")
    rows = []
    for name in scenes:
        positions, triangles = rotated_rooms() if name == "rooms" else load_mesh(SHARED / MESHES[name])
        pos = wp.array(positions, dtype=wp.vec3, device=device)
        tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
        lo, hi = triangle_bounds(pos, tri)
        row = {"scene": name, "triangles": len(triangles),
               "reference_sah": binned_sah_reference_cost(lo.numpy().astype(np.float64), hi.numpy().astype(np.float64))}
        for builder in BUILDERS:
            build_triangle_bvh(pos, tri, builder)  # compile
            t0 = time.perf_counter()
            tree = build_triangle_bvh(pos, tri, builder)
            row[f"{builder}_cpu_ms"] = 1e3 * (time.perf_counter() - t0)
            row[f"{builder}_sah"] = sah_cost(tree.to_host())
        rows.append(row)
    return rows


def print_quality(rows: list[dict]) -> None:
    print("\nscene | triangles | float64 binned sweep SAH | " + " | ".join(f"{b} SAH (x sweep), CPU ms"
                                                                     for b in BUILDERS))
    for r in rows:
        cells = [f"{r[f'{b}_sah']:.2f} ({r[f'{b}_sah'] / r['reference_sah']:.3f}), {r[f'{b}_cpu_ms']:.0f}"
                 for b in BUILDERS]
        print(f"{r['scene']} | {r['triangles']:,} | {r['reference_sah']:.2f} | " + " | ".join(cells))
