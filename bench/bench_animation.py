"""Per-frame BVH update over whole animations (``native/scene/animations.py``): update time against trace
cost, per update strategy, same device, same run.

Strategies: rebuild every frame (HLBVH2; grid SAH), refit only, clusters every frame (``bvh/clusters.py``:
the clustering paid on the first deformed frame, reported apart), and the policy (``render/update_policy.py``,
HLBVH2 pool, 320x240 at 16 samples, the modes it chose counted). Per frame: ``GeometryPool.update`` wall time,
the tree's SAH cost, and every ``STEP_EVERY`` frames the nodes and triangles a diffuse ray visits
(``traversal_steps``: one bounce from a camera framing that frame's mesh). Sequences: the four generated ones
and the captured horse, samba and fox from ``../shared/scenes`` where present.

    python3 build.py bench --sections animation [--scenes explosion,horse_gallop] [--gpu]
"""

from __future__ import annotations

import time

import numpy as np

STRATEGIES = (("rebuild hlbvh2", "hlbvh2", "rebuild"), ("rebuild grid_sah", "grid_sah", "rebuild"),
              ("refit", "hlbvh2", "refit"), ("clusters", "hlbvh2", "clusters"), ("policy", "hlbvh2", None))
STEP_EVERY = 10
DIFFUSE = 1 << 16


def trace_cost(pool, positions, triangles, device) -> tuple[float, float]:
    """Nodes and triangles per diffuse ray of this frame (camera framing it, as ``bench_bvh``)."""
    import warp as wp

    from bench.bench_bvh import camera_rays, diffuse_rays
    from native.trace.cast import cast_rays, traversal_steps

    o, d = camera_rays(positions)
    keep = slice(None, None, 16)  # a 480x270 subset of the 1080p camera: enough hit points
    o, d = o[keep], d[keep]
    wo, wd = wp.array(o, dtype=wp.vec3, device=device), wp.array(d, dtype=wp.vec3, device=device)
    t, inst, tri = cast_rays(pool.geometry, wo, wd)
    bo, bd = diffuse_rays(positions, triangles, o, d, t.numpy(), np.where(inst.numpy() >= 0, tri.numpy(), -1),
                          count=DIFFUSE)
    return traversal_steps(pool.geometry, wp.array(bo, dtype=wp.vec3, device=device),
                           wp.array(bd, dtype=wp.vec3, device=device))


def animation_rows(device, names: list[str], frames: int = 100) -> list[dict]:
    import warp as wp

    from native.render.geometry import GeometryPool
    from native.scene import ChangeKind, MeshArrays
    from native.scene.animations import animation
    from native.scene.procedural import single_mesh_scene

    rows = []
    for name in names:
        anim = animation(name, frames)
        if anim is None:
            print(f"{name}: not in ../shared/scenes, skipped", flush=True)
            continue
        tris = anim.triangles
        for label, builder, forced in STRATEGIES:
            scene = single_mesh_scene(anim.positions(0), tris)
            scene.settings.width, scene.settings.height, scene.settings.samples = 320, 240, 16
            pool = GeometryPool(device, builder)
            pool.forced_mode = forced
            pool.update(scene)
            seconds, sah, steps, modes, first_cluster = [], [], [], {}, None
            for frame in range(1, anim.frames):
                moved = anim.positions(frame)
                scene.meshes[0] = MeshArrays("mesh", moved, tris, np.zeros(len(tris), np.int32),
                                             change=ChangeKind.POSITIONS)
                wp.synchronize_device(device)
                start = time.perf_counter()
                stats = pool.update(scene)
                elapsed = time.perf_counter() - start
                slot = pool.slots["mesh"]
                mode = stats.decisions[0].mode
                modes[mode] = modes.get(mode, 0) + 1
                if mode == "clusters" and first_cluster is None:
                    first_cluster = elapsed  # the clustering itself, once per topology
                else:
                    seconds.append(elapsed)
                sah.append(slot.sah_now)
                if frame % STEP_EVERY == 0:
                    steps.append(trace_cost(pool, moved, tris, device))
            pool.release()
            steps = np.array(steps)
            rows.append({"animation": name, "triangles": int(len(tris)), "frames": anim.frames, "strategy": label,
                         "update_mean_ms": 1e3 * float(np.mean(seconds)), "update_max_ms": 1e3 * float(np.max(seconds)),
                         "first_cluster_ms": None if first_cluster is None else 1e3 * first_cluster,
                         "sah_mean": float(np.mean(sah)), "sah_last": float(sah[-1]),
                         "nodes_per_ray": float(steps[:, 0].mean()), "triangles_per_ray": float(steps[:, 1].mean()),
                         "modes": modes})
            print(f"  {name} {label}: {rows[-1]['update_mean_ms']:.2f} ms, SAH {rows[-1]['sah_mean']:.1f}", flush=True)
    return rows


def print_animation(rows: list[dict]) -> None:
    print("\nanimation | triangles | strategy | update ms mean / max (first clustering) | SAH mean | "
          "nodes / triangles per diffuse ray | trace cost vs rebuild grid SAH | modes chosen")
    anchor = {r["animation"]: r for r in rows if r["strategy"] == "rebuild grid_sah"}
    for r in rows:
        a = anchor.get(r["animation"])
        cost = r["nodes_per_ray"] + r["triangles_per_ray"]
        ratio = f"{cost / (a['nodes_per_ray'] + a['triangles_per_ray']):.3f}" if a else "-"
        first = f" ({r['first_cluster_ms']:.0f})" if r["first_cluster_ms"] else ""
        modes = ", ".join(f"{k} {v}" for k, v in sorted(r["modes"].items()))
        print(f"{r['animation']} | {r['triangles']:,} | {r['strategy']} | {r['update_mean_ms']:.2f} / "
              f"{r['update_max_ms']:.2f}{first} | {r['sah_mean']:.1f} | {r['nodes_per_ray']:.1f} / "
              f"{r['triangles_per_ray']:.2f} | {ratio} | {modes}")
