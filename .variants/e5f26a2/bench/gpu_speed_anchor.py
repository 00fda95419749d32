"""The speed anchor on the GPU machine (no Blender there): Lantern's renderer on CUDA against Mitsuba 3's
``cuda_ad_rgb`` on the scenes ``bench_speed_error.py --export`` saved (those Mitsuba renders the way Cycles
does), relMSE against their Cycles references, samples per second, same card, same run.

Here, once: ``.venv/bin/python bench/bench_speed_error.py --engines MITSUBA --export .gpu_speed`` (with its other options).
There (docs/GPU.md; Mitsuba staged by ``../shared/gpu/prepare_mitsuba.sh``'s .gpu/p3):
    PYTHONPATH=/tmp/gpu_site:/tmp/mi_site:$PWD python3 -m bench.gpu_speed_anchor --scenes .gpu_speed
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
EPSILON = 0.01


def relmse(image: np.ndarray, ref: np.ndarray) -> float:
    return float(((image - ref) ** 2 / (ref ** 2 + EPSILON)).mean())


def lantern_curve(arrays, ref, seconds_limit: float) -> list:
    from native.render.renderer import Renderer

    renderer = Renderer("cuda")
    points, samples = [], 1
    renderer.update(arrays)
    renderer.render(samples=1)  # kernels compiled and loaded
    while True:
        arrays.settings.samples = samples
        start = time.perf_counter()
        renderer.update(arrays)
        renderer.render()
        image = renderer.image()[::-1, :, :3].astype(np.float64)  # rows bottom-up, as Blender stores them
        seconds = time.perf_counter() - start
        points.append((samples, seconds, relmse(image, ref)))
        if seconds > seconds_limit or samples >= 1 << 16:
            break
        samples *= 2
    renderer.release()
    return points


def mitsuba_curve(arrays, ref, seconds_limit: float, folder: Path) -> list:
    import mitsuba as mi

    mi.set_variant("cuda_ad_rgb")
    from bench.mitsuba_scene import to_mitsuba

    description = to_mitsuba(arrays, folder)
    mi.render(mi.load_dict(description), spp=1)  # kernels compiled
    points, samples = [], 1
    while True:
        start = time.perf_counter()
        image = np.array(mi.render(mi.load_dict(description), spp=samples, seed=samples), dtype=np.float64)[..., :3]
        seconds = time.perf_counter() - start
        points.append((samples, seconds, relmse(image, ref)))
        if seconds > seconds_limit or samples >= 1 << 16:
            break
        samples *= 2
    return points


def main(argv: list[str]) -> int:
    from native.scene.io import load_scene

    parser = argparse.ArgumentParser()
    parser.add_argument("--scenes", type=Path, required=True)
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--out", type=Path, default=Path("out/gpu/speed_anchor.json"))
    args = parser.parse_args(argv)
    results = {}
    for path in sorted(args.scenes.glob("*.npz")):
        name = path.stem
        ref = np.load(args.scenes / f"{name}_reference.npy").astype(np.float64)
        entry = {"pixels": int(ref.shape[0] * ref.shape[1])}
        for engine, run in (("LANTERN", lambda a: lantern_curve(a, ref, args.seconds)),
                            ("MITSUBA", lambda a: mitsuba_curve(a, ref, args.seconds, Path("/tmp/mi_scenes") / name))):
            points = run(load_scene(path))
            entry[engine] = points
            last = points[-1]
            rate = last[0] * entry["pixels"] / last[1] / 1e6
            print(f"{name} {engine}: {last[0]} spp in {last[1]:.2f} s ({rate:.1f} Msamples/s), relMSE {last[2]:.2e}",
                  flush=True)
        results[name] = entry
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    raise SystemExit(main(sys.argv[1:]))
