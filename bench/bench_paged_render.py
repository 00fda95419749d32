"""Path tracing through the GPU cache (issue 22's goal table): a generated scene of ``--triangles`` (one static
mesh), 1 sample a pixel, 3 bounces, sun and sky, rendered with every tree resident and then
with cache budgets from 100% down to 0.5% of its paged size, same run. Per budget: seconds of a warm pass
(the second; the first fills the cache), page rounds, pages and MB moved per pass, the page hit rate, and the
image's difference from the resident render (relMSE; 0 when the paged hits are the resident ones).

    .venv/bin/python -m bench.bench_paged_render [--scene terrain|field] [--triangles 1000000] [--width 256]
        [--height 192] [--device cpu]

The two scenes are the two ends of what a view needs of a scene: ``terrain``, a rough height field seen from
above, every triangle of it in view (a pass touches every page); ``field``, boulders of 250K triangles each on a
plain, seen from the ground among them (the nearer hide most of the rest and every boulder's far side, as the
reference work's airliner hides its inside): a pass needs a small part of the pages.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

BUDGETS = (1.0, 0.5, 0.1, 0.02, 0.005)
HOST_TO_DEVICE_GBS = 46.0  # pinned, the H100 machine (issue 22): what the moved bytes cost there


BOULDER_TRIANGLES = 250_000


def boulder_rows(triangles: int) -> int:
    """k: the field's k x k boulders of about BOULDER_TRIANGLES each."""
    return max(1, int(np.ceil(np.sqrt(triangles / BOULDER_TRIANGLES))))


def boulder_field(triangles: int) -> tuple[np.ndarray, np.ndarray]:
    """k x k boulders (displaced, stretched, turned copies of one UV sphere) on a jittered grid with a spacing of
    10, on a ground of two triangles: at least ``triangles`` triangles, deterministic."""
    from native.scene.procedural import uv_sphere

    k = boulder_rows(triangles)
    segments = int(np.ceil(np.sqrt(max(triangles - 2, 1) / (k * k))))
    base, base_tris = uv_sphere(max(segments // 2, 3), segments)
    rng = np.random.default_rng(11)
    positions, tris, vertices = [], [], 0
    for i in range(k * k):
        phase = rng.uniform(0.0, 2.0 * np.pi, 3)
        bumps = 1.0 + 0.18 * np.sin(3.0 * base[:, 0] + phase[0]) * np.sin(4.0 * base[:, 1] + phase[1]) \
            * np.sin(5.0 * base[:, 2] + phase[2])
        scale = rng.uniform(2.0, 4.2) * np.array([1.0, rng.uniform(0.6, 1.0), rng.uniform(0.5, 0.9)])
        angle = rng.uniform(0.0, 2.0 * np.pi)
        c, s_ = np.cos(angle), np.sin(angle)
        turn = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        centre = np.array([(i % k - (k - 1) / 2) * 10.0 + rng.uniform(-2.5, 2.5),
                           (i // k - (k - 1) / 2) * 10.0 + rng.uniform(-2.5, 2.5), 0.0])
        p = (base * bumps[:, None] * scale) @ turn.T + centre
        p[:, 2] += scale[2] * 0.6
        tris.append(base_tris.astype(np.int64) + vertices)
        positions.append(p.astype(np.float32))
        vertices += len(p)
    half = 5.0 * k + 10.0
    ground = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], np.float32)
    tris.append(np.array([[0, 1, 2], [0, 2, 3]]) + vertices)
    positions.append(ground)
    return np.concatenate(positions), np.concatenate(tris).astype(np.uint32)


def sunlit_scene(key: str, positions, triangles, color, eye, target, lens_mm: float, width: int, height: int):
    """One static mesh of one diffuse material under a sun and a sky, 1 sample a pixel, 3 bounces."""
    from native.scene import Camera, Light, LightType, Material, MeshArrays, RenderSettings, SceneArrays
    from native.scene.procedural import look_at

    mesh = MeshArrays(key, positions, triangles, np.zeros(len(triangles), np.int32))
    camera = Camera(to_world=look_at(eye, target), lens_mm=lens_mm)
    sun = Light("sun", LightType.SUN, (3.0, 2.9, 2.7), direction=(0.4, 0.5, -0.75), angle=0.02)
    settings = RenderSettings(width=width, height=height, samples=1, max_bounces=3, filter_width=1.5)
    return SceneArrays([mesh], np.zeros(1, np.int32), np.eye(4, dtype=np.float32)[None, :3],
                       [Material(key, color)], [sun], camera, (0.3, 0.4, 0.6), settings)


def field_scene(triangles: int, width: int, height: int):
    p, t = boulder_field(triangles)
    k = boulder_rows(triangles)
    return sunlit_scene("field", p, t, (0.5, 0.45, 0.4), (3.0, -5.0 * k - 9.0, 3.5), (0.0, 0.0, 1.5), 28.0, width,
                        height)


def terrain_scene(triangles: int, width: int, height: int):
    from native.scene.procedural import displaced_grid

    p, t = displaced_grid(int(np.sqrt(triangles / 2)) + 1, seed=7)
    p = (p * np.array([50.0, 50.0, 40.0], np.float32)).astype(np.float32)
    return sunlit_scene("terrain", p, t, (0.6, 0.55, 0.5), (0.0, -60.0, 35.0), (0.0, 0.0, 0.0), 35.0, width, height)


SCENES = {"terrain": terrain_scene, "field": field_scene}


def relmse(image: np.ndarray, reference: np.ndarray) -> float:
    return float(((image - reference) ** 2 / (reference ** 2 + 0.01)).mean())


def warm_pass(r, camera, repeats: int = 1) -> float:
    """Seconds of a warm pass (after one that fills the cache): the least of ``repeats`` (a GPU's passes of a
    few milliseconds spread by 10-30% from pass to pass)."""
    import warp as wp

    r.set_camera(camera)
    r.render(samples=1)  # the first pass fills the cache
    best = float("inf")
    for _ in range(repeats):
        r.set_camera(camera)
        wp.synchronize_device(r.device)
        start = time.perf_counter()
        r.render(samples=1)
        wp.synchronize_device(r.device)
        best = min(best, time.perf_counter() - start)
    return best


def profiled_pass(r, camera) -> dict:
    """One more pass with the paged tracer's round profile on (``PagedTracer.profile``: the device synchronized
    after each part of a round, so its total runs above the warm pass): seconds a part, the pass's own."""
    import warp as wp

    r.set_camera(camera)
    r.layer.tracer.profile = profile = {}
    wp.synchronize_device(r.device)
    start = time.perf_counter()
    r.render(samples=1)
    wp.synchronize_device(r.device)
    profile["pass"] = time.perf_counter() - start
    r.layer.tracer.profile = None
    return profile


def run(triangles: int, width: int, height: int, page_kb: int, device: str, budgets=BUDGETS,
        quantize: bool = True, defers=(None,), save=lambda result: None, scene_name: str = "terrain",
        profile: bool = False, repeats: int = 1) -> dict:
    """The table's rows; ``save(result)`` after each, so a run cut short keeps the rows it finished.
    ``profile``: each row also gets a profiled pass (``profiled_pass``)."""
    from native.render.paged_layer import MIN_CACHE_PAGES, minimum_cache_bytes, tree_bytes
    from native.render.renderer import Renderer

    scene = SCENES[scene_name](triangles, width, height)
    r = Renderer(device)
    r.page_bytes = page_kb * 1024
    r.update(scene)
    resident_s = warm_pass(r, scene.camera, repeats)
    resident = r.image()[..., :3].astype(np.float64)
    # the noise floor the paged images' difference is judged against: the resident render with the next seed
    scene.settings = dataclasses.replace(scene.settings, seed=scene.settings.seed + 1)
    for m in scene.meshes:
        m.change = m.change.__class__.UNCHANGED
    r.update(scene)
    warm_pass(r, scene.camera)
    noise_relmse = relmse(r.image()[..., :3].astype(np.float64), resident)
    scene.settings = dataclasses.replace(scene.settings, seed=scene.settings.seed - 1)
    for m in scene.meshes:
        m.change = m.change.__class__.ADDED
    result = {"scene": scene_name, "triangles": scene.meshes[0].triangle_count, "pixels": width * height, "page_kb": page_kb,
              "device": str(r.device), "resident_trees_mb": tree_bytes(scene.meshes[0].triangle_count) / 2**20,
              "resident_s": resident_s, "noise_relmse": noise_relmse, "budgets": []}
    print(f"  resident: {resident_s:.3f} s a pass; another seed's resident image: relMSE {noise_relmse:.2g}",
          flush=True)
    save(result)
    r.release()
    r = Renderer(device)
    r.page_bytes = page_kb * 1024
    r.quantize_pages = quantize
    result["quantized"] = quantize
    for share in budgets:
        if r.layer is None:  # the first budget builds the pages; the others resize the cache over them
            scene.settings = dataclasses.replace(scene.settings, gpu_cache_budget_mb=(
                tree_bytes(scene.meshes[0].triangle_count) - 1) / 2**20)
            start = time.perf_counter()
            r.update(scene)
            result["page_build_s"] = time.perf_counter() - start
            print(f"  layer (tree and pages) built in {result['page_build_s']:.1f} s", flush=True)
            paged = r.layer.paged
            result.update(pages=paged.page_count, paged_mb=paged.paged_bytes / 2**20, top_mb=paged.top_bytes / 2**20,
                          bytes_per_triangle=paged.bytes_per_triangle())
        # (a cache keeps at least MIN_CACHE_PAGES slots: a share below that gets the minimum, its row says so)
        slots = max(MIN_CACHE_PAGES, int(round(share * paged.page_count)))
        budget = max(paged.top_bytes + slots * paged.page_words * 4,  # (the renderer's floor for it, too)
                     minimum_cache_bytes(scene.meshes[0].triangle_count, paged.page_words * 4, paged.top_bytes))
        scene.settings = dataclasses.replace(scene.settings, gpu_cache_budget_mb=budget / 2**20)
        for m in scene.meshes:
            m.change = m.change.__class__.UNCHANGED
        r.update(scene)
        for defer in defers:  # (None: the tracer's own DEFER_PAGES)
            if defer is not None:
                r.layer.tracer.defer_pages = defer
            seconds = warm_pass(r, scene.camera, repeats)
            stats = r.last_paging
            image = r.image()[..., :3].astype(np.float64)
            row = {"share": share, "cache_share": r.layer.cache.slot_count / paged.page_count,
                   "slots": r.layer.cache.slot_count, "defer": r.layer.tracer.defer_pages, "warm_s": seconds,
                   "slowdown": seconds / resident_s, "repeats": repeats, "rounds": stats.rounds, "pages_moved": stats.pages_uploaded,
                   "mb_moved": stats.bytes_uploaded / 2**20,
                   "transfer_s_at_46gbs": stats.bytes_uploaded / (HOST_TO_DEVICE_GBS * 1e9), "hit_rate": stats.hit_rate,
                   "relmse_to_resident": relmse(image, resident)}
            if profile:
                row["profile_s"] = profiled_pass(r, scene.camera)
                print("    profile: " + ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in row["profile_s"].items()),
                      flush=True)
            result["budgets"].append(row)
            save(result)
            print(f"  {100 * share:g}% defer {row['defer']}: {row['slots']} slots, {seconds:.3f} s "
                  f"({row['slowdown']:.2f}x), {row['rounds']} rounds, {row['pages_moved']} pages "
                  f"({row['mb_moved']:.1f} MB), hit rate {row['hit_rate']:.3f}, relMSE "
                  f"{row['relmse_to_resident']:.2g}", flush=True)
    r.release()
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="terrain", choices=sorted(SCENES))
    ap.add_argument("--triangles", type=int, default=1_000_000)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--page-kb", type=int, default=16)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--budgets", type=float, nargs="+", default=list(BUDGETS), help="shares of the paged size")
    ap.add_argument("--pages", default="quantized", choices=["quantized", "float", "both"])
    ap.add_argument("--defer", type=int, nargs="+", default=[None],
                    help="absent pages a ray sets aside before it parks (ooc/trace.py), each in the same run")
    ap.add_argument("--profile", action="store_true", help="a profiled pass a row: the seconds of each part of "
                    "the paged rounds (the device synchronized after each)")
    ap.add_argument("--repeats", type=int, default=1, help="warm passes a row (and for the resident render): "
                    "the least is its time")
    ap.add_argument("--out", default="out/bench")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for kind in (["float", "quantized"] if args.pages == "both" else [args.pages]):
        print(f"{kind} pages:", flush=True)
        path = out / f"paged_render_{args.scene}{'' if kind == 'quantized' else '_float'}.json"
        run(args.triangles, args.width, args.height, args.page_kb, args.device, args.budgets,
            quantize=kind == "quantized", defers=args.defer, scene_name=args.scene, profile=args.profile,
            repeats=args.repeats,
            save=lambda result: path.write_text(json.dumps(result, indent=1)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
