"""The scene's materials on the device: every closure's parameters packed into ``surface.Closures`` (owned
by the renderer for one scene state), and what the kernels need to know of them in advance (which lobes
exist anywhere: ``MaterialFeatures``, part of the kernels' specialisation)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from ..scene import ClosureKind, SceneArrays
from .surface import (CLOSURE_DIFFUSE, CLOSURE_EMISSION, CLOSURE_GLASS, CLOSURE_GLOSSY, CLOSURE_PRINCIPLED,
                      CLOSURE_TRANSPARENT, WEIGHT_CUTOFF, Closures)

KIND_CODES = {ClosureKind.PRINCIPLED: CLOSURE_PRINCIPLED, ClosureKind.DIFFUSE: CLOSURE_DIFFUSE,
              ClosureKind.GLOSSY: CLOSURE_GLOSSY, ClosureKind.GLASS: CLOSURE_GLASS,
              ClosureKind.TRANSPARENT: CLOSURE_TRANSPARENT, ClosureKind.EMISSION: CLOSURE_EMISSION}


@dataclass(frozen=True)
class MaterialFeatures:
    """Which kinds of lobes any material of the scene has: a scene of diffuse surfaces gets the kernel with
    none of the microfacet, refraction, transparency or closure-choice code."""

    glossy: bool  # any GGX reflection (Principled specular, metallic or coat; Glossy BSDF)
    transmission: bool  # refraction (Principled transmission, Glass BSDF)
    transparency: bool  # alpha below 1 or a Transparent BSDF: rays and shadow rays pass through
    mixed: bool  # a material of several closures (Mix and Add Shader)

    @property
    def diffuse_only(self) -> bool:
        return not (self.glossy or self.transmission or self.transparency or self.mixed)


def material_features(scene: SceneArrays) -> MaterialFeatures:
    glossy = transmission = transparency = mixed = False
    for material in scene.materials:
        closures = [c for c in material.closure_list() if c.weight > WEIGHT_CUTOFF]
        mixed |= sum(c.kind != ClosureKind.EMISSION for c in closures) > 1
        for c in closures:
            if c.kind == ClosureKind.PRINCIPLED:
                glossy |= c.metallic > 0 or c.coat_weight > 0 or c.specular_level > 0
                transmission |= c.transmission > WEIGHT_CUTOFF
                transparency |= c.alpha < 1.0 or "alpha" in c.textures
            glossy |= c.kind in (ClosureKind.GLOSSY, ClosureKind.GLASS)
            transmission |= c.kind == ClosureKind.GLASS
            transparency |= c.kind == ClosureKind.TRANSPARENT
    return MaterialFeatures(glossy, transmission, transparency, mixed)


def pack_closures(scene: SceneArrays, device) -> Closures:
    """Every material's closures, concatenated; a material's list is its closures of weight above Cycles'
    cutoff (a material without any renders black, as in Cycles)."""
    rows, first, count, correction = [], [], [], []
    for material in scene.materials:
        kept = [c for c in material.closure_list() if c.weight > WEIGHT_CUTOFF]
        first.append(len(rows))
        count.append(len(kept))
        rows.extend(kept)
        correction += [int(material.bump_map_correction)] * len(kept)
    out = Closures()
    ints = lambda values: wp.array(np.asarray(values or [0], np.int32), dtype=int, device=device)
    floats = lambda values: wp.array(np.asarray(values or [0.0], np.float32), dtype=float, device=device)
    colors = lambda values: wp.array(np.asarray(values or [(0.0, 0.0, 0.0)], np.float32).reshape(-1, 3),
                                     dtype=wp.vec3, device=device)
    out.first, out.count = ints(first), ints(count)
    out.kind = ints([KIND_CODES[c.kind] for c in rows])
    out.weight = floats([c.weight for c in rows])
    out.multiscatter = ints([int(c.multiscatter) for c in rows])
    out.base_color = colors([c.base_color for c in rows])
    out.metallic = floats([c.metallic for c in rows])
    out.roughness = floats([c.roughness for c in rows])
    out.ior = floats([c.ior for c in rows])
    out.specular_level = floats([c.specular_level for c in rows])
    out.specular_tint = colors([c.specular_tint for c in rows])
    out.transmission = floats([c.transmission for c in rows])
    out.coat_weight = floats([c.coat_weight for c in rows])
    out.coat_roughness = floats([c.coat_roughness for c in rows])
    out.coat_ior = floats([c.coat_ior for c in rows])
    out.coat_tint = colors([c.coat_tint for c in rows])
    out.alpha = floats([c.alpha for c in rows])
    out.emission = colors([c.emission for c in rows])
    out.bump_correction = ints(correction)
    return out
