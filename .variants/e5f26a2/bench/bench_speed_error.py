"""Speed against error: relMSE and mean FLIP against wall-clock seconds, Lantern against Cycles (and Mitsuba 3
where a scene translates exactly), every engine on this machine's CPU in one run.

    .venv/bin/python bench/bench_speed_error.py [--seconds 12] [--scenes a,b] [--engines CYCLES,LANTERN,MITSUBA]
    .venv/bin/python bench/bench_speed_error.py --table    # BENCHMARKS.md's table, from that JSON
    .venv/bin/python bench/plot_speed_error.py             # the PNG beside BENCHMARKS.md, from that JSON

Scenes: every reference scene of ``blend_scenes/materials.py`` (against its Cycles reference in
tests/addon/references, 4096 samples), the diffuse dragon the issue names (48K triangles, 3 bounces, white
world, 128x96) and the demo's first frame at half size, whose Cycles references this script renders once into
out/bench/references/ (``--reference-samples``).

Each engine renders each scene at 1, 2, 4, ... samples until one render passes ``--seconds``; a render's time
is the wall clock of the whole F12 (``bpy.ops.render.render``: export, BVH, kernels, film; Mitsuba: scene load
plus ``mi.render``), after one untimed warm-up render so that compiled kernels are cached as on any second F12.
Error at a time T is interpolated in log-log between the measured renders; T beyond the last one follows the
power law of the last three (flagged ``extrapolated`` in the JSON and starred in the table; FLIP is only
interpolated). Samples per second: the least-squares slope of seconds against samples.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import bpy
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from blend_scenes import materials  # noqa: E402
from native.imageio import read_image  # noqa: E402

EPSILON = 0.01  # relMSE's guard against division by black pixels, as bench_converged
TIMES = (1.0, 10.0, 60.0)
OUT = ROOT / "out" / "bench"


def diffuse_dragon():
    """The issue's new-user comparison: the 48K-triangle Stanford dragon, diffuse, under a white world."""
    import gzip

    from blend_scenes.showcase import shared_scenes

    path = shared_scenes() / "dragon_vrip_res3.ply.gz"
    if not path.exists():
        return None
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    with tempfile.TemporaryDirectory() as folder:
        plain = Path(folder) / "dragon.ply"
        plain.write_bytes(gzip.decompress(path.read_bytes()))
        bpy.ops.wm.ply_import(filepath=str(plain))
    dragon = bpy.context.selected_objects[0]
    bpy.context.view_layer.objects.active = dragon
    bpy.ops.object.shade_smooth()
    dragon.data.materials.append(materials._diffuse("clay", (0.8, 0.8, 0.8)))
    from mathutils import Vector

    bpy.context.view_layer.update()
    corners = [dragon.matrix_world @ Vector(c) for c in dragon.bound_box]
    centre = sum(corners, Vector()) / 8.0
    size = max((max(c[i] for c in corners) - min(c[i] for c in corners)) for i in range(3))
    materials.aimed_camera(scene, centre + Vector((0.2 * size, -1.4 * size, 0.35 * size)), centre, lens=40.0)
    materials.constant_world(scene, (1.0, 1.0, 1.0))
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 128, 96, 100
    scene.view_settings.view_transform = "Standard"
    return scene


def demo_frame():
    from blend_scenes.showcase import build_showcase

    scene, _ = build_showcase(frames=8, width=240, height=135)
    scene.frame_set(1)
    return scene


EXTRA = {"diffuse_dragon": (diffuse_dragon, 3), "demo": (demo_frame, None)}


def build(name: str):
    """(scene, max bounces override or None); scene None when its assets are absent."""
    if name in EXTRA:
        builder, bounces = EXTRA[name]
        return builder(), bounces
    return materials.build(name), None


# The references are Cycles' renders with seed 1234 (render_references.py): a curve of Cycles renders with that
# seed would share the reference's first samples, and its error would read low.
CURVE_SEED = 9001


def configure(scene, engine: str, samples: int, bounces: int | None, seed: int = CURVE_SEED) -> None:
    if engine == "CYCLES":
        materials.configure_cycles(scene, samples, seed)
        if bounces is not None:
            c = scene.cycles
            c.max_bounces = c.diffuse_bounces = c.glossy_bounces = c.transmission_bounces = bounces
    else:
        materials.configure_lantern(scene, samples, seed)
        if bounces is not None:
            s = scene.lantern
            s.max_bounces = s.diffuse_bounces = s.glossy_bounces = s.transmission_bounces = bounces


def render_bpy(scene, path: Path) -> tuple[float, np.ndarray]:
    settings = scene.render.image_settings
    settings.file_format, settings.color_depth, settings.exr_codec, settings.color_mode = "OPEN_EXR", "32", "ZIP", "RGB"
    scene.render.filepath = str(path)
    start = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    seconds = time.perf_counter() - start
    return seconds, read_image(path)[..., :3].astype(np.float64)


def reference(name: str, samples: int) -> np.ndarray | None:
    stored = ROOT / "tests" / "addon" / "references" / f"{name}.exr"
    if name not in EXTRA:
        return read_image(stored)[..., :3].astype(np.float64)
    path = OUT / "references" / f"{name}.exr"
    if not path.exists():
        scene, bounces = build(name)
        if scene is None:
            return None
        path.parent.mkdir(parents=True, exist_ok=True)
        configure(scene, "CYCLES", samples, bounces, seed=1234)
        seconds, _ = render_bpy(scene, path)
        print(f"  {name}: Cycles reference, {samples} samples in {seconds:.0f} s", flush=True)
    return read_image(path)[..., :3].astype(np.float64)


def errors(image: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    import flip_evaluator

    relmse = float(((image - ref) ** 2 / (ref ** 2 + EPSILON)).mean())
    flip = float(flip_evaluator.evaluate(ref.astype(np.float32), image.astype(np.float32), "HDR",
                                         applyMagma=False)[1])
    return relmse, flip


def curve(render_at, ref: np.ndarray, seconds_limit: float, max_samples: int) -> list:
    """[(samples, seconds, relMSE, FLIP)] at doubling sample counts until a render passes ``seconds_limit``."""
    render_at(1)  # warm-up: kernels compiled and cached, as on a second F12
    points, samples = [], 1
    while samples <= max_samples:
        seconds, image = render_at(samples)
        points.append((samples, seconds, *errors(image, ref)))
        if seconds > seconds_limit:
            break
        samples *= 2
    return points


def bpy_curve(name: str, engine: str, ref, seconds_limit: float, max_samples: int, folder: Path):
    scene, bounces = build(name)

    def render_at(samples: int):
        configure(scene, engine, samples, bounces)
        return render_bpy(scene, folder / f"{name}_{engine}_{samples}.exr")

    return curve(render_at, ref, seconds_limit, max_samples)


def mitsuba_curve(name: str, ref, seconds_limit: float, max_samples: int, folder: Path,
                  export: Path | None = None):
    """Mitsuba's points, or the reason the scene does not translate. ``export``: also save the scene arrays and
    the reference there for the GPU machine's anchor (``gpu_speed_anchor.py``)."""
    import mitsuba as mi

    from addon.export_scene import ExportCache, ExportMessages, export_depsgraph, render_settings
    from bench.mitsuba_scene import Untranslatable, to_mitsuba

    mi.set_variant("scalar_rgb")
    scene, bounces = build(name)
    configure(scene, "LANTERN", 1, bounces)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    arrays = export_depsgraph(depsgraph, ExportCache(), render_settings(scene, scene.lantern), ExportMessages())
    try:
        description = to_mitsuba(arrays, folder / f"{name}_mitsuba")
    except Untranslatable as reason:
        return str(reason)
    if export is not None:
        from native.scene.io import save_scene

        export.mkdir(parents=True, exist_ok=True)
        save_scene(arrays, export / f"{name}.npz")
        np.save(export / f"{name}_reference.npy", ref.astype(np.float32))

    def render_at(samples: int):
        start = time.perf_counter()
        loaded = mi.load_dict(description)
        image = mi.render(loaded, spp=samples, seed=samples)
        pixels = np.array(image, dtype=np.float64)[..., :3]
        return time.perf_counter() - start, pixels

    return curve(render_at, ref, seconds_limit, max_samples)


def fit(points: list) -> dict:
    """Samples per second and the fixed cost of a render: least squares of seconds = overhead + samples / rate."""
    spp = np.array([p[0] for p in points], np.float64)
    seconds = np.array([p[1] for p in points], np.float64)
    if len(points) >= 2:
        slope, overhead = np.polyfit(spp, seconds, 1)
    else:
        slope, overhead = seconds[0] / spp[0], 0.0
    return {"rate": float(1.0 / max(slope, 1e-12)), "overhead": float(max(overhead, 0.0))}


def at_time(points: list, t: float) -> dict:
    """relMSE and FLIP at wall-clock ``t``: interpolated in log-log between the measured renders; past the
    last one, relMSE follows the power law of the last three (flagged ``extrapolated``), FLIP is left out."""
    seconds = np.log([p[1] for p in points])
    relmse = np.log([max(p[2], 1e-30) for p in points])
    flip = np.log([max(p[3], 1e-30) for p in points])
    x = np.log(t)
    if x < seconds[0]:
        return {"relmse": None, "flip": None, "extrapolated": False}
    if x <= seconds[-1]:
        return {"relmse": float(np.exp(np.interp(x, seconds, relmse))),
                "flip": float(np.exp(np.interp(x, seconds, flip))), "extrapolated": False}
    tail = slice(-3, None) if len(points) >= 3 else slice(None)
    slope = np.polyfit(seconds[tail], relmse[tail], 1)[0] if len(points) >= 2 else -1.0
    return {"relmse": float(np.exp(relmse[-1] + slope * (x - seconds[-1]))), "flip": None, "extrapolated": True}


def commit() -> str:
    try:
        return subprocess.check_output(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True).strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=12.0, help="stop an engine's doubling past this render")
    parser.add_argument("--max-samples", type=int, default=65536)
    parser.add_argument("--scenes", default=",".join([*materials.SCENES, *EXTRA]))
    parser.add_argument("--engines", default="CYCLES,LANTERN,MITSUBA")
    parser.add_argument("--reference-samples", type=int, default=2048)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "speed_error.json")
    parser.add_argument("--export", type=Path, default=None,
                        help="save the Mitsuba-translatable scenes and references for bench/gpu_speed_anchor.py")
    parser.add_argument("--table", action="store_true", help="only print the table of --out's JSON (refitted)")
    args = parser.parse_args(argv)
    if args.table:
        results = json.loads(args.out.read_text())
        for entry in results["scenes"].values():
            for curve in entry.values():
                if isinstance(curve, dict) and "points" in curve:
                    curve["fit"] = fit(curve["points"])
                    curve["at"] = {str(t): at_time(curve["points"], t) for t in TIMES}
        print(table(results))
        return 0
    import addon

    addon.register()
    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    results.setdefault("scenes", {})
    results.update(commit=commit(), date=time.strftime("%Y-%m-%d"), seconds_limit=args.seconds,
                   machine=f"{__import__('os').cpu_count()}-core CPU ({__import__('platform').processor() or 'x86-64'})")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for name in args.scenes.split(","):
            ref = reference(name, args.reference_samples)
            if ref is None:
                print(f"{name}: assets absent, skipped", flush=True)
                continue
            entry = {}
            for engine in args.engines.split(","):
                if engine == "MITSUBA":
                    points = mitsuba_curve(name, ref, args.seconds, args.max_samples, folder, args.export)
                else:
                    points = bpy_curve(name, engine, ref, args.seconds, args.max_samples, folder)
                if isinstance(points, str):
                    entry[engine] = {"skipped": points}
                    print(f"{name} {engine}: not translated ({points})", flush=True)
                    continue
                model = fit(points)
                entry[engine] = {"points": points, "fit": model,
                                 "at": {str(t): at_time(points, t) for t in TIMES}}
                last = points[-1]
                print(f"{name} {engine}: {model['rate'] * ref.shape[0] * ref.shape[1] / 1e6:.2f} Msamples/s, "
                      f"{last[0]} spp in {last[1]:.1f} s relMSE {last[2]:.2e} FLIP {last[3]:.4f}", flush=True)
            entry["pixels"] = int(ref.shape[0] * ref.shape[1])
            results["scenes"].setdefault(name, {}).update(entry)  # engines not run this time keep their curves
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(results, indent=1))
    print(table(results))
    return 0


def _fmt(value) -> str:
    return "—" if value is None else f"{value:.1e}"


def table(results: dict) -> str:
    """BENCHMARKS.md's table: samples per second, relMSE at 1/10/60 s with the Lantern/Cycles ratio, each
    engine's longest render, FLIP at 10 s."""
    rows = ["| scene | Msamples/s L / C / M | relMSE 1 s L / C (ratio) | 10 s L / C (ratio) | 60 s L / C (ratio) "
            "| longest render L / C: spp, relMSE | FLIP 10 s L / C | Mitsuba relMSE 10 s |", "|---|---|---|---|---|---|---|---|"]
    for name, entry in results["scenes"].items():
        if "fit" not in entry.get("LANTERN", {}) or "fit" not in entry.get("CYCLES", {}):
            continue
        pixels = entry["pixels"]
        rate = [f"{entry[e]['fit']['rate'] * pixels / 1e6:.2f}" if "fit" in entry.get(e, {}) else "—"
                for e in ("LANTERN", "CYCLES", "MITSUBA")]
        cells = []
        for t in TIMES:
            ours = entry["LANTERN"]["at"][str(t)]
            theirs = entry["CYCLES"]["at"][str(t)]
            ratio = ours["relmse"] / theirs["relmse"] if ours["relmse"] and theirs["relmse"] else None
            mark = "*" if ours["extrapolated"] or theirs["extrapolated"] else ""
            cells.append(f"{_fmt(ours['relmse'])} / {_fmt(theirs['relmse'])} "
                         f"({'—' if ratio is None else f'{ratio:.2f}'}){mark}")
        longest = " / ".join(f"{entry[e]['points'][-1][0]}, {_fmt(entry[e]['points'][-1][2])}" for e in ("LANTERN", "CYCLES"))
        flip = [entry[e]["at"]["10.0"]["flip"] for e in ("LANTERN", "CYCLES")]
        flip_cell = " / ".join("—" if f is None else f"{f:.3f}" for f in flip)
        mitsuba = entry.get("MITSUBA", {})
        mitsuba_cell = _fmt(mitsuba["at"]["10.0"]["relmse"]) if "at" in mitsuba else "not translated"
        rows.append(f"| {name} | {' / '.join(rate)} | {' | '.join(cells)} | {longest} | {flip_cell} | {mitsuba_cell} |")
    return "\n".join(rows)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:] if "--" not in sys.argv else sys.argv[sys.argv.index("--") + 1:]))
