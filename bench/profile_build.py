"""Where a BVH build's GPU time goes: every kernel, copy and fill of one build, timed by CUDA events
(``wp.timing_begin``), summed by name. Tells a launch-bound phase (many tiny launches) from a work-bound one.

    python3 -m bench.profile_build --device cuda --scenes dragon,grid12m --builders hlbvh2,grid_sah

Prints one table per (scene, builder), heaviest first; writes profile_build.json under --out.
"""

from __future__ import annotations

import argparse
import json
import os
from collections import defaultdict
from pathlib import Path

from native.device import pick_device

TOP = 14


def profile(device, positions, triangles, builder: str) -> dict:
    import numpy as np
    import warp as wp

    from native.bvh import build_triangle_bvh

    pos = wp.array(positions, dtype=wp.vec3, device=device)
    tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
    from bench.bench_bvh import timed

    wall_ms = 1e3 * timed(lambda: build_triangle_bvh(pos, tri, builder), device)  # median, after a warm-up
    wp.timing_begin(cuda_filter=wp.TIMING_ALL)
    build_triangle_bvh(pos, tri, builder)
    results = wp.timing_end()
    by_name: dict[str, list] = defaultdict(lambda: [0, 0.0])
    for r in results:
        entry = by_name[r.name]
        entry[0] += 1
        entry[1] += r.elapsed
    items = sorted(by_name.items(), key=lambda kv: -kv[1][1])
    return {"builder": builder, "wall_ms": wall_ms, "device_ms": sum(v[1] for _, v in items),
            "launches": sum(v[0] for _, v in items),
            "steps": [{"name": k, "count": v[0], "ms": v[1]} for k, v in items]}


def main(argv=None) -> int:
    import warp as wp

    from bench.bench_bvh import SCENES

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--scenes", default="dragon")
    parser.add_argument("--builders", default="lbvh,hlbvh2,grid_sah,grid_sah_split")
    parser.add_argument("--out", default=os.environ.get("OUT", "out/bench"))
    parser.add_argument("--warp-lbvh", action="store_true", help="also time wp.Mesh's lbvh build (median wall)")
    args = parser.parse_args(argv)
    wp.config.quiet = True
    wp.init()
    device = pick_device(args.device)
    rows = []
    for scene in args.scenes.split(","):
        positions, triangles = SCENES[scene]()
        if args.warp_lbvh:  # the baseline a Warp user has, timed the same way in the same run
            from bench.bench_bvh import warp_mesh_side

            seconds, _ = warp_mesh_side(device, positions, triangles, "lbvh")
            rows.append({"scene": scene, "triangles": int(len(triangles)), "builder": "warp wp.Mesh lbvh",
                         "wall_ms": 1e3 * seconds, "device_ms": 0.0, "launches": 0, "steps": []})
        for builder in args.builders.split(","):
            row = profile(device, positions, triangles, builder)
            row.update(scene=scene, triangles=int(len(triangles)))
            rows.append(row)
            out = Path(args.out)
            out.mkdir(parents=True, exist_ok=True)
            (out / "profile_build.json").write_text(json.dumps(rows, indent=1))
    for row in rows:
        print(f"\n{row['scene']} ({row['triangles']:,} tris) {row['builder']}: wall {row['wall_ms']:.2f} ms, "
              f"events {row['device_ms']:.2f} ms over {row['launches']} launches/copies")
        for step in row["steps"][:TOP]:
            print(f"  {step['ms']:8.3f} ms  {step['count']:5d}x  {step['name']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
