"""Per-frame BVH update over whole animations (``native/scene/animations.py``): update time against trace
cost, per update strategy, same device, same run.

Strategies: rebuild every frame (HLBVH2; grid SAH), refit only, refit and a rotation sweep every frame
(``bvh/rotations.py``: the tree keeps every earlier frame's rotations), clusters every frame (``bvh/clusters.py``:
the clustering paid on the first deformed frame, reported apart), and the policy (``render/update_policy.py``,
HLBVH2 pool, planning for 320x240 at 1 sample (a viewport's pass) and at 16, the modes it chose counted; its
trace constant is the device's default, as before a first render calibrates it). Per frame:
``GeometryPool.update`` wall time, the tree's SAH cost, and every ``STEP_EVERY`` frames the nodes and triangles
a diffuse ray visits (``traversal_steps``: one bounce from a camera framing that frame's mesh). Sequences: the
five generated ones and the captured horse, samba and fox from ``../shared/scenes`` where present.

    python3 build.py bench --sections animation [--scenes explosion,horse_gallop] [--gpu]
"""

from __future__ import annotations

import time

import numpy as np

# (label, pool builder, forced mode or None for the policy, samples per pixel the policy plans for at 320x240)
STRATEGIES = (("rebuild hlbvh2", "hlbvh2", "rebuild", 16), ("rebuild grid_sah", "grid_sah", "rebuild", 16),
              ("refit", "hlbvh2", "refit", 16), ("restructure", "hlbvh2", "restructure", 16),
              ("clusters", "hlbvh2", "clusters", 16),
              ("policy 1 spp", "hlbvh2", None, 1), ("policy 16 spp", "hlbvh2", None, 16))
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
        for label, builder, forced, samples in STRATEGIES:
            scene = single_mesh_scene(anim.positions(0), tris)
            scene.settings.width, scene.settings.height, scene.settings.samples = 320, 240, samples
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


CLUSTER_MESHES = ("horse_gallop", "dragon200k", "dragon")


def cluster_build_rows(device, names=CLUSTER_MESHES) -> list[dict]:
    """The tree over clusters against the builders over triangles on one pose: build ms (triangle boxes
    included; the clustering itself, once per topology, apart), SAH, nodes / triangles per diffuse ray."""
    import warp as wp

    from bench.bench_bvh import SCENES, timed
    from native.bvh import build_triangle_bvh, sah_cost, triangle_bounds
    from native.bvh.clusters import DeviceClusters, build_cluster_bvh, cluster_triangles
    from native.render.geometry import GeometryPool
    from native.scene.animations import animation
    from native.scene.procedural import single_mesh_scene

    rows = []
    for name in names:
        if name in SCENES:
            try:
                positions, triangles = SCENES[name]()
            except FileNotFoundError:
                continue
        else:
            anim = animation(name)
            if anim is None:
                continue
            positions, triangles = anim.positions(0), anim.triangles
        pos = wp.array(positions.astype(np.float32), dtype=wp.vec3, device=device)
        tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
        start = time.perf_counter()
        clusters = DeviceClusters(cluster_triangles(positions, triangles, device=device), device)
        clustering = time.perf_counter() - start
        builds = {"clusters": lambda: build_cluster_bvh(*triangle_bounds(pos, tri), clusters),
                  "hlbvh2": lambda: build_triangle_bvh(pos, tri, "hlbvh2"),
                  "grid_sah": lambda: build_triangle_bvh(pos, tri, "grid_sah")}
        row = {"mesh": name, "triangles": int(len(triangles)), "clusters": clusters.count,
               "clustering_ms": 1e3 * clustering,
               "hit_probability": clusters.host.hit_probability(positions, triangles)}
        for label, build in builds.items():
            row[f"{label}_ms"] = 1e3 * timed(build, device)
            row[f"{label}_sah"] = sah_cost(build().to_host())
        for label, builder, forced in (("clusters", "hlbvh2", "clusters"), ("hlbvh2", "hlbvh2", None),
                                       ("grid_sah", "grid_sah", None)):
            pool = GeometryPool(device, builder)
            scene = single_mesh_scene(positions, triangles)
            pool.update(scene)
            if forced:  # the cluster tree goes in through a deformed frame of the same pose
                from native.scene import ChangeKind, MeshArrays

                pool.forced_mode = forced
                scene.meshes[0] = MeshArrays("mesh", positions, triangles, np.zeros(len(triangles), np.int32),
                                             change=ChangeKind.POSITIONS)
                pool.update(scene)
            row[f"{label}_steps"] = trace_cost(pool, positions, triangles, device)
            pool.release()
        rows.append(row)
        print(f"  clusters {name}: {row['clusters_ms']:.1f} ms against hlbvh2 {row['hlbvh2_ms']:.1f}, "
              f"grid SAH {row['grid_sah_ms']:.1f}", flush=True)
    return rows


def print_cluster_builds(rows: list[dict]) -> None:
    print("\nmesh | triangles | clusters (hit probability) | clustering ms, once | build ms: clusters / hlbvh2 / "
          "grid_sah | SAH | nodes + triangles per diffuse ray")
    for r in rows:
        steps = " / ".join(f"{sum(r[f'{k}_steps']):.1f}" for k in ("clusters", "hlbvh2", "grid_sah"))
        print(f"{r['mesh']} | {r['triangles']:,} | {r['clusters']:,} ({r['hit_probability']:.2f}) | "
              f"{r['clustering_ms']:.0f} | {r['clusters_ms']:.1f} / {r['hlbvh2_ms']:.1f} / {r['grid_sah_ms']:.1f} | "
              f"{r['clusters_sah']:.1f} / {r['hlbvh2_sah']:.1f} / {r['grid_sah_sah']:.1f} | {steps}")
