"""Per-frame geometry update of one deforming mesh, as an animation render pays it: ``GeometryPool.update``
with new positions (upload, triangle boxes, refit, wide boxes refreshed, leaf triangles gathered, the SAH
checked against the rebuild threshold) against the same frames rebuilt from scratch (topology marked new:
build, wide collapse, pack), per builder, same card, same run; and the refit frames again stage by stage
(``GeometryPool(profile_stages=True)``). The mesh bends by a travelling wave whose
amplitude grows with the frame, so later refits degrade and the pool's policy may rebuild.

    python3 -m bench.bench_frames --device cuda --scenes dragon200k,dragon --frames 12

Prints a table last; writes bench_frames.json under --out.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np


def wave(positions: np.ndarray, frame: int, frames: int) -> np.ndarray:
    """Deterministic bend: y moves by a sine of x travelling with the frame, up to 5% of the extent."""
    lo, hi = positions.min(0), positions.max(0)
    extent = float((hi - lo).max())
    x = (positions[:, 0] - lo[0]) / max(extent, 1e-30)
    moved = positions.copy()
    amplitude = 0.05 * extent * frame / frames
    moved[:, 1] += (amplitude * np.sin(2.0 * np.pi * (2.0 * x + frame / frames))).astype(np.float32)
    return moved


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--scenes", default="dragon200k,dragon")
    parser.add_argument("--builders", default="lbvh,hlbvh2,grid_sah")
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--pinned", default="",
                        help="also time the refit frames with positions uploaded through a page-locked copy or "
                             "not (geometry.PINNED_UPLOADS), alternated, e.g. 0,1,0,1")
    parser.add_argument("--forced-rebuilds", action="store_true",
                        help="also the frames with new positions that the policy is told to rebuild every time "
                             "(geometry.REBUILD_SAH_GROWTH = 0), replaying a captured build or building directly "
                             "(geometry.CAPTURE_REBUILDS), as a mesh that degrades every frame pays it")
    parser.add_argument("--out", default=os.environ.get("OUT", "out/bench"))
    args = parser.parse_args(argv)
    import warp as wp

    wp.config.quiet = True
    from bench.bench_bvh import SCENES
    import native.render.geometry as geometry
    from native.render.geometry import GeometryPool
    from native.scene.arrays import ChangeKind
    from native.scene.procedural import single_mesh_scene

    device = wp.get_device(args.device)
    rows = []
    for scene_name in args.scenes.split(","):
        positions, triangles = SCENES[scene_name]()
        for builder in args.builders.split(","):
            row = {"scene": scene_name, "triangles": int(len(triangles)), "builder": builder}
            modes = [("refit", ChangeKind.POSITIONS, None), ("rebuild", ChangeKind.TOPOLOGY, None)]
            if args.forced_rebuilds:
                modes += [("forced_direct", ChangeKind.POSITIONS, False), ("forced_captured", ChangeKind.POSITIONS, True)]
            for mode, change, capture in modes:
                saved = geometry.REBUILD_SAH_GROWTH, getattr(geometry, "CAPTURE_REBUILDS", None)  # (older
                if capture is not None:  # versions, timed from their .variants folder, have no captured rebuilds)
                    geometry.REBUILD_SAH_GROWTH, geometry.CAPTURE_REBUILDS = 0.0, capture
                pool = GeometryPool(device, builder)
                scene = single_mesh_scene(positions, triangles)
                pool.update(scene)  # compiles and builds frame 0
                seconds, rebuilt = [], 0
                for frame in range(1, args.frames + 1):
                    scene.meshes[0].positions = wave(positions, frame, args.frames)
                    scene.meshes[0].change = change
                    wp.synchronize_device(device)
                    start = time.perf_counter()
                    stats = pool.update(scene)  # ends with a device synchronise
                    seconds.append(time.perf_counter() - start)
                    rebuilt += len(stats.built)
                slot = pool.slots[scene.meshes[0].key]
                if mode == "refit":  # the same frames again, each stage synchronised and timed on its own
                    staged = GeometryPool(device, builder, profile_stages=True)
                    staged.update(scene)
                    staged.stage_seconds.clear()
                    for frame in range(1, args.frames + 1):
                        scene.meshes[0].positions = wave(positions, frame, args.frames)
                        scene.meshes[0].change = change
                        staged.update(scene)
                    row["refit_stage_ms"] = {k: 1e3 * v / args.frames for k, v in staged.stage_seconds.items()}
                    staged.release()
                if mode == "refit":
                    for pinned in (bool(int(v)) for v in args.pinned.split(",") if v):
                        row.setdefault("refit_pinned_ms", []).append(
                            [pinned, 1e3 * refit_frames_median(device, builder, positions, triangles, args.frames,
                                                               pinned)])
                row[f"{mode}_median_ms"] = 1e3 * float(np.median(seconds))
                row[f"{mode}_max_ms"] = 1e3 * float(np.max(seconds))
                row[f"{mode}_rebuilt_frames"] = rebuilt
                row[f"{mode}_last_sah"] = float(pool_sah(slot))
                pool.release()
                geometry.REBUILD_SAH_GROWTH = saved[0]
                if saved[1] is not None:
                    geometry.CAPTURE_REBUILDS = saved[1]
            rows.append(row)
            print(json.dumps(row), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_frames.json").write_text(json.dumps(rows, indent=1))
    print(f"scene | triangles | builder | refit frame ms (median / max, frames rebuilt by policy of {args.frames}) | "
          "rebuilt frame ms (median / max) | SAH after the last frame, refit / rebuilt")
    for r in rows:
        print(f"{r['scene']} | {r['triangles']:,} | {r['builder']} | {r['refit_median_ms']:.2f} / {r['refit_max_ms']:.2f} "
              f"({r['refit_rebuilt_frames']}) | {r['rebuild_median_ms']:.2f} / {r['rebuild_max_ms']:.2f} | "
              f"{r['refit_last_sah']:.2f} / {r['rebuild_last_sah']:.2f}")
    if args.forced_rebuilds:
        print("frames rebuilt by the policy every time, ms (median / max): direct builds | replayed captured build")
        for r in rows:
            print(f"{r['scene']} | {r['builder']} | {r['forced_direct_median_ms']:.2f} / {r['forced_direct_max_ms']:.2f}"
                  f" | {r['forced_captured_median_ms']:.2f} / {r['forced_captured_max_ms']:.2f}")
    if args.pinned:
        print("refit frame ms, positions uploaded pinned or pageable (alternated):")
        for r in rows:
            print(f"{r['scene']} | {r['builder']} | " + ", ".join(
                f"{'pinned' if p else 'pageable'} {ms:.2f}" for p, ms in r["refit_pinned_ms"]))
    print("refit frames, stage by stage (ms a frame, each synchronised):")
    for r in rows:
        stages = ", ".join(f"{k} {v:.2f}" for k, v in r["refit_stage_ms"].items())
        print(f"{r['scene']} | {r['builder']} | {stages}")
    return 0


def refit_frames_median(device, builder: str, positions, triangles, frames: int, pinned: bool) -> float:
    """Median seconds of a refit frame with ``geometry.PINNED_UPLOADS`` set to ``pinned``."""
    import warp as wp

    import native.render.geometry as geometry
    import native.render.geometry as geometry
    from native.render.geometry import GeometryPool
    from native.scene.arrays import ChangeKind
    from native.scene.procedural import single_mesh_scene

    default = geometry.PINNED_UPLOADS
    geometry.PINNED_UPLOADS = pinned
    try:
        pool = GeometryPool(device, builder)
        scene = single_mesh_scene(positions, triangles)
        pool.update(scene)
        seconds = []
        for frame in range(1, frames + 1):
            scene.meshes[0].positions = wave(positions, frame, frames)
            scene.meshes[0].change = ChangeKind.POSITIONS
            wp.synchronize_device(device)
            start = time.perf_counter()
            pool.update(scene)
            seconds.append(time.perf_counter() - start)
        pool.release()
    finally:
        geometry.PINNED_UPLOADS = default
    return float(np.median(seconds))


def pool_sah(slot) -> float:
    """SAH of a slot's binary tree at its current boxes (the pool keeps the boxes only while it refits)."""
    from native.bvh import refit_bottom_up, triangle_bounds
    from native.bvh.refit import sah_cost_on_device
    import warp as wp

    lo, hi = triangle_bounds(slot.positions, slot.triangles.view(wp.int32))
    tree = slot.bvh
    tree.bounds = wp.empty((3 * tree.node_count, 4), dtype=float, device=lo.device)
    refit_bottom_up(tree, lo, hi)
    cost = sah_cost_on_device(tree)
    tree.bounds = None
    return cost


if __name__ == "__main__":
    raise SystemExit(main())
