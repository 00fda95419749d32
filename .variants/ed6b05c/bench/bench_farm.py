"""Farm scaling on this machine (issue 24): a 24-frame animation (the Cornell box, its block turning, a rippling
sheet; 128x128, 16 samples) rendered by one process (one renderer, every frame: the anchor), then on a
LocalCluster of 1 and 2 worker processes in chunks from the cost model, same run; every farm frame compared with
the single process's.

    .venv/bin/python -m bench.bench_farm [--frames 24] [--size 128] [--workers 1 2]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def export(folder: Path, frames: int, size: int) -> None:
    from native.farm.chunk import scene_path
    from native.scene import MeshArrays, save_scene
    from native.scene.procedural import cornell_box, displaced_grid

    p, t = displaced_grid(64, seed=1)
    folder.mkdir(parents=True, exist_ok=True)
    for frame in range(1, frames + 1):
        scene = cornell_box(size, size, 16)
        sheet = p.copy()
        sheet[:, 2] = 0.05 + 0.04 * np.sin(4.0 * sheet[:, 0] + 0.7 * frame)
        sheet[:, :2] *= 0.6
        turn = np.eye(4)
        c, s = np.cos(0.1 * frame), np.sin(0.1 * frame)
        turn[:2, :2] = [[c, -s], [s, c]]
        transforms = np.array(scene.instance_to_world, np.float64)
        transforms[2] = (turn @ np.vstack([transforms[2], [0, 0, 0, 1]]))[:3]
        n = len(scene.meshes)
        scene = scene.replace(
            meshes=list(scene.meshes) + [MeshArrays("sheet", sheet.astype(np.float32), t, np.zeros(len(t), np.int32))],
            instance_to_world=np.concatenate([transforms, np.eye(4)[None, :3]]).astype(np.float32),
            instance_mesh=np.concatenate([scene.instance_mesh, [n]]).astype(np.int32))
        save_scene(scene, scene_path(folder, frame))


def main(argv=None) -> int:
    from native.farm.chunk import image_path, render_chunk
    from native.farm.run import render_farm
    from native.imageio import read_image

    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", default="out/bench")
    args = ap.parse_args(argv)
    root = Path(tempfile.mkdtemp(prefix="lantern-farm-"))
    export(root / "scenes", args.frames, args.size)
    start = time.perf_counter()
    render_chunk(str(root / "scenes"), str(root / "single"), 1, args.frames)
    single = time.perf_counter() - start
    rows = [{"workers": "one process", "seconds": single, "frames_per_s": args.frames / single}]
    print(f"  one process: {single:.1f} s", flush=True)
    for workers in args.workers:
        out = root / f"farm{workers}"
        report = render_farm(str(root / "scenes"), str(out), 1, args.frames, workers=workers, progress=False)
        same = all(np.array_equal(read_image(str(image_path(out, f))), read_image(str(image_path(root / "single", f))))
                   for f in range(1, args.frames + 1))
        rows.append({"workers": workers, "seconds": report.seconds, "chunk": report.chunk,
                     "frames_per_s": args.frames / report.seconds, "speedup": single / report.seconds,
                     "identical_to_one_process": same})
        print(f"  {workers} workers: {report.seconds:.1f} s (chunks of {report.chunk}), "
              f"{single / report.seconds:.2f}x one process, identical {same}", flush=True)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "farm.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
