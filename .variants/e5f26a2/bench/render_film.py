"""Render the procedural Cornell box on one device and save the film (float32 RGBA, bottom row first)
as .npy, so CPU and GPU images of the same seed can be compared across machines.

    python3 -m bench.render_film --device cuda --out film_cuda.npy
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from native.device import describe
from native.render.renderer import Renderer
from native.scene.procedural import cornell_box


def main(argv=None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--device", default="auto")
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    r = Renderer(args.device)
    r.update(cornell_box(args.size, args.size, args.samples))
    t0 = time.perf_counter()
    r.render()
    seconds = time.perf_counter() - t0
    np.save(args.out, r.image())
    print(f"{args.size}x{args.size} x {args.samples} spp on {describe(r.device)}: {seconds:.3f} s -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
