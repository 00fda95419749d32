"""Per-frame geometry update of one deforming mesh, as an animation render pays it: ``GeometryPool.update``
with new positions (upload, triangle boxes, refit, wide boxes refreshed, leaf triangles gathered, the SAH
policy's numbers taken, the refit kept) against the same frames rebuilt from scratch (topology marked new:
build, wide collapse, pack) and against frames the policy rebuilds every time (a captured build replayed
from the second on), against refit plus a rotation sweep (restructure) and refit plus local rebuilds of
every subtree with an excess (forced), per builder, same card, same run; and the refit and restructure
frames stage by stage
(``GeometryPool(profile_stages=True)``). The mesh bends by a travelling wave whose amplitude grows with the
frame, so later refits degrade.

    python3 build.py bench --sections frames [--gpu]
"""

from __future__ import annotations

import time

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


def frame_rows(device, scenes, builders, frames: int) -> list[dict]:
    import warp as wp

    from bench.bench_bvh import SCENES
    from native.render.geometry import GeometryPool
    from native.scene.arrays import ChangeKind
    from native.scene.procedural import single_mesh_scene

    rows = []
    for scene_name in scenes:
        positions, triangles = SCENES[scene_name]()
        for builder in builders:
            row = {"scene": scene_name, "triangles": int(len(triangles)), "builder": builder}
            for mode, change in (("refit", ChangeKind.POSITIONS), ("rebuild", ChangeKind.TOPOLOGY),
                                 ("forced", ChangeKind.POSITIONS), ("restructure", ChangeKind.POSITIONS),
                                 ("local", ChangeKind.POSITIONS)):
                pool = GeometryPool(device, builder)
                # refit: every frame refit; forced: every frame rebuilt by the policy's path (a captured
                # build replayed from the second rebuild on); restructure: refit and a rotation sweep every
                # frame; local: refit and every subtree with an excess rebuilt alone
                pool.forced_mode = {"forced": "rebuild", "restructure": "restructure", "local": "local"}.get(mode,
                                                                                                              "refit")
                scene = single_mesh_scene(positions, triangles)
                pool.update(scene)  # compiles and builds frame 0
                seconds, rebuilt = [], 0
                for frame in range(1, frames + 1):
                    scene.meshes[0].positions = wave(positions, frame, frames)
                    scene.meshes[0].change = change
                    wp.synchronize_device(device)
                    start = time.perf_counter()
                    stats = pool.update(scene)  # ends with a device synchronise
                    seconds.append(time.perf_counter() - start)
                    rebuilt += len(stats.built)
                row[f"{mode}_median_ms"] = 1e3 * float(np.median(seconds))
                row[f"{mode}_max_ms"] = 1e3 * float(np.max(seconds))
                row[f"{mode}_rebuilt_frames"] = rebuilt
                row[f"{mode}_last_sah"] = float(pool_sah(pool.slots[scene.meshes[0].key]))
                pool.release()
                print(f"  {scene_name} {builder} {mode}: {row[f'{mode}_median_ms']:.2f} ms a frame, SAH "
                      f"{row[f'{mode}_last_sah']:.2f}", flush=True)  # (a run cut short keeps what it measured)
            for mode in ("refit", "restructure"):  # those frames again, stage by stage
                staged = GeometryPool(device, builder, profile_stages=True)
                staged.forced_mode = mode
                scene = single_mesh_scene(positions, triangles)
                staged.update(scene)
                staged.stage_seconds.clear()
                for frame in range(1, frames + 1):
                    scene.meshes[0].positions = wave(positions, frame, frames)
                    scene.meshes[0].change = ChangeKind.POSITIONS
                    staged.update(scene)
                row[f"{mode}_stage_ms"] = {k: 1e3 * v / frames for k, v in staged.stage_seconds.items()}
                staged.release()
            rows.append(row)
    return rows


def print_frames(rows: list[dict], frames: int) -> None:
    print(f"\nscene | triangles | builder | refit frame ms (median / max; frames the policy rebuilt of {frames}) | "
          "rebuilt frame ms (median / max) | policy-rebuilt frame ms (captured build replayed) | restructured frame "
          "ms | locally rebuilt frame ms | SAH after the last frame, refit / rebuilt / restructured / local")
    for r in rows:
        print(f"{r['scene']} | {r['triangles']:,} | {r['builder']} | {r['refit_median_ms']:.2f} / "
              f"{r['refit_max_ms']:.2f} ({r['refit_rebuilt_frames']}) | {r['rebuild_median_ms']:.2f} / "
              f"{r['rebuild_max_ms']:.2f} | {r['forced_median_ms']:.2f} / {r['forced_max_ms']:.2f} | "
              f"{r['restructure_median_ms']:.2f} / {r['restructure_max_ms']:.2f} | {r['local_median_ms']:.2f} / "
              f"{r['local_max_ms']:.2f} | {r['refit_last_sah']:.2f} / {r['rebuild_last_sah']:.2f} / "
              f"{r['restructure_last_sah']:.2f} / {r['local_last_sah']:.2f}")
    for mode in ("refit", "restructure"):
        print(f"{mode} frames, stage by stage (ms a frame, each synchronised):")
        for r in rows:
            stages = ", ".join(f"{k} {v:.2f}" for k, v in r[f"{mode}_stage_ms"].items())
            print(f"{r['scene']} | {r['builder']} | {stages}")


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

