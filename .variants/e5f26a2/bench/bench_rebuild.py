"""Per-frame rebuild time of one mesh: a direct build against the captured, replayed one (``bvh.captured``: new
positions copied in, one graph launch), each replayed tree's SAH beside the direct one's, next to Warp's
``wp.Mesh`` lbvh build and the HLBVH paper's Table 1 (Garanzha et al. 2011, GTX 480), same card, same run.

    python3 build.py bench --sections rebuild --gpu

Rows: lbvh, hlbvh2 at the paper's 15 cluster bits, and hlbvh2 at 11 bits (the measured trade: faster builds
for +2.7% SAH).
"""

from __future__ import annotations

import numpy as np

# Garanzha et al. 2011, Table 1 (HLBVH2 build ms on a GTX 480) for the scenes of that size here.
PAPER_TABLE_1_MS = {"dragon": 8.1, "grid12m": 62.1}
VARIANTS = (("lbvh", {}), ("hlbvh2", {}), ("hlbvh2 at 11 bits", {"cluster_bits": 11}))


def rebuild_rows(device, scenes, timed) -> list[dict]:
    import warp as wp

    from bench.bench_bvh import SCENES, warp_mesh_side
    from native.bvh import build_triangle_bvh, sah_cost
    from native.bvh.captured import CapturedTriangleBuild

    rows = []
    for scene in scenes:
        positions, triangles = SCENES[scene]()
        pos = wp.array(positions, dtype=wp.vec3, device=device)
        tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
        row = {"scene": scene, "triangles": int(len(triangles)), "variants": {}}
        for name, options in VARIANTS:
            builder = name.split()[0]
            cell = {"direct_ms": 1e3 * timed(lambda: build_triangle_bvh(pos, tri, builder, **options), device),
                    "sah": sah_cost(build_triangle_bvh(pos, tri, builder, **options).to_host())}
            captured = CapturedTriangleBuild(tri, len(positions), builder, **options)
            cell["replayed_ms"] = 1e3 * timed(lambda: captured.build(pos), device)
            cell["sah_replayed"] = sah_cost(captured.build(pos).to_host())
            captured.release()
            row["variants"][name] = cell
        row["warp_lbvh_ms"] = 1e3 * warp_mesh_side(device, positions, triangles, "lbvh")[0]
        rows.append(row)
    return rows


def print_rebuild(rows: list[dict]) -> None:
    print("\nscene | triangles | builder | direct ms | replayed ms | SAH direct / replayed | Warp wp.Mesh lbvh ms "
          "| paper Table 1 ms (GTX 480)")
    for r in rows:
        for name, c in r["variants"].items():
            paper = PAPER_TABLE_1_MS.get(r["scene"], "-") if name == "hlbvh2" else "-"
            print(f"{r['scene']} | {r['triangles']:,} | {name} | {c['direct_ms']:.2f} | {c['replayed_ms']:.2f} | "
                  f"{c['sah']:.1f} / {c['sah_replayed']:.1f} | {r['warp_lbvh_ms']:.2f} | {paper}")
