"""HLBVH2 build time and SAH cost against the top levels' hand-over size (``small_task_refs``: nodes of at
most that many clusters are finished by one thread each), same card, same run.

    python3 -m bench.sweep_small_tasks --device cuda --scenes dragon,grid12m --sizes 4,8,16,32

Prints a table last; writes sweep_small_tasks.json under --out.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--scenes", default="dragon,grid12m")
    parser.add_argument("--sizes", default="4,8,16,32")
    parser.add_argument("--out", default="out/bench")
    args = parser.parse_args()
    import numpy as np
    import warp as wp

    wp.config.quiet = True
    from bench.bench_bvh import SCENES, timed
    from native.bvh import sah_cost, triangle_bounds
    from native.bvh.hlbvh2 import build_hlbvh2

    device = wp.get_device(args.device)
    rows = []
    for scene in args.scenes.split(","):
        positions, triangles = SCENES[scene]()
        lo, hi = triangle_bounds(wp.array(positions, dtype=wp.vec3, device=device),
                                 wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device))
        for size in (int(s) for s in args.sizes.split(",")):
            ms = 1e3 * timed(lambda: build_hlbvh2(lo, hi, small_task_refs=size), device)
            sah = sah_cost(build_hlbvh2(lo, hi, small_task_refs=size).to_host())
            rows.append({"scene": scene, "small_task_refs": size, "build_ms": ms, "sah": sah})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep_small_tasks.json").write_text(json.dumps(rows, indent=1))
    print("scene | small_task_refs | hlbvh2 build ms | SAH")
    for r in rows:
        print(f"{r['scene']} | {r['small_task_refs']} | {r['build_ms']:.2f} | {r['sah']:.1f}")


if __name__ == "__main__":
    main()
