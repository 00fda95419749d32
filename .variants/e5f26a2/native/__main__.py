"""Render a saved scene without Blender: ``python -m native render scene.npz -o out.exr``."""

from __future__ import annotations

import argparse
import sys
import time

from .device import describe
from .errors import SceneError
from .imageio import write_image
from .render.renderer import Renderer
from .scene import load_scene


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m native", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    render = sub.add_parser("render", help="render a .npz scene file to an image")
    render.add_argument("scene")
    render.add_argument("-o", "--output", required=True, help=".exr (linear) or .png (sRGB)")
    render.add_argument("--samples", type=int)
    render.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    args = parser.parse_args(argv)
    scene = load_scene(args.scene)
    if args.samples:
        scene.settings.samples = args.samples
    renderer = Renderer(args.device)
    try:
        stats = renderer.update(scene)
    except SceneError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    report = renderer.render()
    write_image(args.output, renderer.image())
    print(f"{stats.triangles} triangles, BVH {stats.bvh_seconds * 1e3:.1f} ms, {report.samples} samples, "
          f"{time.perf_counter() - t0:.2f} s on {describe(renderer.device)} -> {args.output}")
    renderer.release()
    return 0


if __name__ == "__main__":
    sys.exit(main())
