"""Out-of-core tracing through a fixed page cache (``native/ooc``): time a pass, and the device-independent counts
(rounds, pages and bytes moved, page hit rate), at cache budgets from 100% down to 0.5% of the paged size,
float and quantized pages, same run. A pass is one camera ray a pixel and one diffuse bounce from each hit
(``bench_bvh``'s rays); the first pass fills the cache from cold, the second is the steady state of a
progressive render. The paged hits are compared with the fully resident cache's (bit for bit) and the quantized
ones with the float pages' (hits lost, hit-point distance).

    .venv/bin/python -m bench.bench_ooc [--scene dragon200k] [--width 512] [--height 288] [--page-kb 32]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

BUDGETS = (1.0, 0.5, 0.1, 0.02, 0.005)
HOST_TO_DEVICE_GBS = 46.0  # pinned, the H100 machine (issue 22): what moved bytes cost there


def pass_rays(positions, triangles, width: int, height: int, device):
    """Camera rays at width x height and one diffuse bounce from each hit (bench_bvh's, resident reference)."""
    import warp as wp

    from bench.bench_bvh import camera_rays, diffuse_rays
    from native.render.geometry import GeometryPool
    from native.scene.procedural import single_mesh_scene
    from native.trace.cast import cast_rays

    o, d = camera_rays(positions)
    step = max(1, int(np.sqrt(len(o) / (width * height))))
    o, d = o[::step * step][: width * height], d[::step * step][: width * height]
    pool = GeometryPool(device, "hlbvh2")
    pool.update(single_mesh_scene(positions, triangles))
    t, inst, tri = cast_rays(pool.geometry, wp.array(o, dtype=wp.vec3, device=device),
                             wp.array(d, dtype=wp.vec3, device=device))
    bo, bd = diffuse_rays(positions, triangles, o, d, t.numpy(), np.where(inst.numpy() >= 0, tri.numpy(), -1),
                          count=len(o))
    pool.release()
    return np.concatenate([o, bo]).astype(np.float32), np.concatenate([d, bd]).astype(np.float32)


def run(scene: str, width: int, height: int, page_kb: int, device_name: str) -> dict:
    import warp as wp

    from bench.bench_bvh import SCENES
    from native.bvh import build_triangle_bvh
    from native.ooc.cache import PageCache
    from native.ooc.pages import build_pages
    from native.ooc.trace import DevicePagedMesh, trace_paged

    device = wp.get_device(device_name)
    positions, triangles = SCENES[scene]()
    origins, directions = pass_rays(positions, triangles, width, height, device)
    wo = wp.array(origins, dtype=wp.vec3, device=device)
    wd = wp.array(directions, dtype=wp.vec3, device=device)
    tree = build_triangle_bvh(wp.array(positions, dtype=wp.vec3, device=device),
                              wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device), "hlbvh2").to_host()
    result = {"scene": scene, "triangles": int(len(triangles)), "rays_a_pass": int(len(origins)),
              "page_kb": page_kb, "formats": []}
    reference_hits = None
    for quantize in (False, True):
        start = time.perf_counter()
        paged = build_pages(tree, positions, triangles, page_kb * 1024, quantize=quantize)
        fmt = {"quantized": quantize, "build_s": time.perf_counter() - start, "pages": paged.page_count,
               "paged_mb": paged.paged_bytes / 2**20, "top_mb": paged.top_bytes / 2**20,
               "bytes_per_triangle": paged.bytes_per_triangle(), "grid_step": float(paged.grid_step), "budgets": []}
        mesh = DevicePagedMesh(paged, device)
        resident = None
        for share in BUDGETS:
            budget = paged.top_bytes + max(1, int(round(share * paged.page_count))) * paged.page_words * 4
            cache = PageCache(paged, budget, device)
            row = {"share": share, "slots": cache.slot_count}
            for name in ("cold", "warm"):
                moved = cache.stats.bytes_uploaded
                wp.synchronize_device(device)
                start = time.perf_counter()
                t, tri, stats = trace_paged(mesh, cache, wo, wd)
                wp.synchronize_device(device)
                row[name] = {"seconds": time.perf_counter() - start, "rounds": stats.rounds,
                             "pages_moved": stats.pages_requested,
                             "mb_moved": (cache.stats.bytes_uploaded - moved) / 2**20, "hit_rate": stats.hit_rate}
            hits = (t.numpy(), tri.numpy())
            if resident is None:
                resident = hits
            row["equal_to_resident"] = bool(np.array_equal(hits[0], resident[0])
                                            and np.array_equal(hits[1], resident[1]))
            fmt["budgets"].append(row)
            cache.release()
            print(f"  {scene} {'quantized' if quantize else 'float'} {100 * share:g}%: warm "
                  f"{row['warm']['seconds']:.2f} s, {row['warm']['rounds']} rounds, {row['warm']['mb_moved']:.1f} MB, "
                  f"hit rate {row['warm']['hit_rate']:.3f}", flush=True)
        if reference_hits is None:
            reference_hits = resident
        else:
            hit = reference_hits[1] >= 0
            fmt["hits_lost"] = int((resident[1][hit] < 0).sum())
            gap = np.abs(resident[0][hit] - reference_hits[0][hit]) * np.linalg.norm(directions[hit], axis=1)
            fmt["hit_point_gap_p99"] = float(np.quantile(gap, 0.99)) if hit.any() else 0.0
        result["formats"].append(fmt)
    return result


def table(result: dict) -> str:
    lines = [f"{result['scene']}, {result['triangles']:,} triangles, {result['rays_a_pass']:,} rays a pass "
             f"(camera + one diffuse bounce), {result['page_kb']} KB pages",
             "pages | bytes / triangle | budget | slots | cold pass s / rounds / MB moved | warm pass s / rounds / "
             f"MB moved / hit rate | warm upload at {HOST_TO_DEVICE_GBS:g} GB/s, ms | equal to resident"]
    for f in result["formats"]:
        kind = "quantized" if f["quantized"] else "float"
        for r in f["budgets"]:
            c, w = r["cold"], r["warm"]
            lines.append(f"{kind} ({f['pages']}) | {f['bytes_per_triangle']:.1f} | {100 * r['share']:g}% | "
                         f"{r['slots']} | {c['seconds']:.2f} / {c['rounds']} / {c['mb_moved']:.1f} | "
                         f"{w['seconds']:.2f} / {w['rounds']} / {w['mb_moved']:.1f} / {w['hit_rate']:.3f} | "
                         f"{w['mb_moved'] / 1024 / HOST_TO_DEVICE_GBS * 1e3:.2f} | {r['equal_to_resident']}")
        if f["quantized"]:
            lines.append(f"quantized: grid step {f['grid_step']:.3g}, hits lost {f.get('hits_lost')}, hit point "
                         f"gap p99 {f.get('hit_point_gap_p99', 0):.3g}; pages built in {f['build_s']:.1f} s")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="bench_ooc")
    parser.add_argument("--scene", default="dragon200k")
    parser.add_argument("--width", type=int, default=512)
    parser.add_argument("--height", type=int, default=288)
    parser.add_argument("--page-kb", type=int, default=32)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--out", default="out/bench")
    args = parser.parse_args(argv)
    from native.device import init_warp

    init_warp()
    result = run(args.scene, args.width, args.height, args.page_kb, args.device)
    result["date"] = time.strftime("%Y-%m-%d")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "ooc.json").write_text(json.dumps(result, indent=1))
    print("\n" + table(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
