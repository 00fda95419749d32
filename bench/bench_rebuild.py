"""Per-frame rebuild time of one mesh: a direct build against the captured, replayed build (``bvh.captured``:
new positions copied in, one graph launch; each replayed tree's SAH beside the direct one's, which session 6
found 1836.6 against 60.8 before the host copies left the builds), the wide collapse without levels against
level by level, next to Warp's ``wp.Mesh`` lbvh build, same card, same run.

    python3 -m bench.bench_rebuild --device cuda --scenes dragon200k,dragon,grid12m

Prints a table last; writes bench_rebuild.json under --out.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path


def hlbvh2_variants(args) -> list[tuple[int, str, int | None]]:
    """(cluster bits, top levels, hand-over) of the extra HLBVH2 rows: every triple of the options' values
    but the default build's (15 bits, one block, default hand-over), which the builders' rows time already."""
    bits = [int(v) for v in args.cluster_bits.split(",") if v]
    tops = [v for v in args.top_levels.split(",") if v]
    hand_overs = [int(v) for v in args.hand_over.split(",") if v] or [None]
    if tops or hand_overs != [None]:
        bits = sorted(set(bits) | {15})
    return [(b, t, h) for b in bits for t in (tops or ["one_block"]) for h in hand_overs
            if (b, t, h) != (15, "one_block", None)]


def clustered_bits(args) -> list[int]:
    return [int(v) for v in args.clustered_bits.split(",") if v]


def clustered_name(bits: int) -> str:
    return f"grid_sah_clustered at {bits} cluster bits"


def variant_name(bits: int, top: str, hand_over: int | None = None) -> str:
    return (f"hlbvh2 at {bits} cluster bits" + (", top levels by the level loop" if top == "level_loop" else "")
            + (f", hand-over {hand_over}" if hand_over else ""))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--scenes", default="dragon200k,dragon,grid12m")
    parser.add_argument("--builders", default="lbvh,hlbvh2")
    parser.add_argument("--cluster-bits", default="",
                        help="also time hlbvh2, direct and replayed, at these cluster bits "
                             "(hlbvh2.DEFAULT_CLUSTER_BITS, the paper's 15), e.g. 11,13")
    parser.add_argument("--top-levels", default="",
                        help="also time hlbvh2 with its top levels built so, direct and replayed "
                             "(hlbvh2.DEFAULT_TOP_LEVELS and CAPTURED_TOP_LEVELS: the plain hlbvh2 row replays "
                             "the level loop), at each --cluster-bits and 15, e.g. one_block,level_loop")
    parser.add_argument("--hand-over", default="",
                        help="also time hlbvh2 with its top levels handing nodes of at most this many clusters "
                             "to one thread each (grid_sah.CLUSTER_SMALL_TASK_REFS, 8), e.g. 4,16,32")
    parser.add_argument("--clustered-bits", default="",
                        help="also time grid_sah_clustered, direct and replayed, at these coarse cluster bits "
                             "(the default grows with the triangle count, grid_clusters.cluster_bits_for: "
                             "15 to 21; past 15 its top tree is built by the level loop), e.g. 15,18,21")
    parser.add_argument("--out", default=os.environ.get("OUT", "out/bench"))
    args = parser.parse_args(argv)
    import numpy as np
    import warp as wp

    wp.config.quiet = True
    from bench.bench_bvh import SCENES, timed, warp_mesh_side
    from native.bvh import build_triangle_bvh, sah_cost
    from native.bvh.captured import CapturedTriangleBuild
    from native.bvh.wide import collapse_to_wide
    import native.bvh.grid_clusters as grid_clusters
    import native.bvh.grid_sah as grid_sah
    import native.bvh.hlbvh2 as hlbvh2

    device = wp.get_device(args.device)
    rows = []
    for scene in args.scenes.split(","):
        positions, triangles = SCENES[scene]()
        pos = wp.array(positions, dtype=wp.vec3, device=device)
        tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
        row = {"scene": scene, "triangles": int(len(triangles))}

        def direct_and_replayed(prefix: str, builder: str) -> None:
            """Build ms and SAH of ``builder``, direct and captured-then-replayed, into row[prefix + ...]."""
            row[f"{prefix}direct_ms"] = 1e3 * timed(lambda: build_triangle_bvh(pos, tri, builder), device)
            row[f"{prefix}sah"] = sah_cost(build_triangle_bvh(pos, tri, builder).to_host())
            captured = CapturedTriangleBuild(tri, len(positions), builder)
            row[f"{prefix}replayed_ms"] = 1e3 * timed(lambda: captured.build(pos), device)
            row[f"{prefix}sah_replayed"] = sah_cost(captured.build(pos).to_host())
            captured.release()

        for builder in args.builders.split(","):
            direct_and_replayed(f"{builder}_", builder)
            tree = build_triangle_bvh(pos, tri, builder)
            for name, by_levels in (("levelless", False), ("levels", True)):  # the wide collapse, both ways
                row[f"{builder}_collapse_{name}_ms"] = 1e3 * timed(lambda: collapse_to_wide(tree, by_levels=by_levels),
                                                                   device)
        for bits, top, hand_over in hlbvh2_variants(args):
            defaults = (hlbvh2.DEFAULT_CLUSTER_BITS, hlbvh2.DEFAULT_TOP_LEVELS, hlbvh2.CAPTURED_TOP_LEVELS,
                        grid_sah.CLUSTER_SMALL_TASK_REFS)
            hlbvh2.DEFAULT_CLUSTER_BITS, hlbvh2.DEFAULT_TOP_LEVELS, hlbvh2.CAPTURED_TOP_LEVELS = bits, top, top
            grid_sah.CLUSTER_SMALL_TASK_REFS = hand_over or defaults[3]
            try:
                direct_and_replayed(f"{variant_name(bits, top, hand_over)} ", "hlbvh2")
            finally:
                (hlbvh2.DEFAULT_CLUSTER_BITS, hlbvh2.DEFAULT_TOP_LEVELS, hlbvh2.CAPTURED_TOP_LEVELS,
                 grid_sah.CLUSTER_SMALL_TASK_REFS) = defaults
        for bits in clustered_bits(args):
            default = grid_clusters.DEFAULT_CLUSTER_BITS
            grid_clusters.DEFAULT_CLUSTER_BITS = bits
            try:
                direct_and_replayed(f"{clustered_name(bits)} ", "grid_sah_clustered")
            finally:
                grid_clusters.DEFAULT_CLUSTER_BITS = default
        row["warp_lbvh_ms"] = 1e3 * warp_mesh_side(device, positions, triangles, "lbvh")[0]
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_rebuild.json").write_text(json.dumps(rows, indent=1))
    builders = args.builders.split(",")
    print("scene | triangles | " + " | ".join(f"{b} direct / replayed build ms (SAH direct / replayed), wide "
                                              f"collapse levelless / by levels ms" for b in builders)
          + " | Warp wp.Mesh lbvh ms")
    for r in rows:
        cells = [f"{r[f'{b}_direct_ms']:.2f} / {r[f'{b}_replayed_ms']:.2f} ({r[f'{b}_sah']:.1f} / "
                 f"{r[f'{b}_sah_replayed']:.1f}), "
                 f"{r[f'{b}_collapse_levelless_ms']:.2f} / {r[f'{b}_collapse_levels_ms']:.2f}" for b in builders]
        print(f"{r['scene']} | {r['triangles']:,} | " + " | ".join(cells) + f" | {r['warp_lbvh_ms']:.2f}")
    for r in rows:
        names = [variant_name(*v) for v in hlbvh2_variants(args)] + [clustered_name(b) for b in clustered_bits(args)]
        for name in names:
            print(f"{r['scene']} | {name}: direct / replayed ms {r[f'{name} direct_ms']:.2f} / "
                  f"{r[f'{name} replayed_ms']:.2f} (SAH {r[f'{name} sah']:.1f} / {r[f'{name} sah_replayed']:.1f}) | "
                  f"Warp wp.Mesh lbvh {r['warp_lbvh_ms']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
