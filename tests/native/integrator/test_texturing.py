"""Normal maps and bump maps (``texturing``) against their closed forms on a flat surface."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from native.integrator.texturing import ClosureTextures, bumped_normal, normal_mapped, pack_closure_textures
from native.scene import Closure, Material, SceneArrays, Texture, TextureInput
from native.ooc.texture_cache import build_textures
from native.texture.device_textures import TextureBinding, Textures
from native.texture.mip_cache import load_mip_chain
from tests.conftest import devices


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LANTERN_TEXTURE_CACHE", str(tmp_path / "cache"))


@wp.kernel
def shade(ct: ClosureTextures, tex: Textures, uv: wp.array(dtype=wp.vec2), tangent: wp.vec4, dpdu: wp.vec3,
          dpdv: wp.vec3, mapped: wp.array(dtype=wp.vec3), bumped: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    n = wp.vec3(0.0, 0.0, 1.0)
    mapped[i] = normal_mapped(ct, tex, 0, uv[i], -1.0e6, n, tangent)
    bumped[i] = bumped_normal(ct, tex, 1, uv[i], -1.0e6, n, dpdu, dpdv)


def run(normal_pixels, height_pixels, strength, distance, tangent, dpdu, dpdv, uv, device):
    textures = [Texture("normal", pixels=normal_pixels, colorspace="Non-Color", alpha_mode="none"),
                Texture("height", pixels=height_pixels, colorspace="Non-Color", alpha_mode="none", extension="extend")]
    closures = [Closure(textures={"normal": TextureInput(0, "rgb", (strength,) * 3)}),
                Closure(textures={"bump": TextureInput(1, "r", (distance, 1.0, 1.0))})]
    scene = SceneArrays(materials=[Material("a", closures=closures[:1]), Material("b", closures=closures[1:])],
                        textures=textures)
    chains = [load_mip_chain(t.name, t.colorspace, pixels=t.pixels, alpha_mode=t.alpha_mode) for t in textures]
    tex = build_textures([TextureBinding(c, t.interpolation, t.extension) for c, t in zip(chains, textures)], device)
    ct = pack_closure_textures(scene, device)
    n = len(uv)
    mapped, bumped = (wp.zeros(n, dtype=wp.vec3, device=device) for _ in range(2))
    wp.launch(shade, dim=n, device=device, inputs=[ct, tex, wp.array(np.float32(uv), dtype=wp.vec2, device=device),
                                                   wp.vec4(*tangent), wp.vec3(*dpdu), wp.vec3(*dpdv), mapped, bumped])
    return mapped.numpy(), bumped.numpy()


@pytest.mark.parametrize("device", devices())
def test_normal_map_and_bump_on_a_plane(device):
    pytest.importorskip("OpenImageIO")  # its images are converted through it (absent on the GPU machine)
    # a normal map tilted towards +tangent; a height ramp h = 0.8 u across the texture
    color = np.array([0.5 + 0.5 * 0.6, 0.5, 0.5 + 0.5 * 0.8], np.float32)
    normal_pixels = np.tile(color, (4, 4, 1))
    ramp = (np.arange(64) + 0.5) / 64 * 0.8
    height_pixels = np.tile(ramp[None, :, None], (8, 1, 3)).astype(np.float32)
    tangent = (0.0, 1.0, 0.0, -1.0)  # tangent +Y, bitangent sign -1: B = -(N x T) = +X
    dpdu, dpdv = (2.0, 0.0, 0.0), (0.0, 3.0, 0.0)  # u runs along +X over 2 m, v along +Y over 3 m
    uv = [(0.3, 0.5), (0.6, 0.2)]
    for strength in (1.0, 0.5):
        mapped, bumped = run(normal_pixels, height_pixels, strength, 0.5, tangent, dpdu, dpdv, uv, device)
        c = np.array([0.6 * strength, 0.0, 1.0 + (0.8 - 1.0) * min(strength, 1.0)])
        expected = c[0] * np.array([0.0, 1.0, 0.0]) + c[2] * np.array([0.0, 0.0, 1.0])
        assert np.allclose(mapped, expected / np.linalg.norm(expected), atol=2e-3)
    # dh/du = 0.8 (float16 texels), grad u = x / 2 m: N' = normalize(N - distance x 0.4 x)
    expected = np.array([-0.5 * 0.4, 0.0, 1.0])
    assert np.allclose(bumped, expected / np.linalg.norm(expected), atol=5e-3)
