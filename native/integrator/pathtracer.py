"""Unidirectional path tracing with next-event estimation, one pixel per thread.

Per path vertex: emission found by the BSDF-sampled ray (weighted by MIS against emitter sampling),
next-event estimation to every point and sun light and to one emissive triangle drawn by power, a
cosine-sampled diffuse bounce, Russian roulette after ``ROULETTE_START_BOUNCE``. ``max_bounces`` follows
Cycles: 0 is direct lighting only; NEE runs at vertices 0..max_bounces and the last vertex still traces
its BSDF ray, to weight light hits of the same path length.

Light units follow Cycles: a point light of power P (W) has intensity P/(4*pi) W/sr; a sun of strength S
gives irradiance S (W/m^2) on a surface facing it; emission and world colors are radiance.

The kernel is specialised by ``SceneFeatures`` (Cycles' kernel features): code for delta lights,
emitters or smooth normals is compiled only into kernels for scenes that have them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import warp as wp

from ..trace import NO_HIT, SceneGeometry, offset_ray_origin
from ..trace.traverse import trace_function
from ..trace.traverse import STACK_SIZE
from .lights import LIGHT_POINT
from .sampling import hash_pixel, luminance, sample_cosine_hemisphere, sample_filter

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile

ROULETTE_START_BOUNCE = 3
SHADOW_RAY_SHORTEN = 1.0 - 1.0e-4  # shadow rays to emitters stop short of the emitter itself
RAY_T_MAX = 1.0e30
INV_FOUR_PI = 0.25 / 3.141592653589793


@dataclass(frozen=True)
class SceneFeatures:
    delta_lights: bool
    emitters: bool
    smooth_normals: bool


@wp.struct
class CameraParams:
    to_world: wp.mat44  # rotation orthonormal
    half_x: float
    half_y: float
    center_x: float
    center_y: float
    orthographic: int
    clip_start: float
    clip_end: float


@wp.struct
class Shading:
    instance_to_world: wp.array(dtype=wp.mat44)
    triangle_material: wp.array(dtype=int)
    mesh_normal_base: wp.array(dtype=int)
    corner_normals: wp.array(dtype=wp.vec3)
    base_color: wp.array(dtype=wp.vec3)
    emission: wp.array(dtype=wp.vec3)
    world_color: wp.vec3


@wp.struct
class Lights:
    light_type: wp.array(dtype=int)
    color: wp.array(dtype=wp.vec3)
    position: wp.array(dtype=wp.vec3)
    direction: wp.array(dtype=wp.vec3)
    count: int
    emitter_instance: wp.array(dtype=int)
    emitter_triangle: wp.array(dtype=int)
    emitter_cdf: wp.array(dtype=float)
    emitter_count: int
    emitter_total_power: float


@wp.struct
class SurfacePoint:
    position: wp.vec3
    geometric_normal: wp.vec3  # faces the incoming ray
    shading_normal: wp.vec3  # in the geometric normal's hemisphere
    material: int


@wp.func
def world_triangle(geo: SceneGeometry, sh: Shading, instance: int, triangle: int):
    mesh = geo.instance_mesh[instance]
    idx = geo.triangles[geo.mesh_triangle_base[mesh] + triangle]
    vb = geo.mesh_vertex_base[mesh]
    xf = sh.instance_to_world[instance]
    return (wp.transform_point(xf, geo.positions[vb + idx[0]]), wp.transform_point(xf, geo.positions[vb + idx[1]]),
            wp.transform_point(xf, geo.positions[vb + idx[2]]))


@wp.func
def camera_ray(cam: CameraParams, u: float, v: float):
    """World origin, unit direction and the clipping range along it for screen point (u, v) in [-1, 1]."""
    x = cam.center_x + u * cam.half_x
    y = cam.center_y + v * cam.half_y
    if cam.orthographic != 0:
        o = wp.transform_point(cam.to_world, wp.vec3(x, y, 0.0))
        d = wp.transform_vector(cam.to_world, wp.vec3(0.0, 0.0, -1.0))
        return o, wp.normalize(d), cam.clip_start, cam.clip_end
    d_cam = wp.vec3(x, y, -1.0)
    scale = wp.length(d_cam)
    o = wp.transform_point(cam.to_world, wp.vec3(0.0))
    d = wp.transform_vector(cam.to_world, d_cam / scale)
    return o, wp.normalize(d), cam.clip_start * scale, cam.clip_end * scale


def make_path_trace_kernel(features: SceneFeatures):
    """The path-tracing kernel for scenes with ``features``; each combination compiles once."""
    HAS_DELTA_LIGHTS = features.delta_lights
    HAS_EMITTERS = features.emitters
    HAS_NORMALS = features.smooth_normals
    trace_ray = trace_function()

    @wp.func
    def surface_at(geo: SceneGeometry, sh: Shading, instance: int, triangle: int, b1: float, b2: float,
                   direction: wp.vec3) -> SurfacePoint:
        w0, w1, w2 = world_triangle(geo, sh, instance, triangle)
        sp = SurfacePoint()
        sp.position = w0 * (1.0 - b1 - b2) + w1 * b1 + w2 * b2
        ng = wp.normalize(wp.cross(w1 - w0, w2 - w0))
        if wp.dot(ng, direction) > 0.0:
            ng = -ng
        ns = ng
        mesh = geo.instance_mesh[instance]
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
        return sp

    @wp.func
    def direct_light(geo: SceneGeometry, sh: Shading, lights: Lights, sp: SurfacePoint, albedo: wp.vec3,
                     state: wp.uint32, stack: wp.array(dtype=int)):
        """NEE: every delta light, plus one emitter sample weighted by MIS against the diffuse BSDF.
        One shadow-ray call site for all of them keeps the kernel (and its compile time) small.
        Returns (radiance, advanced random state): Warp passes the state by value."""
        out = wp.vec3(0.0)
        origin = offset_ray_origin(sp.position, sp.geometric_normal)
        f = albedo / wp.pi
        delta_count = int(0)
        if wp.static(HAS_DELTA_LIGHTS):
            delta_count = lights.count
        shadow_rays = delta_count
        if wp.static(HAS_EMITTERS):
            shadow_rays += 1
        for k in range(shadow_rays):
            to_light = wp.vec3(0.0, 0.0, 1.0)
            distance = float(RAY_T_MAX)
            unshadowed = wp.vec3(0.0)
            if k < delta_count:
                if lights.light_type[k] == LIGHT_POINT:
                    to_light = lights.position[k] - origin
                    distance = wp.length(to_light)
                    to_light = to_light / distance
                    falloff = INV_FOUR_PI / (distance * distance)
                else:
                    to_light = -lights.direction[k]
                    falloff = 1.0
                cos_s = wp.dot(sp.shading_normal, to_light)
                if cos_s > 0.0 and wp.dot(sp.geometric_normal, to_light) > 0.0:
                    unshadowed = wp.cw_mul(f, lights.color[k]) * (cos_s * falloff)
            else:
                e = wp.min(wp.lower_bound(lights.emitter_cdf, 0, lights.emitter_count, wp.randf(state)),
                           lights.emitter_count - 1)
                instance = lights.emitter_instance[e]
                triangle = lights.emitter_triangle[e]
                w0, w1, w2 = world_triangle(geo, sh, instance, triangle)
                su = wp.sqrt(wp.randf(state))
                r2 = wp.randf(state)
                q = w0 * (1.0 - su) + w1 * (su * (1.0 - r2)) + w2 * (su * r2)
                n_light = wp.normalize(wp.cross(w1 - w0, w2 - w0))
                to_light = q - origin
                distance = wp.length(to_light)
                to_light = to_light / distance
                cos_s = wp.dot(sp.shading_normal, to_light)
                cos_l = wp.abs(wp.dot(n_light, to_light))
                if cos_s > 0.0 and cos_l > 0.0 and wp.dot(sp.geometric_normal, to_light) > 0.0:
                    mesh = geo.instance_mesh[instance]
                    emission = sh.emission[sh.triangle_material[geo.mesh_triangle_base[mesh] + triangle]]
                    pdf_light = luminance(emission) / lights.emitter_total_power * distance * distance / cos_l
                    pdf_bsdf = cos_s / wp.pi
                    weight = pdf_light * pdf_light / (pdf_light * pdf_light + pdf_bsdf * pdf_bsdf)
                    unshadowed = wp.cw_mul(f, emission) * (cos_s * weight / pdf_light)
                distance = distance * SHADOW_RAY_SHORTEN
            if unshadowed[0] > 0.0 or unshadowed[1] > 0.0 or unshadowed[2] > 0.0:
                blocked = trace_ray(geo, origin, to_light, 0.0, distance, True, stack)
                if blocked.instance == NO_HIT:
                    out += unshadowed
        return out, state

    @wp.func
    def path_radiance(geo: SceneGeometry, sh: Shading, lights: Lights, origin: wp.vec3, direction: wp.vec3,
                      t_min: float, t_max: float, max_bounces: int, state: wp.uint32, stack: wp.array(dtype=int)):
        radiance = wp.vec3(0.0)
        throughput = wp.vec3(1.0)
        pdf_bsdf = float(0.0)
        bounce = int(0)
        o = origin
        d = direction
        lo = t_min
        hi = t_max
        while True:
            hit = trace_ray(geo, o, d, lo, hi, False, stack)
            if hit.instance == NO_HIT:
                radiance += wp.cw_mul(throughput, sh.world_color)
                break
            sp = surface_at(geo, sh, hit.instance, hit.triangle, hit.b1, hit.b2, d)
            emission = sh.emission[sp.material]
            if emission[0] > 0.0 or emission[1] > 0.0 or emission[2] > 0.0:
                weight = float(1.0)
                if wp.static(HAS_EMITTERS):
                    if bounce > 0:
                        cos_l = -wp.dot(sp.geometric_normal, d)
                        pdf_light = luminance(emission) / lights.emitter_total_power * hit.t * hit.t / wp.max(
                            wp.abs(cos_l), 1.0e-12)
                        weight = pdf_bsdf * pdf_bsdf / (pdf_bsdf * pdf_bsdf + pdf_light * pdf_light)
                radiance += wp.cw_mul(throughput, emission) * weight
            if bounce > max_bounces:
                break
            albedo = sh.base_color[sp.material]
            direct, state = direct_light(geo, sh, lights, sp, albedo, state, stack)
            radiance += wp.cw_mul(throughput, direct)
            d = sample_cosine_hemisphere(sp.shading_normal, wp.randf(state), wp.randf(state))
            cos_g = wp.dot(d, sp.geometric_normal)
            if cos_g <= 0.0:
                break
            pdf_bsdf = wp.max(wp.dot(d, sp.shading_normal), 0.0) / wp.pi
            throughput = wp.cw_mul(throughput, albedo)
            if bounce + 1 >= ROULETTE_START_BOUNCE:
                survive = wp.min(wp.max(throughput[0], wp.max(throughput[1], throughput[2])), 1.0)
                if survive <= 0.0 or wp.randf(state) >= survive:
                    break
                throughput = throughput / survive
            o = offset_ray_origin(sp.position, sp.geometric_normal)
            lo = 0.0
            hi = RAY_T_MAX
            bounce += 1
        return radiance, state

    def trace_paths(geo: SceneGeometry, sh: Shading, lights: Lights, cam: CameraParams,
                    filter_table: wp.array(dtype=float), width: int, height: int, pixel_start: int,
                    sample_start: int, samples: int, max_bounces: int, seed: int,
                    film: wp.array(dtype=wp.vec3)):
        pixel = pixel_start + wp.tid()
        if pixel >= width * height:
            return
        px = pixel % width
        py = pixel // width  # row 0 is the bottom row, as in Blender's render buffers
        pixel_seed = hash_pixel(seed, pixel)
        total = wp.vec3(0.0)
        stack = wp.zeros(shape=STACK_SIZE, dtype=int)  # the traversal's, set up once for all samples' rays
        for s in range(samples):
            state = wp.rand_init(pixel_seed, sample_start + s)
            fx = sample_filter(filter_table, wp.randf(state))
            fy = sample_filter(filter_table, wp.randf(state))
            u = 2.0 * (float(px) + 0.5 + fx) / float(width) - 1.0
            v = 2.0 * (float(py) + 0.5 + fy) / float(height) - 1.0
            o, d, t0, t1 = camera_ray(cam, u, v)
            radiance, state = path_radiance(geo, sh, lights, o, d, t0, t1, max_bounces, state, stack)
            total += radiance
        film[pixel] = film[pixel] + total

    return wp.kernel(trace_paths, module="unique", enable_backward=False)


@functools.lru_cache(maxsize=None)
def path_trace_kernel(features: SceneFeatures) -> wp.Kernel:
    """Kernels by feature set, generated once per process (Cycles reloads kernels only when features change).
    Compiled uncapped (168 registers on sm_90): a register cap is untimed on a GPU (BENCHMARKS.md)."""
    return make_path_trace_kernel(features)
