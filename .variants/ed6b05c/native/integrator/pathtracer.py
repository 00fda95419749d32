"""Unidirectional path tracing with next-event estimation in Cycles' conventions: what a path does at a vertex.
``wavefront`` runs these functions as stages over queues of paths.

Per path vertex: the emission found by the scattered ray (emissive surfaces, and Blender's sized lights it
passes: lights are transparent, as in Cycles), weighted by MIS (power heuristic) against light sampling;
next-event estimation to every analytic light (``lights``: one drawn by power when there are many) and to
one emissive triangle drawn by power; then one scattered direction sampled from the material's BSDF
(``surface``: Cycles' closures and lobes), and Russian roulette after ``ROULETTE_START_BOUNCE``. Bounce limits follow Cycles (``path_state.h``, with its
internal +1): a path scatters at most ``max_bounces`` times, and at most as many times of each kind
(diffuse, glossy, transmission) as that kind allows; the surface it reaches after its last scatter still
adds its emission. Transparent surfaces pass the ray on without counting a bounce, up to
``transparent_bounces``, and shadow rays through them are tinted by their transparency. Contributions are
clamped by their largest channel (direct: first vertex; indirect: the rest) where the scene sets a clamp.

Light units follow Cycles (``light_shapes``): a point light of power P (W) and radius 0 has intensity
P/(4*pi) W/sr; a sun of strength S gives irradiance S (W/m^2) on a surface facing it; emission and world
colors are radiance.

The functions are specialised by ``SceneFeatures`` (Cycles' kernel features): code for analytic lights (and
for hitting them), emitters, smooth normals, GGX lobes, refraction, transparency or several closures is
compiled only into kernels for scenes that have them; a scene of diffuse surfaces gets diffuse-only stages.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from types import SimpleNamespace

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..trace import SceneGeometry, offset_ray_origin
from ..trace.traverse import trace_function
from ..texture.device_textures import Textures
from .energy_tables import EnergyTables
from .light_shapes import FAR as LIGHT_FAR, LIGHT_SUN, intersect_light, light_pdf, sample_light
from .lights import Lights
from .materials import MaterialFeatures
from .sampling import SampleState, luminance, next_pair, next_sample
from .texturing import (ClosureTextures, bumped_normal, has_bump, has_normal_map, material_albedo, material_emission,
                        normal_mapped, textured_inputs, uv_footprint_lod)
from .world import World, world_sample
from .surface import Bsdf, Closures, bsdf_eval, closure_bsdf, constant_inputs

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

ROULETTE_START_BOUNCE = 3
SHADOW_RAY_SHORTEN = 1.0 - 1.0e-4  # shadow rays to emitters stop short of the emitter itself
RAY_T_MAX = 1.0e30
DIFFUSE_ONLY = MaterialFeatures(False, False, False, False)


@dataclass(frozen=True)
class SceneFeatures:
    lights: bool  # analytic lights to sample
    light_hits: bool  # analytic lights a ray can hit
    emitters: bool
    smooth_normals: bool
    materials: MaterialFeatures = DIFFUSE_ONLY
    textures: bool = False  # closure inputs read from textures through UVs
    world_map: bool = False  # an environment map, importance-sampled


@wp.struct
class Shading:
    instance_to_world: wp.array(dtype=wp.mat44)
    triangle_material: wp.array(dtype=int)
    mesh_normal_base: wp.array(dtype=int)
    corner_normals: wp.array(dtype=wp.vec3)
    mesh_uv_base: wp.array(dtype=int)
    corner_uvs: wp.array(dtype=wp.vec2)
    mesh_tangent_base: wp.array(dtype=int)
    corner_tangents: wp.array(dtype=wp.vec4)
    base_color: wp.array(dtype=wp.vec3)  # per material: the diffuse-only kernel's albedo
    emission: wp.array(dtype=wp.vec3)  # per material: its emission summed over closures (light sampling)
    transparency: wp.array(dtype=wp.vec3)  # per material: what a shadow ray keeps passing through it
    world: World
    closures: Closures
    closure_textures: ClosureTextures
    textures: Textures
    tables: EnergyTables


@wp.struct
class PathSettings:
    """Cycles' light-path limits (``RenderSettings``) as the kernel reads them."""

    max_bounces: int
    diffuse_bounces: int
    glossy_bounces: int
    transmission_bounces: int
    transparent_bounces: int
    clamp_direct: float
    clamp_indirect: float
    film_transparent: int


@wp.struct
class SurfacePoint:
    position: wp.vec3
    geometric_normal: wp.vec3  # faces the incoming ray
    shading_normal: wp.vec3  # in the geometric normal's hemisphere
    material: int
    backfacing: int  # the ray arrived at the triangle's back (its winding's -normal side)
    instance: int
    spawn_offset: float  # beyond offset_ray_origin's: SceneGeometry.mesh_spawn_offset of its mesh
    uv: wp.vec2
    uv_lod_offset: float  # 0.5 log2(uv area / world area) of the triangle: footprint width to UV units
    normal_obj: wp.vec3  # interpolated, unnormalised, object space (normal maps)
    tangent_obj: wp.vec4  # interpolated tangent and bitangent sign; w = 0: none
    dpdu: wp.vec3  # world-space surface tangents of the UV parametrisation (bump maps)
    dpdv: wp.vec3


@wp.func
def spawn_origin(sp: SurfacePoint, n: wp.vec3) -> wp.vec3:
    """Where a ray leaving ``sp`` on the side of ``n`` starts: off the surface by the float offset and by its
    mesh's spawn offset."""
    return offset_ray_origin(sp.position, n) + n * sp.spawn_offset


@wp.func
def world_triangle(geo: SceneGeometry, sh: Shading, instance: int, triangle: int):
    mesh = geo.instance_mesh[instance]
    idx = geo.triangles[geo.mesh_triangle_base[mesh] + triangle]
    vb = geo.mesh_vertex_base[mesh]
    xf = sh.instance_to_world[instance]
    return (wp.transform_point(xf, geo.positions[vb + idx[0]]), wp.transform_point(xf, geo.positions[vb + idx[1]]),
            wp.transform_point(xf, geo.positions[vb + idx[2]]))


@wp.func
def clamp_contribution(c: wp.vec3, bounce: int, path: PathSettings) -> wp.vec3:
    """Cycles' sample clamp: a contribution whose largest channel exceeds the limit is scaled down to it."""
    limit = wp.where(bounce == 0, path.clamp_direct, path.clamp_indirect)
    largest = wp.max(c[0], wp.max(c[1], c[2]))
    if limit > 0.0 and largest > limit:
        return c * (limit / largest)
    return c


@wp.func
def power_heuristic(a: float, b: float) -> float:
    return a * a / (a * a + b * b)


@wp.func
def pick_closure(c: Closures, material: int, u: float):
    """(closure index, weight scale): one of the material's closures drawn with probability weight / total,
    so its weight over that probability, the total, scales it (-1 when the material has none)."""
    first = c.first[material]
    count = c.count[material]
    if count <= 0:
        return int(-1), 0.0
    if count == 1:
        return first, c.weight[first]
    total = float(0.0)
    for i in range(count):
        total += c.weight[first + i]
    r = u * total
    chosen = first + count - 1
    running = float(0.0)
    for i in range(count):
        running += c.weight[first + i]
        if r < running and chosen == first + count - 1:
            chosen = first + i
    return chosen, total


def make_path_functions(features: SceneFeatures) -> SimpleNamespace:
    """The path tracer's functions for scenes with ``features``: what a path does at a vertex (surface, material,
    light samples, lights passed, MIS), for the integrator's stages."""
    HAS_LIGHTS = features.lights
    HAS_LIGHT_HITS = features.light_hits
    HAS_EMITTERS = features.emitters
    HAS_NORMALS = features.smooth_normals
    HAS_TEXTURES = features.textures
    HAS_WORLD_MAP = features.world_map
    HAS_BSDF = not features.materials.diffuse_only
    HAS_TRANSPARENCY = features.materials.transparency
    trace_ray = trace_function()

    @wp.func
    def surface_at(geo: SceneGeometry, sh: Shading, instance: int, triangle: int, b1: float, b2: float,
                   direction: wp.vec3) -> SurfacePoint:
        w0, w1, w2 = world_triangle(geo, sh, instance, triangle)
        sp = SurfacePoint()
        sp.position = w0 * (1.0 - b1 - b2) + w1 * b1 + w2 * b2
        ng = wp.normalize(wp.cross(w1 - w0, w2 - w0))
        sp.backfacing = 0
        if wp.dot(ng, direction) > 0.0:
            ng = -ng
            sp.backfacing = 1
        ns = ng
        mesh = geo.instance_mesh[instance]
        sp.spawn_offset = geo.mesh_spawn_offset[mesh]
        if wp.static(HAS_NORMALS):
            base = sh.mesh_normal_base[mesh]
            if base >= 0:
                c = 3 * (base + triangle)
                n_obj = sh.corner_normals[c] * (1.0 - b1 - b2) + sh.corner_normals[c + 1] * b1 \
                    + sh.corner_normals[c + 2] * b2
                n_world = wp.transform_vector(wp.transpose(geo.world_to_object[instance]), n_obj)
                if wp.length(n_world) > 0.0:
                    ns = wp.normalize(n_world)
                    if wp.dot(ns, ng) < 0.0:
                        ns = -ns
        sp.geometric_normal = ng
        sp.shading_normal = ns
        sp.material = sh.triangle_material[geo.mesh_triangle_base[mesh] + triangle]
        sp.instance = instance
        sp.uv = wp.vec2(0.0)
        sp.uv_lod_offset = -1.0e6
        sp.normal_obj = wp.vec3(0.0)
        sp.tangent_obj = wp.vec4(0.0)
        sp.dpdu = wp.vec3(0.0)
        sp.dpdv = wp.vec3(0.0)
        if wp.static(HAS_TEXTURES):
            base_uv = sh.mesh_uv_base[mesh]
            if base_uv >= 0:
                c = 3 * (base_uv + triangle)
                uv0 = sh.corner_uvs[c]
                uv1 = sh.corner_uvs[c + 1]
                uv2 = sh.corner_uvs[c + 2]
                sp.uv = uv0 * (1.0 - b1 - b2) + uv1 * b1 + uv2 * b2
                world_area = 0.5 * wp.length(wp.cross(w1 - w0, w2 - w0))
                sp.uv_lod_offset = uv_footprint_lod(1.0, uv0, uv1, uv2, world_area)
                d1 = uv1 - uv0
                d2 = uv2 - uv0
                det_uv = d1[0] * d2[1] - d1[1] * d2[0]
                if det_uv != 0.0:
                    sp.dpdu = ((w1 - w0) * d2[1] - (w2 - w0) * d1[1]) / det_uv
                    sp.dpdv = ((w2 - w0) * d1[0] - (w1 - w0) * d2[0]) / det_uv
            base_t = sh.mesh_tangent_base[mesh]
            base_n = sh.mesh_normal_base[mesh]
            if base_t >= 0 and base_n >= 0:
                c = 3 * (base_t + triangle)
                sp.tangent_obj = sh.corner_tangents[c] * (1.0 - b1 - b2) + sh.corner_tangents[c + 1] * b1 \
                    + sh.corner_tangents[c + 2] * b2
                sp.tangent_obj[3] = wp.where(sh.corner_tangents[c][3] < 0.0, -1.0, 1.0)
                cn = 3 * (base_n + triangle)
                sp.normal_obj = sh.corner_normals[cn] * (1.0 - b1 - b2) + sh.corner_normals[cn + 1] * b1 \
                    + sh.corner_normals[cn + 2] * b2
        return sp

    @wp.func
    def sample_emitter(geo: SceneGeometry, sh: Shading, lights: Lights, origin: wp.vec3, state: SampleState):
        """One point on one emissive triangle, by power: (direction, distance, emission, area pdf as solid
        angle, cosine at the light), distance 0 when it faces away."""
        u_pick, state = next_sample(state)
        e = wp.min(wp.lower_bound(lights.emitter_cdf, 0, lights.emitter_count, u_pick), lights.emitter_count - 1)
        instance = lights.emitter_instance[e]
        triangle = lights.emitter_triangle[e]
        w0, w1, w2 = world_triangle(geo, sh, instance, triangle)
        u_a, r2, state = next_pair(state)
        su = wp.sqrt(u_a)
        q = w0 * (1.0 - su) + w1 * (su * (1.0 - r2)) + w2 * (su * r2)
        n_light = wp.normalize(wp.cross(w1 - w0, w2 - w0))
        to_light = q - origin
        distance = wp.length(to_light)
        to_light = to_light / distance
        cos_l = wp.abs(wp.dot(n_light, to_light))
        mesh = geo.instance_mesh[instance]
        material = sh.triangle_material[geo.mesh_triangle_base[mesh] + triangle]
        drawn_by = sh.emission[material]  # the constant emission the power CDF was built from
        emission = drawn_by
        if wp.static(HAS_TEXTURES):
            base_uv = sh.mesh_uv_base[mesh]
            if base_uv >= 0:
                c = 3 * (base_uv + triangle)
                uv = sh.corner_uvs[c] * (1.0 - su) + sh.corner_uvs[c + 1] * (su * (1.0 - r2)) \
                    + sh.corner_uvs[c + 2] * (su * r2)
                emission = material_emission(sh.closures, sh.closure_textures, sh.textures, material, uv)
        pdf_light = float(0.0)
        if cos_l > 0.0:
            pdf_light = luminance(drawn_by) / lights.emitter_total_power * distance * distance / cos_l
        return to_light, distance, emission, pdf_light, state

    @wp.func
    def light_sample(geo: SceneGeometry, sh: Shading, lights: Lights, sp: SurfacePoint, b: Bsdf, albedo: wp.vec3,
                     wi: wp.vec3, k: int, analytic: int, emitter_slot: int, state: SampleState):
        """Next-event estimation's k-th shadow ray: to analytic light k (or one drawn by power, when there are
        many), to one emissive triangle (``emitter_slot``) or to one direction of the environment map; sized
        lights, emitters and the map weighted by MIS against the BSDF's pdf. The BSDF is ``b`` (``albedo``'s
        Lambertian in the diffuse-only kernel); lights below the surface reach it through refraction lobes
        only. Returns (origin, direction, distance, the radiance it brings if unoccluded, whether it needs a
        shadow ray, advanced random state)."""
        to_light = wp.vec3(0.0, 0.0, 1.0)
        distance = float(RAY_T_MAX)
        radiance = wp.vec3(0.0)  # arriving radiance over the sample's pdf
        pdf_light = float(0.0)  # solid-angle pdf for MIS; 0: a delta light (or one no ray can hit)
        shadowed = True
        if k < analytic:
            light = k
            pmf = float(1.0)
            if lights.shapes.sample_all == 0:
                u_pick, state = next_sample(state)
                light = wp.min(wp.lower_bound(lights.shapes.select_cdf, 0, lights.shapes.count, u_pick),
                               lights.shapes.count - 1)
                pmf = lights.shapes.select_pmf[light]
            u1, u2, state = next_pair(state)
            d, t, value, pdf, delta = sample_light(lights.shapes, light, sp.position, u1, u2)
            if pdf > 0.0 and pmf > 0.0:
                to_light = d
                distance = wp.where(t < RAY_T_MAX, t * SHADOW_RAY_SHORTEN, RAY_T_MAX)
                radiance = value / pmf
                shadowed = lights.shapes.cast_shadow[light] != 0
                if not delta and lights.shapes.hittable[light] != 0:
                    pdf_light = pdf * pmf
        elif k == emitter_slot:
            to_light, distance, emission, pdf_light, state = sample_emitter(geo, sh, lights, sp.position, state)
            if pdf_light > 0.0:
                radiance = emission / pdf_light
            distance = distance * SHADOW_RAY_SHORTEN
        else:
            if wp.static(HAS_WORLD_MAP):  # the environment, drawn from its map
                u1, u2, state = next_pair(state)
                d, sky, pdf = world_sample(sh.world, sh.textures, u1, u2)
                if pdf > 0.0:
                    to_light = d
                    radiance = sky / pdf
                    pdf_light = pdf
        unshadowed = wp.vec3(0.0)
        origin = spawn_origin(sp, sp.geometric_normal)
        if radiance[0] > 0.0 or radiance[1] > 0.0 or radiance[2] > 0.0:
            f = wp.vec3(0.0)
            pdf_bsdf = float(0.0)
            if wp.static(HAS_BSDF):
                f, pdf_bsdf = bsdf_eval(b, wi, to_light)
                if wp.dot(sp.geometric_normal, to_light) < 0.0:
                    origin = spawn_origin(sp, -sp.geometric_normal)
            else:
                cos_s = wp.dot(sp.shading_normal, to_light)
                if cos_s > 0.0 and wp.dot(sp.geometric_normal, to_light) > 0.0:
                    f = albedo * (cos_s / wp.pi)
                    pdf_bsdf = cos_s / wp.pi
            if pdf_light > 0.0:
                f = f * power_heuristic(pdf_light, pdf_bsdf)
            unshadowed = wp.cw_mul(f, radiance)
        lit = unshadowed[0] > 0.0 or unshadowed[1] > 0.0 or unshadowed[2] > 0.0
        return origin, to_light, distance, unshadowed, lit and shadowed, state

    @wp.func
    def light_sample_count(lights: Lights) -> wp.vec3i:
        """(shadow rays per path vertex, how many go to analytic lights (the first ones), the emitter's slot
        or -1); the environment map's, if any, comes last."""
        analytic = int(0)
        if wp.static(HAS_LIGHTS):
            analytic = wp.where(lights.shapes.sample_all != 0, lights.shapes.count, 1)
        shadow_rays = analytic
        emitter_slot = int(-1)
        if wp.static(HAS_EMITTERS):
            emitter_slot = shadow_rays
            shadow_rays += 1
        if wp.static(HAS_WORLD_MAP):
            shadow_rays += 1
        return wp.vec3i(shadow_rays, analytic, emitter_slot)

    @wp.func
    def lights_along(lights: Lights, o: wp.vec3, d: wp.vec3, t_min: float, t_max: float, escaped: bool,
                     camera_ray: bool, mis_origin: wp.vec3, mis_skip: bool, pdf_bsdf: float):
        """(radiance, count) of the sized lights a ray segment passes through before ``t_max`` (suns: when it
        escapes), each weighted by MIS against sampling it from the last scattering point unless that scatter
        was singular; camera rays (until the first scatter) skip lights hidden from the camera. Lights are
        transparent, as in Cycles: the path goes on through them."""
        total = wp.vec3(0.0)
        count = int(0)
        for k in range(lights.shapes.count):
            seen = lights.shapes.camera_visible[k] != 0 or not camera_ray
            sun = lights.shapes.light_type[k] == LIGHT_SUN
            if seen and lights.shapes.hittable[k] != 0 and (escaped or not sun):
                hit, t, value = intersect_light(lights.shapes, k, o, d, wp.where(sun, LIGHT_FAR, t_max))
                if hit and t > t_min:
                    weight = float(1.0)
                    if not mis_skip:
                        dist = wp.where(sun, LIGHT_FAR, wp.length(o + t * d - mis_origin))
                        pdf = lights.shapes.select_pmf[k] * light_pdf(lights.shapes, k, mis_origin, d, dist)
                        weight = power_heuristic(pdf_bsdf, pdf)
                    total += value * weight
                    count += 1
        return total, count

    @wp.func
    def emitter_mis_weight(lights: Lights, emission: wp.vec3, geometric_normal: wp.vec3, d: wp.vec3, t: float,
                           pdf_bsdf: float) -> float:
        cos_l = -wp.dot(geometric_normal, d)
        pdf_light = luminance(emission) / lights.emitter_total_power * t * t / wp.max(wp.abs(cos_l), 1.0e-12)
        return power_heuristic(pdf_bsdf, pdf_light)

    @wp.func
    def vertex_bsdf(geo: SceneGeometry, sh: Shading, sp: SurfacePoint, wi: wp.vec3, cone: float,
                    state: SampleState):
        """The material at ``sp`` for a ray cone of width ``cone`` there (texture filtering): (False when it
        has no closures, the BSDF of one closure drawn by weight (full kernel), the Lambertian albedo
        (diffuse-only kernel), emission, advanced random state)."""
        emission = sh.emission[sp.material]
        albedo = wp.vec3(0.0)
        b = Bsdf()
        lod = sp.uv_lod_offset + wp.log2(wp.max(cone, 1.0e-30))
        if wp.static(HAS_BSDF):
            u_closure, state = next_sample(state)
            k, scale = pick_closure(sh.closures, sp.material, u_closure)
            if k < 0:
                return False, b, albedo, emission, state
            inputs = constant_inputs(sh.closures, k)
            n = sp.shading_normal
            if wp.static(HAS_TEXTURES):
                inputs = textured_inputs(sh.closures, sh.closure_textures, sh.textures, k, sp.uv, lod)
                if has_normal_map(sh.closure_textures, k) and sp.tangent_obj[3] != 0.0:
                    mapped = normal_mapped(sh.closure_textures, sh.textures, k, sp.uv, lod, sp.normal_obj,
                                           sp.tangent_obj)
                    n_world = wp.transform_vector(wp.transpose(geo.world_to_object[sp.instance]), mapped)
                    if wp.length(n_world) > 0.0:
                        n = wp.normalize(n_world) * wp.where(sp.backfacing != 0, -1.0, 1.0)
                if has_bump(sh.closure_textures, k):
                    n = bumped_normal(sh.closure_textures, sh.textures, k, sp.uv, lod, n, sp.dpdu, sp.dpdv)
            b = closure_bsdf(sh.closures, k, inputs, sh.tables, n, sp.shading_normal, sp.geometric_normal, wi,
                             sp.backfacing != 0, scale)
            emission = b.emission
        else:
            albedo = sh.base_color[sp.material]
            if wp.static(HAS_TEXTURES):
                albedo = material_albedo(sh.closures, sh.closure_textures, sh.textures, sp.material, sp.uv, lod)
                emission = material_emission(sh.closures, sh.closure_textures, sh.textures, sp.material, sp.uv)
        return True, b, albedo, emission, state

    return SimpleNamespace(trace_ray=trace_ray, surface_at=surface_at, sample_emitter=sample_emitter,
                           light_sample=light_sample, light_sample_count=light_sample_count,
                           lights_along=lights_along, emitter_mis_weight=emitter_mis_weight, vertex_bsdf=vertex_bsdf)


@functools.lru_cache(maxsize=None)
def path_functions(features: SceneFeatures) -> SimpleNamespace:
    """By feature set, generated once per process (Cycles reloads kernels only when features change)."""
    return make_path_functions(features)

