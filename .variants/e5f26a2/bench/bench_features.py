"""What the kernel specialisation (``SceneFeatures``) saves: compile time (a fresh Warp kernel cache) and
samples per second of the diffuse Cornell box rendered by its own diffuse-only kernel and by the kernel with
every feature but the environment map compiled in (the same image in expectation: the extra code never runs
for this scene's data).

    .venv/bin/python bench/bench_features.py [--device cpu] [--size 128] [--samples 32]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def one(variant: str, device: str, size: int, samples: int) -> dict:
    """Runs in a child process with a fresh kernel cache, so the first launch compiles."""
    import time

    import warp as wp

    wp.config.kernel_cache_dir = tempfile.mkdtemp(prefix="lantern-features-")
    wp.config.quiet = True
    sys.path.insert(0, str(ROOT))
    from native.integrator.materials import MaterialFeatures
    from native.integrator.pathtracer import SceneFeatures
    from native.render import renderer as renderer_module
    from native.scene.procedural import cornell_box

    scene = cornell_box(size, size, samples)
    r = renderer_module.Renderer(device, "hlbvh2")
    r.update(scene)
    if variant == "everything":
        everything = SceneFeatures(True, True, True, True, MaterialFeatures(True, True, True, True), True, False)
        r.features = lambda: everything
    t0 = time.perf_counter()
    r.render(samples=1)
    first = time.perf_counter() - t0
    times = []
    for _ in range(3):
        r.set_camera(scene.camera)
        t0 = time.perf_counter()
        r.render()
        times.append(time.perf_counter() - t0)
    best = min(times)
    return {"variant": variant, "features": str(r.features()), "first_launch_s": round(first, 2),
            "render_s": round(best, 3), "msamples_per_s": round(size * size * samples / best / 1e6, 3),
            "mean": float(r.image()[..., :3].mean())}


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--samples", type=int, default=32)
    parser.add_argument("--child", default=None)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(one(args.child, args.device, args.size, args.samples)))
        return 0
    for variant in ("specialised", "everything"):
        out = subprocess.run([sys.executable, __file__, "--child", variant, "--device", args.device, "--size",
                              str(args.size), "--samples", str(args.samples)], capture_output=True, text=True,
                             check=True).stdout.strip().splitlines()[-1]
        print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
