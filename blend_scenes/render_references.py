"""Converged Cycles references of ``materials.SCENES`` (CPU, no denoising, the light-path settings of
``materials.configure_cycles``), stored small as half-float EXR beside the tests that read them, with the
samples and seconds each took in ``references.json``.

    .venv/bin/python blend_scenes/render_references.py [--samples 4096] [--scenes rough_metal,coat]

The same command with ``--engine LANTERN`` renders Lantern's converged images for the converged-against-
converged table (BENCHMARKS.md) into out/converged/.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import bpy

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from blend_scenes import materials  # noqa: E402

REFERENCE_DIR = ROOT / "tests" / "addon" / "references"


def render(name: str, engine: str, samples: int, seed: int, path: Path) -> float:
    scene = materials.build(name)
    if engine == "CYCLES":
        materials.configure_cycles(scene, samples, seed)
    else:
        materials.configure_lantern(scene, samples, seed)
    settings = scene.render.image_settings
    settings.file_format, settings.color_depth, settings.exr_codec = "OPEN_EXR", "16" if engine == "CYCLES" else "32", "ZIP"
    settings.color_mode = "RGB"
    scene.render.filepath = str(path)
    start = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    return time.perf_counter() - start


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=4096)
    parser.add_argument("--scenes", default=",".join(materials.SCENES))
    parser.add_argument("--engine", default="CYCLES", choices=("CYCLES", "LANTERN"))
    parser.add_argument("--seed", type=int, default=1234)
    args = parser.parse_args(argv)
    if args.engine == "LANTERN":
        import addon

        addon.register()
    out = REFERENCE_DIR if args.engine == "CYCLES" else ROOT / "out" / "converged"
    out.mkdir(parents=True, exist_ok=True)
    index_path = out / "references.json"
    index = json.loads(index_path.read_text()) if index_path.exists() else {}
    for name in args.scenes.split(","):
        seconds = render(name, args.engine, args.samples, args.seed, out / f"{name}.exr")
        index[name] = {"engine": args.engine, "samples": args.samples, "seconds": round(seconds, 2),
                       "seed": args.seed, "blender": bpy.app.version_string}
        index_path.write_text(json.dumps(index, indent=1, sort_keys=True))
        print(f"{name}: {args.samples} samples in {seconds:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:] if "--" not in sys.argv else sys.argv[sys.argv.index("--") + 1:]))
