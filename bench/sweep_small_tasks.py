"""Build time and SAH cost against the grid-SAH hand-over size (``small_task_refs``: nodes of at most that
many references are finished by one thread each), for HLBVH2 (its top levels over clusters, in one block and
by the level loop) and grid SAH itself, same card, same run.

    python3 -m bench.sweep_small_tasks --device cuda --scenes dragon,grid12m --sizes 4,8,16,32 --builders hlbvh2,grid_sah

Prints a table last; writes sweep_small_tasks.json under --out.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def knob_module(knob: str):
    """The grid-SAH module that reads ``knob`` (since session 14 split across ``grid_levels``,
    ``grid_small_nodes`` and ``grid_one_block``; older versions, run from ``.variants``, kept every knob in
    ``grid_sah``). Raises for a knob none of them has: setting it would change nothing."""
    import importlib

    for name in ("grid_levels", "grid_small_nodes", "grid_one_block", "grid_sah"):
        try:
            module = importlib.import_module(f"native.bvh.{name}")
        except ImportError:
            continue
        if hasattr(module, knob):
            return module
    raise AttributeError(f"no grid-SAH module has the knob {knob}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--scenes", default="dragon,grid12m")
    parser.add_argument("--sizes", default="4,8,16,32")
    parser.add_argument("--builders", default="hlbvh2,grid_sah")
    parser.add_argument("--small-threads", default="",
                        help="grid_sah only: also time the one-thread builder's launch with these threads per SM "
                             "(SMALL_BUILDER_THREADS_PER_SM), e.g. 64,128,256,512,2048")
    parser.add_argument("--one-block-sizes", default="",
                        help="also time grid SAH over this many random boxes as one block and by the level loop, "
                             "e.g. 2048,8192,32768 (where grid_sah.ONE_BLOCK_AUTO_REFS should lie)")
    parser.add_argument("--one-block-threads", default="",
                        help="hlbvh2 only: also time it with its one-block top levels launched as a block of "
                             "this many threads (ONE_BLOCK_THREADS), e.g. 256,512,1024")
    parser.add_argument("--cluster-bits", default="",
                        help="hlbvh2 only: also time it with clusters of this many Morton bits (the paper's 15), "
                             "top levels in one block and by the level loop, e.g. 9,11,13,15")
    parser.add_argument("--sorted-node-refs", default="",
                        help="also time each builder with small nodes of at most this many references swept "
                             "sorted instead of binned (SORTED_NODE_REFS, 0: bins), e.g. 0,4,8")
    parser.add_argument("--parallel-axes", default="",
                        help="hlbvh2 only: also time it with the one block sweeping each node's axes in three "
                             "threads or in one (PARALLEL_AXIS_SWEEPS), e.g. 0,1,0,1")
    parser.add_argument("--bin-run-refs", default="",
                        help="grid_sah only: also time it with the level loop binning this many consecutive "
                             "references a thread, runs in one bin added at once (BIN_RUN_REFS, 1: one "
                             "reference a thread), e.g. 1,8,1,8")
    parser.add_argument("--partition-run-refs", default="",
                        help="grid_sah only: also time it with the level loop moving this many consecutive "
                             "references a thread into their children, one reservation a run "
                             "(PARTITION_RUN_REFS, 1: one reference a thread), e.g. 1,8,1,8")
    parser.add_argument("--bin-copies", default="",
                        help="grid_sah only: also time it with the level loop's references binned into up to this "
                             "many copies of each level's bins, merged before the splits (BIN_COPIES, "
                             "1: none), e.g. 1,16,64,256,1")
    parser.add_argument("--one-block-pairs", default="",
                        help="hlbvh2 only: also time it with the one block binning two references a thread at a "
                             "time or one (ONE_BLOCK_BIN_PAIRS), e.g. 0,1,0,1")
    parser.add_argument("--one-block-direct-bins", default="",
                        help="hlbvh2 only: also time it with the one block's bin adds each thread's own or "
                             "warp-aggregated (ONE_BLOCK_DIRECT_BINS), e.g. 0,1,0,1")
    parser.add_argument("--direct-bins", default="",
                        help="grid_sah only: also time it with the level loop's bin adds each thread's own "
                             "(LEVEL_DIRECT_BINS), without and with BIN_COPIES 64, e.g. 0,1,0,1")
    parser.add_argument("--fitted-small-scratch", default="",
                        help="also time each builder with its small nodes built with scratch fitted to sorted "
                             "sweeps or the general one (FITTED_SMALL_SCRATCH), e.g. 0,1,0,1")
    parser.add_argument("--out", default="out/bench")
    args = parser.parse_args()
    import numpy as np
    import warp as wp

    wp.config.quiet = True
    from bench.bench_bvh import SCENES, timed
    from native.bvh import sah_cost, triangle_bounds
    from native.bvh.grid_sah import build_grid_sah
    from native.bvh.hlbvh2 import build_hlbvh2
    import native.bvh.grid_sah as grid_sah

    builds = {"hlbvh2": build_hlbvh2, "grid_sah": build_grid_sah}

    device = wp.get_device(args.device)
    rows = []

    def record(row: dict) -> None:
        """Each row printed as it comes, so a run cut by its timeout still reports what it measured."""
        rows.append(row)
        print(f"{row['scene']} | {row['builder']} | {row['small_task_refs']} | {row['build_ms']:.2f} | "
              f"{row['sah']:.1f}", flush=True)

    def time_and_cost(build, knobs: dict | None = None) -> tuple[float, float]:
        """Build ms and SAH of ``build()``, with each knob of ``knobs`` set meanwhile in its module."""
        knobs = knobs or {}
        defaults = {knob: getattr(knob_module(knob), knob) for knob in knobs}
        for knob, value in knobs.items():
            setattr(knob_module(knob), knob, value)
        try:
            return 1e3 * timed(build, device), sah_cost(build().to_host())
        finally:
            for knob, value in defaults.items():
                setattr(knob_module(knob), knob, value)

    flag = lambda v: bool(int(v))
    grid_refs, cluster_refs = grid_sah.GRID_SMALL_TASK_REFS, grid_sah.CLUSTER_SMALL_TASK_REFS
    # One grid_sah knob swept over an option's values: (values, parse, knob, builder (None: each of
    # --builders), row label of a value, the row's small_task_refs).
    knob_sweeps = [
        (args.sorted_node_refs, int, "SORTED_NODE_REFS", None,
         lambda v: f"small nodes of <= {v} refs swept sorted", -1),
        (args.bin_run_refs, int, "BIN_RUN_REFS", "grid_sah", lambda v: f"{v} references a binning thread",
         grid_refs),
        (args.partition_run_refs, int, "PARTITION_RUN_REFS", "grid_sah",
         lambda v: f"{v} references a partition thread", grid_refs),
        (args.bin_copies, int, "BIN_COPIES", "grid_sah", lambda v: f"up to {v} copies of the bins", grid_refs),
        (args.fitted_small_scratch, flag, "FITTED_SMALL_SCRATCH", None,
         lambda v: "small-node scratch " + ("fitted" if v else "general"), -1),
        (args.one_block_pairs, flag, "ONE_BLOCK_BIN_PAIRS", "hlbvh2",
         lambda v: "top levels binned " + ("in pairs" if v else "one by one"), cluster_refs),
        (args.one_block_direct_bins, flag, "ONE_BLOCK_DIRECT_BINS", "hlbvh2",
         lambda v: "top-level bin adds " + ("direct" if v else "aggregated"), cluster_refs),
        (args.parallel_axes, flag, "PARALLEL_AXIS_SWEEPS", "hlbvh2",
         lambda v: "top-level axes swept " + ("in parallel" if v else "in turn"), cluster_refs),
    ]

    for scene in args.scenes.split(","):
        positions, triangles = SCENES[scene]()
        lo, hi = triangle_bounds(wp.array(positions, dtype=wp.vec3, device=device),
                                 wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device))
        for builder in args.builders.split(","):
            build = builds[builder]
            variants = [(builder, {})]
            if builder == "hlbvh2":  # its top levels in one block, and by the level loop over the whole GPU
                variants.append(("hlbvh2, top levels by the level loop", {"top_levels": "level_loop"}))
            for name, options in variants:
                for size in (int(s) for s in args.sizes.split(",")):
                    ms, sah = time_and_cost(lambda: build(lo, hi, small_task_refs=size, **options))
                    record({"scene": scene, "builder": name, "small_task_refs": size, "build_ms": ms,
                            "sah": sah})

        for text, parse, knob, only, label, refs in knob_sweeps:
            for value in (parse(v) for v in text.split(",") if v):
                for builder in [only] if only else args.builders.split(","):
                    ms, sah = time_and_cost(lambda: builds[builder](lo, hi), {knob: value})
                    record({"scene": scene, "builder": f"{builder}, {label(value)}", "small_task_refs": refs,
                            "build_ms": ms, "sah": sah})
        for direct in (flag(v) for v in args.direct_bins.split(",") if v):
            for copies in (1, 64):
                ms, sah = time_and_cost(lambda: build_grid_sah(lo, hi),
                                        {"LEVEL_DIRECT_BINS": direct, "BIN_COPIES": copies})
                record({"scene": scene, "builder": "grid_sah, bin adds " + ("direct" if direct else "aggregated")
                        + f", up to {copies} copies", "small_task_refs": grid_refs, "build_ms": ms, "sah": sah})
        for bits in (int(b) for b in args.cluster_bits.split(",") if b):
            for top_levels in ("one_block", "level_loop"):
                options = {"cluster_bits": bits, "top_levels": top_levels}
                ms = 1e3 * timed(lambda: build_hlbvh2(lo, hi, **options), device)
                report = []
                sah = sah_cost(build_hlbvh2(lo, hi, report=report, **options).to_host())
                record({"scene": scene, "builder": f"hlbvh2, {bits}-bit clusters ({report[0].clusters}), "
                        f"top levels {top_levels.replace('_', ' ')}", "small_task_refs": grid_sah.CLUSTER_SMALL_TASK_REFS,
                        "build_ms": ms, "sah": sah})
        if "hlbvh2" in args.builders.split(","):
            for threads in (int(s) for s in args.one_block_threads.split(",") if s):
                try:  # a block wider than the kernel's registers allow fails to launch: recorded, not fatal
                    ms, sah = time_and_cost(lambda: build_hlbvh2(lo, hi), {"ONE_BLOCK_THREADS": threads})
                except Exception as error:
                    ms, sah = float("nan"), float("nan")
                    print(f"hlbvh2 with a {threads}-thread top-level block: {error}", flush=True)
                record({"scene": scene, "builder": f"hlbvh2, top levels in a block of {threads}",
                        "small_task_refs": grid_sah.CLUSTER_SMALL_TASK_REFS, "build_ms": ms, "sah": sah})
        if "grid_sah" in args.builders.split(","):

            for per_sm in (int(s) for s in args.small_threads.split(",") if s):
                ms, _ = time_and_cost(lambda: build_grid_sah(lo, hi), {"SMALL_BUILDER_THREADS_PER_SM": per_sm})
                record({"scene": scene, "builder": f"grid_sah, {per_sm} small-builder threads/SM",
                        "small_task_refs": grid_sah.GRID_SMALL_TASK_REFS, "build_ms": ms, "sah": float("nan")})
    from native.bvh.grid_sah import grid_sah_hierarchy

    rng = np.random.default_rng(5)
    for n in (int(v) for v in args.one_block_sizes.split(",") if v):
        centers = rng.random((n, 3)).astype(np.float32)
        lo = wp.array(centers - 0.001, dtype=wp.vec3, device=device)
        hi = wp.array(centers + 0.001, dtype=wp.vec3, device=device)
        for one_block in (True, False):
            ms = 1e3 * timed(lambda: grid_sah_hierarchy(lo, hi, one_block=one_block), device)
            record({"scene": f"{n} random boxes", "builder": "grid_sah " + ("one block" if one_block else
                                                                                  "level loop"),
                         "small_task_refs": 32, "build_ms": ms, "sah": float("nan")})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep_small_tasks.json").write_text(json.dumps(rows, indent=1))
    print("scene | builder | small_task_refs | build ms | SAH")  # the whole table again, last
    for r in rows:
        print(f"{r['scene']} | {r['builder']} | {r['small_task_refs']} | {r['build_ms']:.2f} | {r['sah']:.1f}")


if __name__ == "__main__":
    main()
