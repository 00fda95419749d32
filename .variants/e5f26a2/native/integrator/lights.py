"""Light data on the device: Blender's lights (``light_shapes``) and emissive triangles.

Analytic lights: a scene of at most ``SAMPLE_ALL_LIGHTS`` of them gets a shadow ray to each at every path
vertex (no selection noise for the common few-light scene); more, and one is drawn per vertex with
probability proportional to its estimated power. Emissive triangles are one more shadow ray: a triangle drawn
with probability proportional to world-space area times emitted luminance, then sampled uniformly by area, so
the area density of a point on triangle i is ``luminance(E_i) / total_power`` whatever the triangle: the tracer
needs no per-triangle lookup to weight a BSDF-sampled hit by multiple importance sampling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from ..scene import AreaShape, LightType, SceneArrays
from .light_shapes import LIGHT_AREA, LIGHT_POINT, LIGHT_SPOT, LIGHT_SUN, LightShapes

SAMPLE_ALL_LIGHTS = 4
_LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
_TYPE_CODE = {LightType.POINT: LIGHT_POINT, LightType.SUN: LIGHT_SUN, LightType.SPOT: LIGHT_SPOT,
              LightType.AREA: LIGHT_AREA}


@wp.struct
class Lights:
    shapes: LightShapes
    emitter_instance: wp.array(dtype=int)
    emitter_triangle: wp.array(dtype=int)
    emitter_cdf: wp.array(dtype=float)  # inclusive, last entry 1
    emitter_count: int
    emitter_total_power: float  # sum of area * luminance(emission), world space


@dataclass(frozen=True)
class LightFeatures:
    lights: bool  # any analytic light (shadow rays to them)
    light_hits: bool  # any a scattered ray can hit (a sized light: its emission is MIS-weighted when found)
    emitters: bool  # any emissive triangle


def light_rows(scene: SceneArrays) -> dict[str, np.ndarray]:
    """The ``LightShapes`` columns of a scene's lights in Cycles' terms (``scene/light.cpp``), float64."""
    rows = [_light_row(light) for light in scene.lights]
    keys = _light_row(None).keys()
    columns = {k: np.array([r[k] for r in rows]) if rows else np.zeros((0,) + np.shape(_light_row(None)[k]))
               for k in keys}
    columns["power"] = _selection_power(scene, columns)
    return columns


def _light_row(light) -> dict:
    row = {"light_type": LIGHT_POINT, "strength": np.zeros(3), "position": np.zeros(3),
           "direction": np.array([0.0, 0.0, -1.0]), "radius": 0.0, "is_sphere": 0, "hittable": 0, "eval_fac": 0.0,
           "spot_cos_half": -1.0, "spot_smooth": 1.0, "sun_one_minus_cos": 0.0, "axis_u": np.array([1.0, 0, 0]),
           "axis_v": np.array([0.0, 1.0, 0]), "len_u": 0.0, "len_v": 0.0, "ellipse": 0, "tan_half_spread": 0.0,
           "normalize_spread": 0.0,
           "cast_shadow": 1, "camera_visible": 1}
    if light is None:
        return row
    unit = lambda v: np.asarray(v, np.float64) / max(float(np.linalg.norm(v)), 1e-30)
    row.update(light_type=_TYPE_CODE[light.type], strength=np.asarray(light.color, np.float64),
               position=np.asarray(light.position, np.float64), direction=unit(light.direction),
               cast_shadow=int(light.cast_shadow), camera_visible=int(light.camera_visible))
    if light.type in (LightType.POINT, LightType.SPOT):
        r = float(light.radius)
        sphere_area = 4.0 * math.pi * r * r if r > 0 else 4.0  # Cycles' Light::area
        row.update(radius=r, is_sphere=int(r > 0 and not light.soft_falloff), hittable=int(r > 0),
                   eval_fac=(1.0 / sphere_area if light.normalize else 1.0) / math.pi)
        if light.type == LightType.SPOT:
            cos_half = math.cos(0.5 * light.spot_size)
            blend = (1.0 - cos_half) * light.spot_blend
            row.update(spot_cos_half=cos_half, spot_smooth=1.0 / blend if blend > 0 else 1.0e30)
    elif light.type == LightType.SUN:
        half = 0.5 * float(light.angle)
        one_minus_cos = 2.0 * math.sin(0.5 * half) ** 2
        row.update(sun_one_minus_cos=one_minus_cos, hittable=int(half > 0),
                   eval_fac=1.0 / (math.pi * math.sin(half) ** 2) if half > 0 and light.normalize else 1.0)
    else:
        ellipse = light.shape in (AreaShape.DISK, AreaShape.ELLIPSE)
        size_v = light.size_u if light.shape in (AreaShape.SQUARE, AreaShape.DISK) else light.size_v
        area = light.size_u * size_v * (math.pi / 4 if ellipse else 1.0)
        half_spread = 0.5 * max(float(light.spread), 0.0)
        spread_off = light.spread >= math.pi
        tan_half = 0.0 if spread_off else math.tan(half_spread)
        normalize = 0.0 if spread_off else (
            (1.0 / (tan_half - half_spread) if half_spread > 0.05 else 3.0 / half_spread ** 3) if half_spread > 0
            else 1.0e30)
        row.update(axis_u=unit(light.axis_u), axis_v=unit(light.axis_v), len_u=float(light.size_u),
                   len_v=float(size_v), ellipse=int(ellipse), tan_half_spread=tan_half, normalize_spread=normalize,
                   eval_fac=(1.0 / area if light.normalize else 1.0) / math.pi if area > 0 else 0.0,
                   hittable=int(area > 0 and light.spread > 0))
    return row


def _selection_power(scene: SceneArrays, columns: dict) -> np.ndarray:
    """Each light's share when one is drawn per vertex: emitted luminance (suns: over the scene's disk)."""
    lum = columns["strength"] @ _LUMINANCE if len(columns["strength"]) else np.zeros(0)
    radius = 1.0
    boxes = [m.positions for m in scene.meshes if len(m.positions)]
    if boxes:
        extent = np.ptp(np.concatenate([b.reshape(-1, 3) for b in boxes]).astype(np.float64), axis=0)
        radius = max(0.5 * float(np.linalg.norm(extent)), 1e-6)
    return np.where(columns["light_type"] == LIGHT_SUN, lum * math.pi * radius * radius, lum) \
        if len(lum) else lum


def build_lights(scene: SceneArrays, device) -> tuple[Lights, LightFeatures]:
    """The device light struct for ``scene`` (it keeps its arrays alive) and what the kernel needs of it."""
    c = light_rows(scene)
    n = len(c["light_type"])
    shapes = LightShapes()
    vec = lambda key: wp.array(np.asarray(c[key] if n else np.zeros((1, 3)), np.float32).reshape(-1, 3),
                               dtype=wp.vec3, device=device)
    flt = lambda values: wp.array(np.asarray(values if len(values) else [0.0], np.float32), dtype=float,
                                  device=device)
    ints = lambda key: wp.array(np.asarray(c[key] if n else [0], np.int32), dtype=int, device=device)
    for key in ("strength", "position", "direction", "axis_u", "axis_v"):
        setattr(shapes, key, vec(key))
    for key in ("light_type", "is_sphere", "hittable", "ellipse", "cast_shadow", "camera_visible"):
        setattr(shapes, key, ints(key))
    for key in ("radius", "eval_fac", "spot_cos_half", "spot_smooth", "sun_one_minus_cos", "len_u", "len_v",
                "tan_half_spread", "normalize_spread"):
        setattr(shapes, key, flt(np.minimum(c[key], 1.0e30)))
    power = np.maximum(c["power"], 0.0)
    sample_all = n <= SAMPLE_ALL_LIGHTS or power.sum() <= 0
    pmf = np.ones(n) if sample_all else power / power.sum()
    shapes.select_pmf = flt(pmf)
    cdf = np.cumsum(pmf)
    if n:
        cdf[-1] = 1.0
    shapes.select_cdf = flt(cdf)
    shapes.count = n
    shapes.sample_all = int(sample_all)

    inst, tri, emitter_power = _emissive_triangles(scene)
    total = float(emitter_power.sum())
    m = len(inst)
    emitter_cdf = np.cumsum(emitter_power) / total if total > 0 else np.zeros(0)
    if m:
        emitter_cdf[-1] = 1.0
    lights = Lights()
    lights.shapes = shapes
    lights.emitter_instance = wp.array(inst if m else np.zeros(1, np.int32), dtype=int, device=device)
    lights.emitter_triangle = wp.array(tri if m else np.zeros(1, np.int32), dtype=int, device=device)
    lights.emitter_cdf = flt(emitter_cdf.astype(np.float32) if m else np.ones(1))
    lights.emitter_count = m
    lights.emitter_total_power = max(total, 1e-30)
    return lights, LightFeatures(n > 0, bool(n and c["hittable"].any()), m > 0)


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
