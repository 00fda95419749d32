"""Nodes visited and triangles tested per ray (the device-independent half of trace speed), on the CPU or
GPU, for the bench scenes' camera and diffuse rays, subsampled: for comparing tree layouts and builders
where no GPU is at hand.

    python3 -m bench.count_traversal --device cpu --scenes dragon200k --builders lbvh,grid_sah@greedy --every 16

A builder may name the wide collapse after an @ (``sah``, the default, or ``greedy``: ``wide.collapse_to_wide``;
``wide8`` or ``wide8_greedy``: the eight-wide trees of ``bvh/wide8.py``).
``--piece-area-scales 0.5,1,2`` runs grid_sah_split at each ``triangle_split.PIECE_AREA_SCALE``.
"""

from __future__ import annotations

import argparse


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--scenes", default="dragon200k")
    parser.add_argument("--builders", default="lbvh,grid_sah")
    parser.add_argument("--every", type=int, default=16, help="keep every n-th ray of each set")
    parser.add_argument("--piece-area-scales", default="", help="grid_sah_split at these split cell scales")
    args = parser.parse_args()
    import numpy as np
    import warp as wp

    wp.config.quiet = True
    from bench.bench_bvh import SCENES, camera_rays, diffuse_rays
    from native.render.geometry import GeometryPool
    from native.scene.procedural import single_mesh_scene
    from native.bvh import triangle_split
    from native.trace.cast import cast_rays, traversal_steps

    device = wp.get_device(args.device)
    print("scene | builder | rays | camera nodes / triangles per ray | diffuse nodes / triangles per ray")
    for scene in args.scenes.split(","):
        positions, triangles = SCENES[scene]()
        o, d = camera_rays(positions)
        o, d = o[::args.every], d[::args.every]
        rays = None
        runs = []
        for builder in args.builders.split(","):
            scales = args.piece_area_scales.split(",") if args.piece_area_scales else []
            if builder.startswith("grid_sah_split") and scales:
                runs += [(builder, float(x), f"{builder} (cells x{x})") for x in scales]
            else:
                runs.append((builder, triangle_split.PIECE_AREA_SCALE, builder))
        default_scale = triangle_split.PIECE_AREA_SCALE
        for builder, scale, label in runs:
            name, _, collapse = builder.partition("@")
            triangle_split.PIECE_AREA_SCALE = scale
            pool = GeometryPool(device, name, collapse or "sah")
            pool.update(single_mesh_scene(positions, triangles))
            if rays is None:
                wo, wd = wp.array(o, dtype=wp.vec3, device=device), wp.array(d, dtype=wp.vec3, device=device)
                t, inst, tri = cast_rays(pool.geometry, wo, wd, width=pool.width)
                hit_tri = np.where(inst.numpy() >= 0, tri.numpy(), -1)
                rays = {"camera": (o, d), "diffuse": diffuse_rays(positions, triangles, o, d, t.numpy(), hit_tri,
                                                                    count=len(o))}
            cells = []
            for name, (ro, rd) in rays.items():
                nodes, tris = traversal_steps(pool.geometry, wp.array(ro, dtype=wp.vec3, device=device),
                                              wp.array(rd, dtype=wp.vec3, device=device), width=pool.width)
                cells.append(f"{nodes:.2f} / {tris:.2f}")
            print(f"{scene} | {label} | {len(o)} | {cells[0]} | {cells[1]}", flush=True)
        triangle_split.PIECE_AREA_SCALE = default_scale


if __name__ == "__main__":
    main()
