"""Lantern's benchmarks, one entry: every table BENCHMARKS.md shows, each figure beside its anchor measured in
the same run (Warp's ``wp.Mesh`` and Embree for builds and rays, the HLBVH paper's Table 1, a float64 SAH sweep).

    python3 build.py bench [--gpu] [--sections build,rebuild,frames,animation,render,quality,export] [--scenes ...]

Sections (a comma list; default all that run where you are):
    build    build ms, SAH, camera and diffuse Mrays/s, nodes and triangles per ray, rays disagreeing with the
             reference; Warp wp.Mesh (lbvh, sah) and Embree beside (bench_bvh)
    rebuild  a mesh rebuilt directly and as a replayed captured build, Warp's lbvh build, the paper (bench_rebuild)
    frames   a deforming mesh's per-frame update: refit, rebuild, the policy's rebuilds, stages (bench_frames)
    animation  whole animations' per-frame update: rebuild (HLBVH2, grid SAH), refit, rotations, clusters, the policy;
             update ms against SAH and nodes / triangles per diffuse ray (bench_animation)
    render   the renderer's Msamples/s per builder, same image (bench_render)
    quality  SAH against a float64 binned sweep on real meshes (CPU; bench_quality)
    export   headless Blender's export of 1M vertices and 1M instances (CPU with bpy; bench_export)
``--gpu`` runs on CUDA with the GPU's scene sizes and leaves quality and export out. Medians of REPEATS timed
runs after a warm-up; tables last; everything also in ``bench.json`` under --out (default out/bench, or $OUT).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import time
from pathlib import Path

SECTIONS = ("build", "rebuild", "frames", "animation", "render", "quality", "export")
GPU_SCENES = {"build": "bunny,dragon200k,dragon,grid12m", "rebuild": "dragon200k,dragon,grid12m",
              "frames": "dragon200k,dragon", "render": "dragon",
              "animation": "rigid_parts,cloth_fold,explosion,arm_sweep,wall_breach,horse_gallop,samba,fox"}
CPU_SCENES = {"build": "bunny", "rebuild": "bunny", "frames": "bunny", "render": "bunny",
              "animation": "rigid_parts,cloth_fold,explosion,arm_sweep,wall_breach,horse_gallop,samba,fox",
              "quality": "teapot,dragon11k,dragon48k,bunny,rooms"}
MESH_BUILDERS = ("hlbvh2", "grid_sah")
FRAMES = 12


def run_section(name: str, device, scenes: list[str]):
    """(rows, printer) of one section."""
    from bench import bench_animation, bench_bvh, bench_export, bench_frames, bench_quality, bench_rebuild, bench_render

    if name == "build":
        rows = [bench_bvh.bench_scene(s, device, with_embree=True) for s in scenes]
        return rows, bench_bvh.print_build_vs_trace
    if name == "rebuild":
        return bench_rebuild.rebuild_rows(device, scenes, bench_bvh.timed), bench_rebuild.print_rebuild
    if name == "frames":
        return (bench_frames.frame_rows(device, scenes, MESH_BUILDERS, FRAMES),
                lambda rows: bench_frames.print_frames(rows, FRAMES))
    if name == "animation":
        rows = {"frames": bench_animation.animation_rows(device, scenes),
                "cluster_builds": bench_animation.cluster_build_rows(device)}
        return rows, lambda r: (bench_animation.print_animation(r["frames"]),
                                bench_animation.print_cluster_builds(r["cluster_builds"]))
    if name == "render":
        size = (1280, 720) if device.is_cuda else (320, 180)
        return bench_render.render_rows(device, scenes, MESH_BUILDERS, size=size), bench_render.print_render
    if name == "quality":
        return bench_quality.quality_rows(scenes), bench_quality.print_quality
    if name == "export":
        return [bench_export.export_row()], lambda rows: bench_export.print_export(rows[0])
    raise ValueError(f"unknown section '{name}'; choose from {SECTIONS}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="build.py bench", description=__doc__.splitlines()[0])
    parser.add_argument("--gpu", action="store_true", help="CUDA, the GPU's scene sizes")
    parser.add_argument("--sections", default=None, help=f"comma list of {SECTIONS}")
    parser.add_argument("--scenes", default=None, help="one comma list for every section chosen (else each its own)")
    parser.add_argument("--out", default=os.environ.get("OUT", "out/bench"))
    args = parser.parse_args(argv)
    import warp as wp

    wp.config.quiet = True
    from native.device import describe, pick_device

    device = pick_device("cuda" if args.gpu else "cpu")
    defaults = GPU_SCENES if args.gpu else CPU_SCENES
    sections = args.sections.split(",") if args.sections else [s for s in SECTIONS if s in defaults or
                                                               (s == "export" and not args.gpu)]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    report = {"commit": commit, "device": describe(device), "date": time.strftime("%Y-%m-%d"), "sections": {}}
    printers = []
    for name in sections:
        scenes = (args.scenes or defaults.get(name, "")).split(",")
        rows, printer = run_section(name, device, scenes)
        report["sections"][name] = rows
        printers.append((printer, rows))
        # written after every section, so a run cut short keeps what it measured
        (out / "bench.json").write_text(json.dumps(report, indent=1, default=float))
        print(f"[{name} done]", flush=True)
    print(f"\n{report['device']}, commit {commit}, {report['date']}")
    for printer, rows in printers:
        printer(rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
