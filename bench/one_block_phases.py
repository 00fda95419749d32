"""Where grid SAH's one block (HLBVH2's top levels over its clusters) spends its time, phase by phase, from
the SM's own cycle counter (``grid_one_block.ONE_BLOCK_PHASE_CYCLES``): thread 0 reads the clock after each of the
block's barriers, so each phase's cycles are the whole block's time in it, summed over the levels.

    python3 -m bench.one_block_phases --scenes dragon,grid12m --option cluster_bits=11

Also the time the host takes to queue one build against the build's wall time (host-bound when they are
close). Prints a table last (cycles and microseconds per build at --clock-mhz, the SM clock under load); writes
one_block_phases.json under --out. On the CPU backend the clock reads 0: only the level count means anything.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--scenes", default="dragon")
    parser.add_argument("--option", action="append", default=[],
                        help="name=value keyword for build_hlbvh2, e.g. cluster_bits=11 or small_task_refs=16")
    parser.add_argument("--builds", type=int, default=10)
    parser.add_argument("--clock-mhz", type=float, default=1980.0)
    parser.add_argument("--out", default="out/bench")
    args = parser.parse_args()
    import numpy as np
    import warp as wp

    wp.config.quiet = True
    import native.bvh.grid_one_block as grid_one_block
    from bench.bench_bvh import SCENES, keyword_options
    from native.bvh import triangle_bounds
    from native.bvh.hlbvh2 import build_hlbvh2

    options = keyword_options(args.option)
    device = wp.get_device(args.device)
    rows = []
    for scene in args.scenes.split(","):
        positions, triangles = SCENES[scene]()
        lo, hi = triangle_bounds(wp.array(positions, dtype=wp.vec3, device=device),
                                 wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device))
        build_hlbvh2(lo, hi, **options)  # compiled and warm before the clock counts
        cycles = wp.zeros(grid_one_block.ONE_BLOCK_PHASES, dtype=wp.int64, device=device)
        grid_one_block.ONE_BLOCK_PHASE_CYCLES = cycles
        try:
            for _ in range(args.builds):
                build_hlbvh2(lo, hi, **options)
        finally:
            grid_one_block.ONE_BLOCK_PHASE_CYCLES = None
        per_build = cycles.numpy().astype(np.float64) / args.builds
        # Host-bound or GPU-bound: the time to queue a build (return without waiting) against its wall time.
        queued, walls = [], []
        for _ in range(args.builds):
            wp.synchronize_device(device)
            t0 = time.perf_counter()
            build_hlbvh2(lo, hi, **options)
            t1 = time.perf_counter()
            wp.synchronize_device(device)
            queued.append(t1 - t0)
            walls.append(time.perf_counter() - t0)
        rows.append({"scene": scene, "options": args.option, "phase": "host: queue the build (ms, median)",
                     "per_build": 1e3 * statistics.median(queued), "us": float("nan")})
        rows.append({"scene": scene, "options": args.option, "phase": "host: the build's wall time (ms, median)",
                     "per_build": 1e3 * statistics.median(walls), "us": float("nan")})
        for phase, name in enumerate(grid_one_block.ONE_BLOCK_PHASE_NAMES):
            value = per_build[phase]
            rows.append({"scene": scene, "options": args.option, "phase": name, "per_build": value,
                         "us": value / args.clock_mhz if phase != grid_one_block.PHASE_LEVELS else float("nan")})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "one_block_phases.json").write_text(json.dumps(rows, indent=1))
    print(f"scene | phase | per build (cycles, or levels) | us at {args.clock_mhz:.0f} MHz   options: {args.option}")
    for r in rows:
        print(f"{r['scene']} | {r['phase']} | {r['per_build']:.{3 if 'host' in r['phase'] else 0}f} | {r['us']:.1f}")


if __name__ == "__main__":
    main()
