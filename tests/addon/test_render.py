"""Lantern through the add-on against Cycles (CPU, no denoising) on the Cornell box, judged by noise
statistics; and a 20-frame animation that must not grow memory frame over frame.

Thresholds come from the noise, not from tuning. Both renderers are unbiased, so with two seeds each,
per-pixel variances are estimated from the seed pairs: relMSE(ours, Cycles) must stay within the
noise-only expectation (the mean of both renderers' seed-pair relMSE, which estimates
(var_ours + var_cycles) / (mu^2 + eps)) plus 25%, the spread of a mean over 4,096 heavy-tailed pixels;
8x8-pixel block means must differ by less than 4 standard errors (Sidak-corrected for 64 blocks at
alpha 0.01: |z| < 3.4) in all but two blocks; mean FLIP likewise within 25% of the seed-pair FLIP.
On failure the images are written to out/test_cycles/ as EXR.
"""

from __future__ import annotations

import resource
from pathlib import Path

import numpy as np

from native.imageio import read_image, write_image

from .conftest import bpy, final_session, use_lantern

SIZE, SAMPLES = 64, 64
RELMSE_EPSILON = 0.01
NOISE_MARGIN = 1.25
BLOCK, Z_LIMIT, BLOCKS_ALLOWED_OUT = 8, 3.4, 2
OUT = Path(__file__).resolve().parents[2] / "out" / "test_cycles"


def relmse(a, b):
    return float(np.mean((a - b) ** 2 / (b * b + RELMSE_EPSILON)))


def render_to_array(scene, engine: str, seed: int, path: Path) -> np.ndarray:
    scene.render.engine = engine
    scene.lantern.seed = seed
    scene.cycles.seed = seed
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return read_image(path)[..., :3]


def configure_cycles(scene):
    c = scene.cycles
    c.device, c.samples, c.use_denoising, c.use_adaptive_sampling = "CPU", SAMPLES, False, False
    c.max_bounces = c.diffuse_bounces = 8
    c.glossy_bounces = c.transmission_bounces = c.volume_bounces = c.transparent_max_bounces = 8
    c.sample_clamp_direct = c.sample_clamp_indirect = 0.0
    c.light_sampling_threshold = 0.0
    c.filter_width = 1.5
    c.use_animated_seed = False


def block_means(x):
    h, w = x.shape[0] // BLOCK, x.shape[1] // BLOCK
    return x[:h * BLOCK, :w * BLOCK].reshape(h, BLOCK, w, BLOCK, -1).mean(axis=(1, 3))


def test_cornell_box_matches_cycles(lantern_addon, tmp_path):
    from blend_scenes.scenes import build_cornell
    import flip_evaluator

    scene = build_cornell(SIZE, SIZE, SAMPLES)
    use_lantern(scene, SIZE, SIZE, SAMPLES)
    lantern = scene.lantern  # the light paths Cycles gets below: 8 bounces of every kind, no clamps
    lantern.max_bounces = lantern.diffuse_bounces = lantern.glossy_bounces = 8
    lantern.transmission_bounces = lantern.transparent_bounces = 8
    lantern.clamp_direct = lantern.clamp_indirect = 0.0
    lantern.filter_width = 1.5
    configure_cycles(scene)
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    ours = [render_to_array(scene, "LANTERN", s, tmp_path / f"lantern{s}.exr") for s in (0, 1)]
    cycles = [render_to_array(scene, "CYCLES", s, tmp_path / f"cycles{s}.exr") for s in (0, 1)]

    noise_relmse = 0.5 * (relmse(ours[0], ours[1]) + relmse(cycles[0], cycles[1]))
    observed_relmse = relmse(ours[0], cycles[0])
    var_ours = block_means((ours[0] - ours[1]) ** 2 / 2) / BLOCK ** 2
    var_cycles = block_means((cycles[0] - cycles[1]) ** 2 / 2) / BLOCK ** 2
    z = (block_means(ours[0]) - block_means(cycles[0])) / np.sqrt(var_ours + var_cycles + 1e-12)
    blocks_out = int((np.abs(z) > Z_LIMIT).any(axis=-1).sum())
    flip = lambda a, b: flip_evaluator.evaluate(b, a, "HDR", applyMagma=False)[1]
    noise_flip = 0.5 * (flip(ours[0], ours[1]) + flip(cycles[0], cycles[1]))
    observed_flip = flip(ours[0], cycles[0])
    summary = (f"relMSE {observed_relmse:.4f} vs noise {noise_relmse:.4f}; FLIP {observed_flip:.4f} vs noise "
               f"{noise_flip:.4f}; {blocks_out} of {z.shape[0] * z.shape[1]} blocks beyond |z|>{Z_LIMIT}; "
               f"means {ours[0].mean():.4f} vs {cycles[0].mean():.4f}")
    print(summary)
    ok = (observed_relmse <= NOISE_MARGIN * noise_relmse and observed_flip <= NOISE_MARGIN * noise_flip
          and blocks_out <= BLOCKS_ALLOWED_OUT)
    if not ok:
        for name, img in (("lantern", ours[0]), ("cycles", cycles[0]), ("error", np.abs(ours[0] - cycles[0]))):
            write_image(OUT / f"{name}.exr", np.concatenate([img[::-1], np.ones_like(img[..., :1])], -1))
    assert ok, summary


def rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def test_twenty_frame_animation_reuses_work_and_keeps_memory_flat(lantern_addon):
    from blend_scenes.scenes import build_demo

    scene = build_demo(frames=20, width=24, height=24, samples=1)
    use_lantern(scene, 24, 24, 1)
    from native.render.update_policy import PROBE_FRAMES

    rss, device, refits, probes = [], [], 0, 0
    for frame in range(1, 21):
        scene.frame_set(frame)
        bpy.ops.render.render()
        session = final_session(scene)
        stats = session.renderer.last_stats
        if frame > 1:
            assert "obj:Sphere" in stats.refit + stats.built and "data:walls.0" in stats.unchanged, stats
            refits += len(stats.refit)
            probes += sum(d.probe for d in stats.decisions)
        rss.append(rss_mib())
        device.append(session.renderer.device_bytes)
    # Refit every frame but the policy's probes (one rebuild after PROBE_FRAMES refits, then rarer).
    assert probes <= 19 // PROBE_FRAMES and refits + probes >= 19, (refits, probes)
    assert len(set(device[1:])) == 1, f"device memory changed across frames: {device}"
    growth = rss[-1] - rss[4]
    assert growth < 40.0, f"host memory grew {growth:.1f} MiB from frame 5 to 20: {np.round(rss, 1)}"


def test_each_bvh_builder_renders_and_a_new_choice_rebuilds(lantern_addon, tmp_path):
    """Every builder the render settings offer renders the demo frame, with the same seed, to the same image
    (the rays meet the same triangles whatever the tree; only ties at shared edges may differ); switching
    the setting builds the scene's BVHs afresh with the new builder (a new session), not the old trees."""
    from addon.properties import BVH_BUILDER_NAMES
    from blend_scenes.scenes import build_demo

    scene = build_demo(frames=1, width=24, height=24, samples=4)
    use_lantern(scene, 24, 24, 4)
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    images = {}
    for choice, name in BVH_BUILDER_NAMES.items():
        scene.lantern.bvh_builder = choice
        images[choice] = render_to_array(scene, "LANTERN", 3, tmp_path / f"{choice}.exr")
        session = final_session(scene)
        assert session.renderer.pool.builder == name
        assert session.renderer.last_stats.built, f"{choice}: the BVHs were not rebuilt"
    reference = images["HLBVH2"]
    for choice, image in images.items():
        assert np.abs(image - reference).mean() <= 1e-3 * np.abs(reference).mean(), choice


def test_a_gpu_cache_budget_below_the_scene_pages_static_meshes_and_renders_the_same_frame(lantern_addon, tmp_path):
    """The demo frame and an 82K-triangle sphere under a GPU Cache Budget below their trees: the sphere goes
    through the page cache, the frame renders (their instances baked into world space: the same image up to
    float rounding), and the session reports the cache's work."""
    from blend_scenes.scenes import build_demo
    from native.render.paged_layer import tree_bytes

    scene = build_demo(frames=1, width=24, height=24, samples=4)
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=6, radius=0.3, location=(-0.4, -0.3, 0.4))  # 82K triangles
    use_lantern(scene, 24, 24, 4)
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    resident = render_to_array(scene, "LANTERN", 3, tmp_path / "resident.exr")
    renderer = final_session(scene).renderer
    assert renderer.layer is None and not renderer.last_stats.paged
    trees = sum(tree_bytes(m.triangle_count) for m in renderer.scene.meshes)
    scene.lantern.gpu_cache_budget = 0.7 * trees / 2**20
    paged = render_to_array(scene, "LANTERN", 3, tmp_path / "paged.exr")
    renderer = final_session(scene).renderer
    assert renderer.last_stats.paged and renderer.layer is not None
    assert renderer.last_paging is not None and renderer.last_paging.pages_uploaded > 0
    assert np.abs(paged - resident).mean() <= 0.02 * np.abs(resident).mean()
