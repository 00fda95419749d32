"""The environment map (``world``): Cycles' equirectangular convention, its importance sampling against the
pdf it reports and against float64 quadrature of the map, and a render lit by it against the closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

from native.integrator.world import World, build_world, direction_to_uv, world_pdf, world_radiance, world_sample
from native.render.renderer import Renderer
from native.scene import Camera, CameraType, Material, MeshArrays, RenderSettings, SceneArrays, Texture, WorldMap
from native.scene.procedural import look_at, quad
from native.ooc.texture_cache import build_textures
from native.texture.device_textures import TextureBinding, Textures
from native.texture.mip_cache import load_mip_chain
from tests.conftest import devices

N = 1 << 17


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LANTERN_TEXTURE_CACHE", str(tmp_path / "cache"))


def hot_spot_map(width=64, height=32) -> np.ndarray:
    """A dim sky with a small bright sun at (u, v) = (0.3, 0.75): float32 [H, W, 3], rows bottom-up."""
    v = (np.arange(height) + 0.5) / height
    u = (np.arange(width) + 0.5) / width
    uu, vv = np.meshgrid(u, v)
    sky = np.stack([0.2 + 0.3 * vv, 0.3 + 0.2 * vv, 0.5 + 0.4 * vv], axis=-1)
    sun = np.exp(-((uu - 0.3) ** 2 + (vv - 0.75) ** 2) / (2 * 0.02 ** 2)) * 60.0
    return (sky + sun[..., None] * np.array([1.0, 0.9, 0.7])).astype(np.float32)


def texel_directions(chain_level: np.ndarray):
    """Each texel centre's direction and solid angle, Cycles' convention (rows top-down)."""
    h, w = chain_level.shape[:2]
    v = 1.0 - (np.arange(h) + 0.5) / h
    u = (np.arange(w) + 0.5) / w
    uu, vv = np.meshgrid(u, v)
    phi = math.pi - 2 * math.pi * uu
    theta = math.pi * (1 - vv)
    d = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1)
    solid_angle = (2 * math.pi / w) * (math.pi / h) * np.sin(theta)
    return d, solid_angle


@wp.kernel
def uv_of(d: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec2)):
    i = wp.tid()
    out[i] = direction_to_uv(d[i])


def test_equirectangular_convention_is_cycles():
    """u = 0.5 looks down +X, u = 0.25 down +Y (u grows clockwise seen from above), v = 1 is the zenith."""
    d = wp.array(np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, -1, 0]], np.float32), dtype=wp.vec3, device="cpu")
    out = wp.zeros(4, dtype=wp.vec2, device="cpu")
    wp.launch(uv_of, dim=4, inputs=[d, out], device="cpu")
    uv = out.numpy()
    assert np.allclose(uv[[0, 1, 3]], [[0.5, 0.5], [0.25, 0.5], [0.75, 0.5]], atol=1e-6)
    assert uv[2, 1] == pytest.approx(1.0)


@wp.kernel
def sample_world(w: World, t: Textures, seed: int, by_map: wp.array(dtype=wp.vec3), pdf_gap: wp.array(dtype=float),
                 uniform: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    state = wp.rand_init(seed, i)
    d, radiance, pdf = world_sample(w, t, wp.randf(state), wp.randf(state))
    if pdf > 0.0:
        by_map[i] = radiance / pdf
        pdf_gap[i] = wp.abs(world_pdf(w, d) / pdf - 1.0)
    z = 1.0 - 2.0 * wp.randf(state)
    r = wp.sqrt(wp.max(0.0, 1.0 - z * z))
    phi = 2.0 * wp.pi * wp.randf(state)
    uniform[i] = world_radiance(w, t, wp.vec3(r * wp.cos(phi), r * wp.sin(phi), z)) * (4.0 * wp.pi)


@pytest.mark.parametrize("device", devices())
def test_importance_sampling_integrates_the_map(device):
    pytest.importorskip("OpenImageIO")  # its images are converted through it (absent on the GPU machine)
    chain = load_mip_chain("sky", "Linear Rec.709", pixels=hot_spot_map(), alpha_mode="none")
    t = build_textures([TextureBinding(chain, "linear", "repeat")], device)
    rotation = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    w = build_world((1.0, 1.0, 1.0), device, chain, 0, rotation)
    by_map, uniform = (wp.zeros(N, dtype=wp.vec3, device=device) for _ in range(2))
    pdf_gap = wp.zeros(N, dtype=float, device=device)
    wp.launch(sample_world, dim=N, device=device, inputs=[w, t, 5, by_map, pdf_gap, uniform])
    level = chain.levels[0].astype(np.float64)[..., :3]
    _, solid_angle = texel_directions(level)
    expected = (level * solid_angle[..., None]).sum(axis=(0, 1))  # bilinear lookups keep the mean
    a, b = by_map.numpy().astype(np.float64), uniform.numpy().astype(np.float64)
    assert np.quantile(pdf_gap.numpy(), 0.999) < 1e-3
    se_a, se_b = a.std(axis=0) / math.sqrt(N), b.std(axis=0) / math.sqrt(N)
    assert np.all(np.abs(a.mean(axis=0) - expected) < 4 * se_a + 5e-3 * expected)
    assert np.all(np.abs(b.mean(axis=0) - expected) < 4 * se_b + 5e-3 * expected)
    assert se_a.max() < 0.3 * se_b.max()  # and the map's distribution is what makes it converge


@pytest.mark.parametrize("device", devices())
def test_plane_under_the_map_matches_its_irradiance(device):
    """A diffuse infinite plane (albedo a, no bounces) lit by the map: L = a / pi x E, E the map's cosine-
    weighted integral over the upper hemisphere, from float64 quadrature."""
    pytest.importorskip("OpenImageIO")  # its images are converted through it (absent on the GPU machine)
    pixels = hot_spot_map()
    albedo = 0.5
    p, tri = quad(np.array([-1000.0, -1000.0, 0.0]), np.array([2000.0, 0.0, 0.0]), np.array([0.0, 2000.0, 0.0]))
    camera = Camera(to_world=look_at((0.0, 0.0, 5.0), (0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0)),
                    type=CameraType.ORTHOGRAPHIC, ortho_scale=2.0)
    scene = SceneArrays([MeshArrays("ground", p, tri, np.zeros(2, np.int32))], np.zeros(1, np.int32),
                        np.eye(4, dtype=np.float32)[None, :3], [Material("grey", (albedo,) * 3)], [], camera,
                        (0, 0, 0), RenderSettings(16, 16, 256, max_bounces=0, filter_width=0.01),
                        textures=[Texture("sky", pixels=pixels, colorspace="Linear Rec.709", alpha_mode="none")],
                        world_map=WorldMap(0, (1.0, 1.0, 1.0)))
    r = Renderer(device)
    r.update(scene)
    r.render()
    image = r.image()[..., :3].astype(np.float64)
    level = load_mip_chain("sky", "Linear Rec.709", pixels=pixels, alpha_mode="none").levels[0]
    d, solid_angle = texel_directions(level)
    cos = np.maximum(d[..., 2], 0.0)
    irradiance = (level.astype(np.float64)[..., :3] * (cos * solid_angle)[..., None]).sum(axis=(0, 1))
    pixels_seen = image.reshape(-1, 3)
    se = pixels_seen.std(axis=0) / math.sqrt(len(pixels_seen))  # every pixel sees the same integral
    assert np.all(np.abs(pixels_seen.mean(axis=0) - albedo / math.pi * irradiance) < 4 * se + 2e-3 * irradiance)
    assert np.isfinite(image).all()


def test_a_one_pixel_map_lights_like_a_constant_world():
    pixel = np.array([[[0.4, 0.5, 0.6]]], np.float32)
    p, tri = quad(np.array([-1000.0, -1000.0, 0.0]), np.array([2000.0, 0.0, 0.0]), np.array([0.0, 2000.0, 0.0]))
    camera = Camera(to_world=look_at((0.0, 0.0, 5.0), (0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0)),
                    type=CameraType.ORTHOGRAPHIC, ortho_scale=2.0)
    base = SceneArrays([MeshArrays("ground", p, tri, np.zeros(2, np.int32))], np.zeros(1, np.int32),
                       np.eye(4, dtype=np.float32)[None, :3], [Material("grey", (0.5,) * 3)], [], camera,
                       (0.4, 0.5, 0.6), RenderSettings(8, 8, 256, max_bounces=0, filter_width=0.01))
    mapped = base.replace(textures=[Texture("tiny", pixels=pixel, colorspace="Non-Color", alpha_mode="none")],
                          world_map=WorldMap(0, (1.0, 1.0, 1.0)))
    images = []
    for scene in (base, mapped):
        r = Renderer("cpu")
        r.update(scene)
        r.render()
        images.append(r.image()[..., :3].reshape(-1, 3).astype(np.float64))
    expected = 0.5 * np.array([0.4, 0.5, 0.6])
    assert np.allclose(images[0].mean(axis=0), expected, rtol=1e-5)  # cosine sampling of a constant: exact
    se = images[1].std(axis=0) / math.sqrt(len(images[1]))
    assert np.all(np.abs(images[1].mean(axis=0) - expected) < 4 * se + 1e-3 * expected)
