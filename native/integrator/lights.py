"""Light data on the device: point and sun lights, and emissive triangles with a power CDF for
next-event estimation.

Emissive triangles are picked with probability proportional to world-space area times emitted
luminance, then sampled uniformly by area, so the area density of a point on triangle i is
``luminance(E_i) / total_power`` whatever the triangle: the tracer needs no per-triangle lookup to
weight a BSDF-sampled hit by multiple importance sampling.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from ..scene import LightType, SceneArrays

LIGHT_POINT = 0
LIGHT_SUN = 1
_LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


@dataclass
class LightArrays:
    """Device arrays (each at least one element long, so kernels always get valid arrays)."""

    light_type: wp.array
    light_color: wp.array
    light_position: wp.array
    light_direction: wp.array  # unit, the way the light travels
    light_count: int
    emitter_instance: wp.array
    emitter_triangle: wp.array
    emitter_cdf: wp.array  # inclusive, last entry 1
    emitter_count: int
    emitter_total_power: float  # sum of area * luminance(emission), world space

    @property
    def feature_flags(self) -> tuple[bool, bool]:
        return self.light_count > 0, self.emitter_count > 0


def build_light_arrays(scene: SceneArrays, device) -> LightArrays:
    types, colors, positions, directions = [], [], [], []
    for light in scene.lights:
        types.append(LIGHT_POINT if light.type == LightType.POINT else LIGHT_SUN)
        colors.append(light.color)
        positions.append(light.position)
        d = np.asarray(light.direction, np.float64)
        directions.append(d / max(np.linalg.norm(d), 1e-30))
    n = len(types)
    pad = lambda rows, width: np.asarray(rows if rows else [[0.0] * width], np.float32)
    emitters = _emissive_triangles(scene)
    inst, tri, power = emitters
    total = float(power.sum())
    cdf = np.cumsum(power) / total if total > 0 else np.zeros(0)
    if len(cdf):
        cdf[-1] = 1.0
    m = len(inst)
    return LightArrays(
        wp.array(np.asarray(types or [0], np.int32), dtype=int, device=device),
        wp.array(pad(colors, 3), dtype=wp.vec3, device=device),
        wp.array(pad(positions, 3), dtype=wp.vec3, device=device),
        wp.array(pad(directions, 3), dtype=wp.vec3, device=device), n,
        wp.array(inst if m else np.zeros(1, np.int32), dtype=int, device=device),
        wp.array(tri if m else np.zeros(1, np.int32), dtype=int, device=device),
        wp.array(cdf.astype(np.float32) if m else np.ones(1, np.float32), dtype=float, device=device),
        m, total)


def _emissive_triangles(scene: SceneArrays) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(instance, triangle, area * luminance) of every emissive triangle instance with positive power."""
    emission_lum = np.array([float(_LUMINANCE @ m.total_emission) for m in scene.materials])
    insts, tris, powers = [], [], []
    for mesh_index, mesh in enumerate(scene.meshes):
        lum = emission_lum[mesh.material_indices]
        emissive = np.flatnonzero(lum > 0.0)
        if len(emissive) == 0:
            continue
        corners = mesh.positions[mesh.triangles[emissive]].astype(np.float64)  # [E,3,3]
        for instance in np.flatnonzero(scene.instance_mesh == mesh_index):
            xf = scene.instance_to_world[instance].astype(np.float64)
            world = corners @ xf[:, :3].T + xf[:, 3]
            area = 0.5 * np.linalg.norm(np.cross(world[:, 1] - world[:, 0], world[:, 2] - world[:, 0]), axis=1)
            power = area * lum[emissive]
            keep = power > 0.0
            insts.append(np.full(int(keep.sum()), instance, np.int32))
            tris.append(emissive[keep].astype(np.int32))
            powers.append(power[keep])
    if not insts:
        return np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros(0)
    return np.concatenate(insts), np.concatenate(tris), np.concatenate(powers)
