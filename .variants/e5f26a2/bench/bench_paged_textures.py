"""Textures through the GPU cache (issue 22's texture step): a gallery floor of k x k slabs, each with its own
base color, roughness and normal map of ``--size`` texels, seen from a standing eye across it (the near
slabs magnified, the far ones minified to their small MIP levels), under a sun and a sky; 1 sample a pixel,
3 bounces. Rendered with every tile resident, then with texture cache budgets from 100% down to 2% of the
tiles, same run. Per budget: seconds of a warm pass (the second) and of the cold one that fills the cache,
the shading rounds that waited on tiles and the tiles and MB moved in each, and whether the image is the
resident one (it must be, bit for bit).

    .venv/bin/python -m bench.bench_paged_textures [--rows 4] [--size 1024] [--width 256] [--height 192]
        [--device cpu]

On a machine without OpenImageIO (the GPU machine) the MIP chains are made by numpy (a 2 x 2 box filter, what
maketx does for these power-of-two images): the cache's work does not depend on who filtered the levels.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

BUDGETS = (1.0, 0.5, 0.1, 0.02)
HOST_TO_DEVICE_GBS = 46.0  # pinned, the H100 machine (issue 22): what the moved bytes cost there


def gallery_scene(rows: int, size: int, width: int, height: int):
    """k x k slabs of 2 m, each its own material of three ``size`` textures (color, roughness, normal map)."""
    from native.scene import (Camera, Closure, Light, LightType, Material, MeshArrays, RenderSettings, SceneArrays,
                              Texture, TextureInput)
    from native.scene.procedural import look_at, noise_texture, quad

    meshes, materials, textures = [], [], []
    for i in range(rows * rows):
        x, y = (i % rows - rows / 2) * 2.0, (i // rows) * 2.0
        p, t = quad(np.array([x, y, 0.0]), np.array([1.96, 0.0, 0.0]), np.array([0.0, 1.96, 0.0]))
        uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)[t]
        tangents = np.tile(np.array([1, 0, 0, 1], np.float32), (2, 3, 1))
        meshes.append(MeshArrays(f"slab{i}", p, t, np.full(2, i, np.int32), corner_uvs=uv, corner_tangents=tangents))
        normal = noise_texture(size, 3 * i + 2, 3) * np.array([0.5, 0.5, 0.0], np.float32) + \
            np.array([0.25, 0.25, 1.0], np.float32)
        first = len(textures)
        textures += [Texture(f"color{i}", pixels=noise_texture(size, 3 * i), colorspace="sRGB", alpha_mode="none"),
                     Texture(f"rough{i}", pixels=noise_texture(size, 3 * i + 1), colorspace="Non-Color",
                             alpha_mode="none"),
                     Texture(f"normal{i}", pixels=np.clip(normal, 0, 1), colorspace="Non-Color", alpha_mode="none")]
        materials.append(Material(f"slab{i}", closures=[Closure(textures={
            "base_color": TextureInput(first), "roughness": TextureInput(first + 1, "r"),
            "normal": TextureInput(first + 2, "rgb", (1.0, 1.0, 1.0))})]))
    eye = (0.0, -1.5, 1.7)
    camera = Camera(to_world=look_at(eye, (0.0, rows * 1.2, 0.0)), lens_mm=30.0)
    sun = Light("sun", LightType.SUN, (3.0, 2.9, 2.7), direction=(0.4, 0.5, -0.75), angle=0.02)
    settings = RenderSettings(width=width, height=height, samples=1, max_bounces=3, filter_width=1.5)
    n = len(meshes)
    return SceneArrays(meshes, np.arange(n, dtype=np.int32), np.repeat(np.eye(4, dtype=np.float32)[None, :3], n, 0),
                       materials, [sun], camera, (0.3, 0.4, 0.6), settings, textures=textures)


def numpy_chains_without_oiio() -> bool:
    """Where OpenImageIO is absent, MIP chains from a numpy box filter (module docstring); True if so."""
    try:
        import OpenImageIO  # noqa: F401
        return False
    except ImportError:
        pass
    import native.texture.scene_textures as scene_textures
    from native.texture.mip_cache import MipChain

    def box_chain(name, colorspace="sRGB", path=None, pixels=None, alpha_mode="straight"):
        rgb = np.ascontiguousarray(pixels[::-1, :, :3], np.float32)
        if colorspace.lower() == "srgb":
            rgb = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
        level = np.concatenate([rgb, np.ones(rgb.shape[:2] + (1,), np.float32)], axis=2)  # (alpha "none")
        levels = [level.astype(np.float16)]
        while level.shape[0] > 1 or level.shape[1] > 1:
            level = 0.25 * (level[0::2, 0::2] + level[1::2, 0::2] + level[0::2, 1::2] + level[1::2, 1::2])
            levels.append(level.astype(np.float16))
        return MipChain(name, levels)

    scene_textures.load_mip_chain = box_chain
    return True


def two_passes(r, camera):
    """(seconds of the first pass, which fills the cache, and its texture stats; seconds of the second)."""
    import warp as wp

    times, first = [], None
    for _ in range(2):
        r.set_camera(camera)
        wp.synchronize_device(r.device)
        start = time.perf_counter()
        r.render(samples=1)
        wp.synchronize_device(r.device)
        times.append(time.perf_counter() - start)
        first = r.last_texture_paging if first is None else first
    return times[0], first, times[1]


def run(rows: int, size: int, width: int, height: int, device: str, budgets=BUDGETS, save=lambda result: None,
        side: int | None = None):
    from native.ooc.texture_cache import MIN_TEXTURE_SLOTS
    from native.render.budget import scene_tree_bytes
    from native.render.renderer import Renderer

    numpy_chains = numpy_chains_without_oiio()
    scene = gallery_scene(rows, size, width, height)
    r = Renderer(device)
    if side:
        r.texture_tile_side = side
    start = time.perf_counter()
    r.update(scene)
    load_s = time.perf_counter() - start
    tiled = r._textures.tiled
    _, _, resident_s = two_passes(r, scene.camera)
    resident = r.image()
    result = {"rows": rows, "size": size, "textures": len(scene.textures), "pixels": width * height,
              "device": str(r.device), "numpy_chains": numpy_chains, "tiles": tiled.page_count,
              "tile_kb": tiled.tile_bytes // 1024, "tiled_mb": tiled.nbytes / 2**20, "load_s": load_s,
              "resident_s": resident_s, "budgets": []}
    print(f"  {len(scene.textures)} textures, {tiled.page_count} tiles ({tiled.nbytes / 2**20:.0f} MB), loaded in "
          f"{load_s:.1f} s; resident: {resident_s:.3f} s a pass", flush=True)
    save(result)
    trees = scene_tree_bytes(scene)
    for share in budgets:
        slots = int(round(share * tiled.page_count))
        if slots < MIN_TEXTURE_SLOTS:
            print(f"  {100 * share:g}%: {slots} slots, below the cache's minimum of {MIN_TEXTURE_SLOTS}", flush=True)
            continue
        budget = trees + slots * tiled.tile_bytes
        scene.settings = dataclasses.replace(scene.settings, gpu_cache_budget_mb=budget / 2**20)
        for m in scene.meshes:
            m.change = m.change.__class__.UNCHANGED
        r.update(scene)
        cold_s, cold, seconds = two_passes(r, scene.camera)
        stats = r.last_texture_paging
        cache = r._textures.cache
        image = r.image()
        row = {"share": share, "slots": cache.cache.slot_count, "streaming": cache.streaming, "warm_s": seconds,
               "slowdown": seconds / resident_s, "rounds": stats.rounds if stats else 0,
               "tiles_moved": stats.tiles_uploaded if stats else 0,
               "mb_moved": stats.bytes_uploaded / 2**20 if stats else 0.0,
               "transfer_s_at_46gbs": stats.bytes_uploaded / (HOST_TO_DEVICE_GBS * 1e9) if stats else 0.0,
               "resident_tiles": cache.cache.resident, "bit_exact": bool(np.array_equal(image, resident)),
               "cold_s": cold_s, "cold_rounds": cold.rounds if cold else 0,
               "cold_tiles_moved": cold.tiles_uploaded if cold else 0}
        result["budgets"].append(row)
        save(result)
        print(f"  {100 * share:g}%: {row['slots']} slots, warm {seconds:.3f} s ({row['slowdown']:.2f}x), "
              f"{row['rounds']} rounds, {row['tiles_moved']} tiles ({row['mb_moved']:.1f} MB); cold {cold_s:.3f} s, "
              f"{row['cold_rounds']} rounds, {row['cold_tiles_moved']} tiles; {row['resident_tiles']} resident, "
              f"bit-exact {row['bit_exact']}", flush=True)
    r.release()
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rows", type=int, default=4)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--budgets", type=float, nargs="+", default=list(BUDGETS), help="shares of the tiles")
    ap.add_argument("--side", type=int, default=None, help="texels a tile's side (default the renderer's)")
    ap.add_argument("--out", default="out/bench")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "paged_textures.json"
    save = lambda result: path.write_text(json.dumps(result, indent=1))
    run(args.rows, args.size, args.width, args.height, args.device, args.budgets, save, args.side)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
