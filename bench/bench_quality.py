"""BVH quality on the CPU: SAH cost of every builder next to a full float64 binned-SAH sweep (32 bins per
axis at every node, tests/native/bvh/sah_reference.py), on real meshes. Build times here are the Warp CPU
backend's (one core), not the GPU's.

    python3 -m bench.bench_quality [--scenes teapot,dragon11k,bunny,rooms]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from native.device import pick_device

SHARED = Path(os.environ.get("LANTERN_SHARED_SCENES", Path(__file__).resolve().parents[2] / "shared" / "scenes"))
MESHES = {"teapot": "teapot.obj", "dragon11k": "dragon_vrip_res4.ply.gz", "dragon48k": "dragon_vrip_res3.ply.gz",
          "bunny": "stanford-bunny.obj"}
GENERATED = ("rooms",)  # native.scene.procedural.rotated_rooms: big slanted triangles among small ones
BUILDERS = ("lbvh", "hlbvh2", "grid_sah", "grid_sah_clustered", "grid_sah_split")


def main(argv=None) -> int:
    import warp as wp

    from native.bvh import build_triangle_bvh, sah_cost, triangle_bounds
    from native.meshio import load_mesh
    from native.scene.procedural import rotated_rooms
    from tests.native.bvh.sah_reference import binned_sah_reference_cost

    parser = argparse.ArgumentParser()
    parser.add_argument("--scenes", default="teapot,dragon11k,dragon48k,bunny,rooms")
    parser.add_argument("--out", default=os.environ.get("OUT", "out/bench"))
    args = parser.parse_args(argv)
    device = pick_device("cpu")
    rows = []
    for name in args.scenes.split(","):
        if name in GENERATED:
            positions, triangles = rotated_rooms()
        else:
            positions, triangles = load_mesh(SHARED / MESHES[name])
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
            row[f"{builder}_references"] = tree.prim_count
        rows.append(row)
        print(json.dumps(row), flush=True)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "bench_quality.json").write_text(json.dumps(rows, indent=1))
    print("scene | triangles | reference SAH | " + " | ".join(f"{b} SAH (x ref)" for b in BUILDERS))
    for r in rows:
        cells = [f"{r[f'{b}_sah']:.2f} ({r[f'{b}_sah'] / r['reference_sah']:.3f})" for b in BUILDERS]
        print(f"{r['scene']} | {r['triangles']:,} | {r['reference_sah']:.2f} | " + " | ".join(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
