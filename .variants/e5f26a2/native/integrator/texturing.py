"""Closure inputs read from image textures at a shading point: base color, roughness, metallic, alpha and
emission (``scale`` x a channel of the texture) and the Normal input through a tangent-space normal map
(Blender's Normal Map node, as Cycles' ``svm_node_normal_map`` applies it: color 2c - 1 in the frame of the
interpolated tangent, sign x (normal x tangent) and normal, strength scaling x and y, all in object space)
and a height map through a Bump node (``svm_node_set_bump``'s N' = |det| N - sign(det) x surface gradient:
here the gradient of the height through the triangle's UV parametrisation, dh/du grad(u) + dh/dv grad(v),
by finite differences a quarter texel apart; then strength mixes it with the normal it bumps).

Level of detail by ray cones (Akenine-Möller et al. 2021): a footprint of ``cone width`` world units at the
hit is ``cone width x sqrt(uv area / world area)`` in UV units. The camera's cone is a pixel narrowed by
1 / sqrt(samples per pixel), down to 1/8 of it (``render/renderer.py``, as pbrt-v4 scales its camera ray
differentials): the pixel's samples supersample it themselves, so one sample filters the whole pixel and 64
filter an eighth of it, and the image converges to the supersampled one Cycles (no filtering) makes. The width
is not divided by the cosine of the incidence angle: the lookup is filtered for the footprint's minor axis
and the samples resolve the rest, so grazing textures stay sharp. Against Cycles at 64 samples (relMSE excess
over the noise): grazing checkerboard 3.1e-5, cut-out sheet 3.6e-6; a fixed half-pixel cone (the rule before)
left 3.5e-5 and 1.1e-4 (its filter blurred the cut-out's edges).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..scene import TEXTURABLE_INPUTS, SceneArrays
from ..texture.device_textures import Textures, texture_lookup
from .surface import (CLOSURE_DIFFUSE, CLOSURE_PRINCIPLED, CLOSURE_TRANSPARENT, WEIGHT_CUTOFF, Closures, VaryingInputs,
                      constant_inputs)

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

TEX_BASE_COLOR, TEX_ROUGHNESS, TEX_METALLIC, TEX_ALPHA, TEX_EMISSION, TEX_NORMAL, TEX_BUMP = range(7)
assert TEXTURABLE_INPUTS == ("base_color", "roughness", "metallic", "alpha", "emission", "normal", "bump")
BUMP_STEP_TEXELS = 0.25  # the finite-difference step of bump heights (Cycles' default filter width is 0.1 px)
CHANNELS = {"rgb": 0, "r": 1, "g": 2, "b": 3, "a": 4, "y": 5}


@wp.struct
class ClosureTextures:
    """Per closure (rows, in ``pack_closures`` order) and texturable input (columns, TEX_*)."""

    index: wp.array2d(dtype=int)  # device texture, -1: the closure's constant
    channel: wp.array2d(dtype=int)
    scale: wp.array2d(dtype=wp.vec3)


def pack_closure_textures(scene: SceneArrays, device) -> ClosureTextures:
    rows = [c for m in scene.materials for c in m.closure_list() if c.weight > WEIGHT_CUTOFF]
    n = max(len(rows), 1)
    index = np.full((n, len(TEXTURABLE_INPUTS)), -1, np.int32)
    channel = np.zeros_like(index)
    scale = np.ones(index.shape + (3,), np.float32)
    for r, closure in enumerate(rows):
        for key, binding in closure.textures.items():
            col = TEXTURABLE_INPUTS.index(key)
            index[r, col] = binding.texture
            channel[r, col] = CHANNELS[binding.channel]
            scale[r, col] = binding.scale
    t = ClosureTextures()
    t.index = wp.array(index, dtype=int, device=device)
    t.channel = wp.array(channel, dtype=int, device=device)
    t.scale = wp.array(scale, dtype=wp.vec3, device=device)
    return t


def any_textures(scene: SceneArrays) -> bool:
    return any(c.textures for m in scene.materials for c in m.closure_list())


@wp.func
def channel_of(c: wp.vec4, channel: int) -> wp.vec3:
    if channel == 0:
        return wp.vec3(c[0], c[1], c[2])
    if channel == 4:
        return wp.vec3(c[3])
    if channel == 5:  # luminance, as Cycles converts a color into a scalar socket
        return wp.vec3(0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2])
    return wp.vec3(c[channel - 1])


@wp.func
def read_input(ct: ClosureTextures, tex: Textures, k: int, which: int, uv: wp.vec2, lod: float,
               fallback: wp.vec3) -> wp.vec3:
    t = ct.index[k, which]
    if t < 0:
        return fallback
    return wp.cw_mul(ct.scale[k, which], channel_of(texture_lookup(tex, t, uv[0], uv[1], lod), ct.channel[k, which]))


@wp.func
def textured_inputs(c: Closures, ct: ClosureTextures, tex: Textures, k: int, uv: wp.vec2, lod: float) -> VaryingInputs:
    v = constant_inputs(c, k)
    v.base_color = read_input(ct, tex, k, TEX_BASE_COLOR, uv, lod, v.base_color)
    v.roughness = read_input(ct, tex, k, TEX_ROUGHNESS, uv, lod, wp.vec3(v.roughness))[0]
    v.metallic = read_input(ct, tex, k, TEX_METALLIC, uv, lod, wp.vec3(v.metallic))[0]
    v.alpha = read_input(ct, tex, k, TEX_ALPHA, uv, lod, wp.vec3(v.alpha))[0]
    v.emission = read_input(ct, tex, k, TEX_EMISSION, uv, lod, v.emission)
    return v


@wp.func
def has_normal_map(ct: ClosureTextures, k: int) -> bool:
    return ct.index[k, TEX_NORMAL] >= 0


@wp.func
def normal_mapped(ct: ClosureTextures, tex: Textures, k: int, uv: wp.vec2, lod: float, normal_obj: wp.vec3,
                  tangent_obj: wp.vec4) -> wp.vec3:
    """The object-space normal the closure's normal map gives (unnormalised inputs, as Cycles interpolates
    them); the zero vector when the map or the frame is degenerate (the caller keeps the smooth normal)."""
    c = texture_lookup(tex, ct.index[k, TEX_NORMAL], uv[0], uv[1], lod)
    strength = ct.scale[k, TEX_NORMAL][0]
    x = (2.0 * c[0] - 1.0) * strength
    y = (2.0 * c[1] - 1.0) * strength
    z = 1.0 + ((2.0 * c[2] - 1.0) - 1.0) * wp.clamp(strength, 0.0, 1.0)
    tangent = wp.vec3(tangent_obj[0], tangent_obj[1], tangent_obj[2])
    bitangent = tangent_obj[3] * wp.cross(normal_obj, tangent)
    n = x * tangent + y * bitangent + z * normal_obj
    length = wp.length(n)
    if length <= 0.0 or not wp.isfinite(length):
        return wp.vec3(0.0)
    return n / length


@wp.func
def uv_footprint_lod(cone_width: float, uv0: wp.vec2, uv1: wp.vec2, uv2: wp.vec2, world_area: float) -> float:
    """log2 of the footprint's width in UV units (very negative: unfiltered, for degenerate UVs)."""
    e1 = uv1 - uv0
    e2 = uv2 - uv0
    uv_area = 0.5 * wp.abs(e1[0] * e2[1] - e1[1] * e2[0])
    if uv_area <= 0.0 or world_area <= 0.0 or cone_width <= 0.0:
        return -1.0e6
    return wp.log2(cone_width) + 0.5 * wp.log2(uv_area / world_area)


@wp.func
def material_transparency(c: Closures, ct: ClosureTextures, tex: Textures, material: int, uv: wp.vec2,
                          lod: float) -> wp.vec3:
    """What a shadow ray keeps passing through ``material`` at ``uv`` (``Closure.transparency`` with its
    textured alpha and colors): Transparent BSDFs' colors and Principled BSDFs' 1 - alpha, by weight."""
    through = wp.vec3(0.0)
    first = c.first[material]
    for i in range(c.count[material]):
        k = first + i
        kind = c.kind[k]
        if kind == CLOSURE_TRANSPARENT:
            color = read_input(ct, tex, k, TEX_BASE_COLOR, uv, lod, c.base_color[k])
            through += c.weight[k] * wp.vec3(wp.max(color[0], 0.0), wp.max(color[1], 0.0), wp.max(color[2], 0.0))
        elif kind == CLOSURE_PRINCIPLED:
            alpha = read_input(ct, tex, k, TEX_ALPHA, uv, lod, wp.vec3(c.alpha[k]))[0]
            through += wp.vec3(c.weight[k] * (1.0 - wp.clamp(alpha, 0.0, 1.0)))
    return wp.vec3(wp.clamp(through[0], 0.0, 1.0), wp.clamp(through[1], 0.0, 1.0), wp.clamp(through[2], 0.0, 1.0))


@wp.func
def material_emission(c: Closures, ct: ClosureTextures, tex: Textures, material: int, uv: wp.vec2) -> wp.vec3:
    """The material's emitted radiance at ``uv``: its closures' (textured) emission by weight."""
    total = wp.vec3(0.0)
    first = c.first[material]
    for i in range(c.count[material]):
        k = first + i
        total += c.weight[k] * read_input(ct, tex, k, TEX_EMISSION, uv, -1.0e6, c.emission[k])
    return total


@wp.func
def material_albedo(c: Closures, ct: ClosureTextures, tex: Textures, material: int, uv: wp.vec2,
                    lod: float) -> wp.vec3:
    """The diffuse-only kernel's Lambertian albedo at ``uv``: Diffuse and Principled base colors by weight
    (``renderer.diffuse_albedo`` with textures)."""
    total = wp.vec3(0.0)
    first = c.first[material]
    for i in range(c.count[material]):
        k = first + i
        if c.kind[k] == CLOSURE_DIFFUSE or c.kind[k] == CLOSURE_PRINCIPLED:
            total += c.weight[k] * read_input(ct, tex, k, TEX_BASE_COLOR, uv, lod, c.base_color[k])
    return total


@wp.func
def has_bump(ct: ClosureTextures, k: int) -> bool:
    return ct.index[k, TEX_BUMP] >= 0


@wp.func
def bump_height(ct: ClosureTextures, tex: Textures, k: int, u: float, v: float, lod: float) -> float:
    t = ct.index[k, TEX_BUMP]
    return channel_of(texture_lookup(tex, t, u, v, lod), ct.channel[k, TEX_BUMP])[0] * ct.scale[k, TEX_BUMP][2]


@wp.func
def bumped_normal(ct: ClosureTextures, tex: Textures, k: int, uv: wp.vec2, lod: float, n: wp.vec3, dpdu: wp.vec3,
                  dpdv: wp.vec3) -> wp.vec3:
    """``n`` bent by the closure's height map (Blender's Bump node) on a surface of UV tangents dP/du, dP/dv."""
    t = ct.index[k, TEX_BUMP]
    first = tex.first_level[t]
    du = BUMP_STEP_TEXELS / float(tex.level_width[first])
    dv = BUMP_STEP_TEXELS / float(tex.level_height[first])
    h = bump_height(ct, tex, k, uv[0], uv[1], lod)
    gu = (bump_height(ct, tex, k, uv[0] + du, uv[1], lod) - h) / du
    gv = (bump_height(ct, tex, k, uv[0], uv[1] + dv, lod) - h) / dv
    rx = wp.cross(dpdv, n)
    det = wp.dot(dpdu, rx)
    if wp.abs(det) <= 1.0e-20:
        return n
    gradient = (gu * rx + gv * wp.cross(n, dpdu)) / det
    distance = ct.scale[k, TEX_BUMP][0]
    strength = wp.max(ct.scale[k, TEX_BUMP][1], 0.0)
    bent = n - distance * gradient
    length = wp.length(bent)
    if length <= 0.0 or not wp.isfinite(length):
        return n
    return wp.normalize(strength * (bent / length) + (1.0 - strength) * n)
