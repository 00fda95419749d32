"""``python3 build.py farm scene.blend --frames 1-240 [--scheduler tcp://host:8786] [--workers N] [--device GPU|CPU]``:
export the .blend's frames into Lantern scene files (headless Blender, once per frame, through the ``exporter``
build.py passes), then render them on Dask (a LocalCluster here without ``--scheduler``) into
``out/farm/<name>/frames``. Without Blender (``python -m native.farm <folder of scene files> ...``, the GPU
machines) it renders an exported folder. Re-running renders only the frames not on disk. Every failure is one
clear line; finished frames are kept."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def parse_frames(text: str | None) -> tuple[int | None, int | None]:
    if text is None:
        return None, None
    first, _, last = text.partition("-")
    try:
        return int(first), int(last or first)
    except ValueError:
        raise SystemExit(f"farm: --frames wants FIRST-LAST (e.g. 1-240), not '{text}'") from None


def main(argv: list[str], root: Path, blender=None) -> int:
    """``blender`` (build.py's, where bpy is installed): ``export_frames(blend, folder, first, last,
    scene_path)``, ``blend_range(blend, first, last)`` and the chunk task ``render_blend_chunk``."""
    ap = argparse.ArgumentParser(prog="build.py farm", description=__doc__.split("\n\n")[0])
    ap.add_argument("blend", help="a .blend, or a folder of exported scene files (frame_00001.npz, ...)")
    ap.add_argument("--frames")
    ap.add_argument("--scheduler", help="an existing Dask scheduler (one worker a GPU); default: a LocalCluster")
    ap.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes")
    ap.add_argument("--device", default="CPU", choices=("GPU", "CPU"))
    ap.add_argument("--out", help="default: out/farm/<blend name>")
    ap.add_argument("--feed", default="files", choices=("files", "blender"),
                    help="files: export every frame once here, workers render the scene files without Blender; "
                         "blender: each worker opens the .blend in headless Blender and exports as it renders")
    args = ap.parse_args(argv)
    blend = Path(args.blend).resolve()
    out = Path(args.out) if args.out else root / "out" / "farm" / blend.stem
    first, last = parse_frames(args.frames)
    try:
        from .chunk import scene_path
        from .run import render_farm

        if blend.is_dir():
            scenes = blend
            if first is None:
                raise ValueError(f"{blend}: give --frames for a folder of scene files")
        elif blender is None:
            raise ValueError(f"{blend}: exporting a .blend needs Blender (bpy): run 'python3 build.py farm' where "
                             f"it is installed, or pass a folder of exported scene files")
        elif args.feed == "blender":
            scenes = blend
            first, last = blender.blend_range(blend, first, last)
        else:
            scenes = out / "scenes"
            first, last, warnings = blender.export_frames(blend, scenes, first, last, scene_path)
            for line in warnings:
                print(f"farm: {line}")
        report = render_farm(str(scenes), str(out / "frames"), first, last, workers=args.workers,
                             scheduler=args.scheduler, device="cuda" if args.device == "GPU" else "cpu",
                             task=blender.render_blend_chunk if args.feed == "blender" and blender else None,
                             on_start=lambda link: print(f"farm: Dask dashboard {link}", flush=True))
    except (FileNotFoundError, ValueError, OSError, TimeoutError) as e:
        print(f"farm: {e}", file=sys.stderr)
        return 2
    except RuntimeError as e:  # a chunk that failed on every try (e.g. --device GPU on a worker without one)
        print(f"farm: a chunk failed on every try: {e}", file=sys.stderr)
        return 1
    print(f"farm: {len(report.frames)} frames rendered, {len(report.skipped)} already on disk, chunks of "
          f"{report.chunk or '-'}, {report.seconds:.1f} s -> {out / 'frames'}")
    return 0
