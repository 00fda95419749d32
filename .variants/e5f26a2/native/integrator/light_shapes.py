"""Lights as Cycles defines them (``kernel/light/*.h``, ``scene/light.cpp``): sampled from a shading point for
next-event estimation, hit by scattered rays (lights of any size can be; their emission then weighted by MIS
against sampling them), and the pdf of the one by the other.

Radiance: point and spot lights of radius r > 0 shine power / (pi 4 pi r^2) from a disk of radius r facing the
shading point (Blender's Soft Falloff) or from a sphere of radius r; of radius 0 they are points of intensity
power / (4 pi). Spots fade by smoothstep((cos - cos(size / 2)) / ((1 - cos(size / 2)) blend)) about their axis.
Area lights shine power / (pi A) from their front; a spread below pi narrows it by Cycles' soft-box grid factor.
Suns of angle a > 0 are a disk of radiance strength / (pi sin^2(a / 2)) in the sky; of angle 0, a direction of
irradiance strength. Sampling: uniform over a disk or an area light's shape, uniform over the cone a sphere or
a sun subtends; pdfs are per solid angle.
"""

from __future__ import annotations

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from .lobes import tangent_frame

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

LIGHT_POINT = 0
LIGHT_SUN = 1
LIGHT_SPOT = 2
LIGHT_AREA = 3
FAR = 1.0e30


@wp.struct
class LightShapes:
    """The analytic lights on the device (``lights.build_light_arrays`` fills them), one row a light."""

    light_type: wp.array(dtype=int)
    strength: wp.array(dtype=wp.vec3)  # color times power (W) or, for suns, strength (W/m^2)
    position: wp.array(dtype=wp.vec3)
    direction: wp.array(dtype=wp.vec3)  # unit: where light travels (sun), the spot's axis, the area light's front
    radius: wp.array(dtype=float)
    is_sphere: wp.array(dtype=int)
    hittable: wp.array(dtype=int)  # a ray can find it (it has a size): its emission is then weighted by MIS
    cast_shadow: wp.array(dtype=int)  # 0: its shadow rays are not traced (Blender's Cast Shadow off)
    camera_visible: wp.array(dtype=int)  # 0: camera rays pass it unseen
    eval_fac: wp.array(dtype=float)  # strength to radiance (or intensity, or irradiance)
    spot_cos_half: wp.array(dtype=float)
    spot_smooth: wp.array(dtype=float)
    sun_one_minus_cos: wp.array(dtype=float)  # 1 - cos(angle / 2)
    axis_u: wp.array(dtype=wp.vec3)
    axis_v: wp.array(dtype=wp.vec3)
    len_u: wp.array(dtype=float)
    len_v: wp.array(dtype=float)
    ellipse: wp.array(dtype=int)
    tan_half_spread: wp.array(dtype=float)
    normalize_spread: wp.array(dtype=float)  # 0: no spread attenuation (spread pi)
    select_cdf: wp.array(dtype=float)  # by power, inclusive (used when not every light is sampled)
    select_pmf: wp.array(dtype=float)
    count: int
    sample_all: int  # every light at every vertex (few lights) or one drawn by power


@wp.func
def concentric_disk(u1: float, u2: float) -> wp.vec2:
    """A point of the unit disk, area-uniform (Shirley and Chiu's concentric map)."""
    a = 2.0 * u1 - 1.0
    b = 2.0 * u2 - 1.0
    if a == 0.0 and b == 0.0:
        return wp.vec2(0.0, 0.0)
    r = float(0.0)
    phi = float(0.0)
    if a * a > b * b:
        r = a
        phi = (wp.pi / 4.0) * (b / a)
    else:
        r = b
        phi = (wp.pi / 2.0) - (wp.pi / 4.0) * (a / b)
    return wp.vec2(r * wp.cos(phi), r * wp.sin(phi))


@wp.func
def cone_direction(axis: wp.vec3, one_minus_cos: float, u1: float, u2: float) -> wp.vec3:
    """Uniform in the cone about ``axis`` whose half-angle has 1 - cos = ``one_minus_cos``."""
    cos_theta = 1.0 - u1 * one_minus_cos
    sin_theta = wp.sqrt(wp.max(0.0, 1.0 - cos_theta * cos_theta))
    phi = 2.0 * wp.pi * u2
    tx, ty = tangent_frame(axis)
    return wp.normalize(sin_theta * wp.cos(phi) * tx + sin_theta * wp.sin(phi) * ty + cos_theta * axis)


@wp.func
def one_minus_cos_from_sin_sq(s: float) -> float:
    """1 - sqrt(1 - s) without cancellation for small s."""
    if s < 0.0004:
        return 0.5 * s + 0.125 * s * s
    return 1.0 - wp.sqrt(wp.max(0.0, 1.0 - s))


@wp.func
def smoothstep(x: float) -> float:
    t = wp.clamp(x, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@wp.func
def spot_attenuation(l: LightShapes, k: int, to_receiver: wp.vec3) -> float:
    if l.light_type[k] != LIGHT_SPOT:
        return 1.0
    return smoothstep((wp.dot(to_receiver, l.direction[k]) - l.spot_cos_half[k]) * l.spot_smooth[k])


@wp.func
def spread_attenuation(l: LightShapes, k: int, d: wp.vec3) -> float:
    """Cycles' soft-box factor for a ray direction ``d`` towards the light (``area_light_spread_attenuation``)."""
    if l.normalize_spread[k] <= 0.0:
        return 1.0
    cos_a = wp.dot(-d, l.direction[k])
    tan_a = wp.sqrt(wp.max(0.0, 1.0 - cos_a * cos_a)) / wp.max(cos_a, 1.0e-12)
    if l.tan_half_spread[k] == 0.0:
        return wp.where(tan_a > 1.0e-5, 0.0, wp.pi)
    return wp.max((l.tan_half_spread[k] - tan_a) * l.normalize_spread[k], 0.0)


@wp.func
def sample_light(l: LightShapes, k: int, p: wp.vec3, u1: float, u2: float):
    """(direction to the light, distance, radiance over pdf, pdf, delta) of one sample of light k seen from
    ``p``; pdf 0: nothing (behind an area light, inside a sphere, outside a spot's cone). For delta lights
    (points, directions) the third value is the irradiance-like term itself and pdf 1."""
    kind = l.light_type[k]
    strength = l.strength[k]
    nothing = wp.vec3(0.0)
    if kind == LIGHT_SUN:
        if l.sun_one_minus_cos[k] <= 0.0:
            return -l.direction[k], FAR, strength, 1.0, True
        d = -cone_direction(l.direction[k], l.sun_one_minus_cos[k], u1, u2)
        pdf = 1.0 / (2.0 * wp.pi * l.sun_one_minus_cos[k])
        return d, FAR, strength * (l.eval_fac[k] / pdf), pdf, False
    if kind == LIGHT_AREA:
        centre = l.position[k]
        front = l.direction[k]
        if wp.dot(p - centre, front) <= 0.0:
            return nothing, 0.0, nothing, 0.0, False
        q = centre
        if l.ellipse[k] != 0:
            disk = concentric_disk(u1, u2)
            q = centre + (0.5 * l.len_u[k] * disk[0]) * l.axis_u[k] + (0.5 * l.len_v[k] * disk[1]) * l.axis_v[k]
        else:
            q = centre + ((u1 - 0.5) * l.len_u[k]) * l.axis_u[k] + ((u2 - 0.5) * l.len_v[k]) * l.axis_v[k]
        area = l.len_u[k] * l.len_v[k] * wp.where(l.ellipse[k] != 0, 0.25 * wp.pi, 1.0)
        to_light = q - p
        t = wp.length(to_light)
        d = to_light / t
        cos_l = -wp.dot(front, d)
        if cos_l <= 0.0 or area <= 0.0:
            return nothing, 0.0, nothing, 0.0, False
        pdf = t * t / (cos_l * area)
        radiance = strength * (l.eval_fac[k] * spread_attenuation(l, k, d))
        return d, t, radiance / pdf, pdf, False
    # point and spot lights
    centre = l.position[k]
    r = l.radius[k]
    from_light = p - centre
    dist = wp.length(from_light)
    if dist <= 0.0:
        return nothing, 0.0, nothing, 0.0, False
    light_n = from_light / dist
    if r <= 0.0:
        att = spot_attenuation(l, k, light_n)
        if att <= 0.0:
            return nothing, 0.0, nothing, 0.0, True
        return -light_n, dist, strength * (l.eval_fac[k] * att / (dist * dist)), 1.0, True
    d = wp.vec3(0.0)
    t = float(0.0)
    pdf = float(0.0)
    if l.is_sphere[k] != 0:
        if dist <= r:
            return nothing, 0.0, nothing, 0.0, False
        omc = one_minus_cos_from_sin_sq(r * r / (dist * dist))
        d = cone_direction(-light_n, omc, u1, u2)
        cos_theta = wp.dot(d, -light_n)
        t = dist * cos_theta - wp.sqrt(wp.max(0.0, r * r - dist * dist + dist * dist * cos_theta * cos_theta))
        pdf = 1.0 / (2.0 * wp.pi * omc)
    else:
        tx, ty = tangent_frame(light_n)
        disk = concentric_disk(u1, u2)
        q = centre + r * (disk[0] * tx + disk[1] * ty)
        to_light = q - p
        t = wp.length(to_light)
        d = to_light / t
        cos_l = wp.dot(light_n, -d)
        if cos_l <= 0.0:
            return nothing, 0.0, nothing, 0.0, False
        pdf = t * t / (cos_l * wp.pi * r * r)
    att = spot_attenuation(l, k, -d)
    if att <= 0.0:
        return nothing, 0.0, nothing, 0.0, False
    return d, t, strength * (l.eval_fac[k] * att / pdf), pdf, False


@wp.func
def light_pdf(l: LightShapes, k: int, p: wp.vec3, d: wp.vec3, t: float) -> float:
    """The solid-angle pdf ``sample_light`` has of drawing direction ``d`` towards light k's point at
    distance ``t`` from ``p`` (the forward hit's MIS partner)."""
    kind = l.light_type[k]
    if kind == LIGHT_SUN:
        return 1.0 / (2.0 * wp.pi * wp.max(l.sun_one_minus_cos[k], 1.0e-30))
    if kind == LIGHT_AREA:
        area = l.len_u[k] * l.len_v[k] * wp.where(l.ellipse[k] != 0, 0.25 * wp.pi, 1.0)
        cos_l = wp.max(-wp.dot(l.direction[k], d), 1.0e-12)
        return t * t / (cos_l * area)
    r = l.radius[k]
    from_light = p - l.position[k]
    dist = wp.length(from_light)
    if l.is_sphere[k] != 0:
        return 1.0 / (2.0 * wp.pi * one_minus_cos_from_sin_sq(wp.min(r * r / (dist * dist), 1.0)))
    cos_l = wp.max(wp.dot(from_light / dist, -d), 1.0e-12)
    return t * t / (cos_l * wp.pi * r * r)


@wp.func
def intersect_light(l: LightShapes, k: int, o: wp.vec3, d: wp.vec3, t_max: float):
    """(hit, distance, radiance) of a ray from ``o`` along ``d`` against light k's shape before ``t_max``
    (suns: only rays that escape, ``t_max`` at FAR)."""
    kind = l.light_type[k]
    strength = l.strength[k]
    if kind == LIGHT_SUN:
        omc = l.sun_one_minus_cos[k]
        if omc <= 0.0 or t_max < FAR:
            return False, 0.0, wp.vec3(0.0)
        if wp.dot(-d, l.direction[k]) >= 1.0 - omc:
            return True, FAR, strength * l.eval_fac[k]
        return False, 0.0, wp.vec3(0.0)
    if kind == LIGHT_AREA:
        front = l.direction[k]
        facing = -wp.dot(d, front)
        if facing <= 0.0:  # from behind, or along the plane
            return False, 0.0, wp.vec3(0.0)
        t = wp.dot(l.position[k] - o, front) / -facing
        if t <= 0.0 or t >= t_max:
            return False, 0.0, wp.vec3(0.0)
        q = o + t * d - l.position[k]
        u = 2.0 * wp.dot(q, l.axis_u[k]) / wp.max(l.len_u[k], 1.0e-30)
        v = 2.0 * wp.dot(q, l.axis_v[k]) / wp.max(l.len_v[k], 1.0e-30)
        inside = wp.where(l.ellipse[k] != 0, u * u + v * v <= 1.0, wp.abs(u) <= 1.0 and wp.abs(v) <= 1.0)
        if not inside:
            return False, 0.0, wp.vec3(0.0)
        return True, t, strength * (l.eval_fac[k] * spread_attenuation(l, k, d))
    r = l.radius[k]
    if r <= 0.0:
        return False, 0.0, wp.vec3(0.0)
    centre = l.position[k]
    t = float(0.0)
    if l.is_sphere[k] != 0:
        to_centre = centre - o
        d_sq = wp.dot(to_centre, to_centre)
        d_cos = wp.dot(to_centre, d)
        if d_sq > r * r and d_cos < 0.0:
            return False, 0.0, wp.vec3(0.0)
        perp = to_centre - d_cos * d
        s_sq = wp.dot(perp, perp)
        if s_sq > r * r:
            return False, 0.0, wp.vec3(0.0)
        t = d_cos - wp.where(d_sq > r * r, 1.0, -1.0) * wp.sqrt(r * r - s_sq)
    else:
        disk_n = wp.normalize(o - centre)
        cos_angle = -wp.dot(disk_n, d)
        dp = wp.dot(o - centre, disk_n)
        if dp * cos_angle <= 0.0:
            return False, 0.0, wp.vec3(0.0)
        t = dp / cos_angle
        q = o + t * d - centre
        if wp.dot(q, q) >= r * r:
            return False, 0.0, wp.vec3(0.0)
    if t <= 0.0 or t >= t_max:
        return False, 0.0, wp.vec3(0.0)
    att = spot_attenuation(l, k, -d)
    return att > 0.0, t, strength * (l.eval_fac[k] * att)
