"""One microfacet lobe and the Lambertian lobe, evaluated and sampled in world space as Cycles does
(``bsdf_microfacet.h``'s eval and sample): ``eval`` values include the cosine of the outgoing direction
(BSDF times cos), pdfs are per solid angle, and ``wi`` points away from the surface on the normal's side.

A microfacet lobe is reflective, transmissive or both (``has_reflection``, ``has_transmission``); with both
it chooses between them by the Fresnel terms' averages, as Cycles' glass. ``eta`` is the IOR on the far side
over the near side (already inverted by the caller on back faces).
"""

from __future__ import annotations

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from .microfacet import (FRESNEL_DIELECTRIC, FRESNEL_F82, FRESNEL_NONE, SPECULAR_ALPHA2, fresnel_dielectric,
                         fresnel_f82, ggx_D, ggx_lambda, refract, sample_vndf, schlick_ior_position)

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

SINGULAR_PDF = 1.0e6  # the weight Cycles gives a mirror or perfect refraction's pdf, for MIS against lights


@wp.struct
class Microfacet:
    """A GGX lobe. ``f0``/``tint_r``/``tint_t``: by ``fresnel`` mode, F82's f0 and b in ``f0``/``tint_r``;
    the Schlick-IOR mode's f0, reflection tint and transmission tint; unused otherwise."""

    alpha: float
    eta: float
    fresnel: int
    f0: wp.vec3
    tint_r: wp.vec3
    tint_t: wp.vec3
    has_reflection: int
    has_transmission: int


@wp.func
def lobe_fresnel(lobe: Microfacet, cos_hi: float):
    """(reflectance, transmittance, refracted cosine) at a microfacet seen at ``cos_hi``."""
    r = wp.vec3(1.0)
    t = wp.vec3(0.0)
    cos_t = float(0.0)
    if lobe.fresnel == FRESNEL_NONE:
        f_tir, cos_t = fresnel_dielectric(cos_hi, lobe.eta)
        t = wp.vec3(wp.where(f_tir >= 1.0, 0.0, 1.0))  # no refraction under total internal reflection
    elif lobe.fresnel == FRESNEL_DIELECTRIC:
        f_real, cos_t = fresnel_dielectric(cos_hi, lobe.eta)
        r = wp.vec3(f_real)
        t = wp.vec3(1.0 - f_real)
    elif lobe.fresnel == FRESNEL_F82:
        r = fresnel_f82(cos_hi, lobe.f0, lobe.tint_r)
    else:
        s, cos_t = schlick_ior_position(cos_hi, lobe.eta)
        f_schlick = lobe.f0 * (1.0 - s) + wp.vec3(s)
        r = wp.cw_mul(f_schlick, lobe.tint_r)
        t = wp.cw_mul(wp.vec3(1.0) - f_schlick, lobe.tint_t)
        if cos_t <= 0.0:  # total internal reflection
            t = wp.vec3(0.0)
    r = r * float(lobe.has_reflection)
    t = t * float(lobe.has_transmission)
    return r, t, cos_t


@wp.func
def average(c: wp.vec3) -> float:
    return (c[0] + c[1] + c[2]) / 3.0


@wp.func
def microfacet_eval(lobe: Microfacet, n: wp.vec3, wi: wp.vec3, wo: wp.vec3):
    """(BSDF times cos_o, pdf) of a rough lobe; zero for singular lobes (only sampled)."""
    cos_ni = wp.dot(n, wi)
    cos_no = wp.dot(n, wo)
    alpha2 = lobe.alpha * lobe.alpha
    transmit = cos_no < 0.0
    if cos_ni <= 0.0 or alpha2 <= SPECULAR_ALPHA2:
        return wp.vec3(0.0), 0.0
    if (transmit and lobe.has_transmission == 0) or ((not transmit) and lobe.has_reflection == 0):
        return wp.vec3(0.0), 0.0
    h = wi + wo
    if transmit:
        h = -(lobe.eta * wo + wi)
    len_h = wp.length(h)
    if len_h <= 0.0:
        return wp.vec3(0.0), 0.0
    h = h / len_h
    cos_hi = wp.dot(h, wi)
    r, t, cos_t = lobe_fresnel(lobe, cos_hi)
    if average(r + t) <= 0.0:
        return wp.vec3(0.0), 0.0
    nxh = wp.cross(n, h)
    d = ggx_D(alpha2, wp.dot(n, h), wp.dot(nxh, nxh))
    lambda_i = ggx_lambda(alpha2, cos_ni)
    lambda_o = ggx_lambda(alpha2, cos_no)
    common = d / cos_ni * 0.25
    if transmit:
        common = d / cos_ni * (lobe.eta / len_h) * (lobe.eta / len_h) * wp.abs(cos_hi * wp.dot(h, wo))
    pdf_reflect = average(r) / average(r + t)
    lobe_pdf = wp.where(transmit, 1.0 - pdf_reflect, pdf_reflect)
    value = wp.where(transmit, t, r) * (common / (1.0 + lambda_o + lambda_i))
    return value, common * lobe_pdf / (1.0 + lambda_i)


@wp.func
def tangent_frame(n: wp.vec3):
    """Two unit tangents completing ``n`` (Duff et al. 2017, branchless)."""
    sign = wp.where(n[2] < 0.0, -1.0, 1.0)
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    return wp.vec3(1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0]), wp.vec3(b, sign + n[1] * n[1] * a, -n[1])


@wp.func
def microfacet_sample(lobe: Microfacet, n: wp.vec3, ng: wp.vec3, wi: wp.vec3, u1: float, u2: float, u3: float):
    """(wo, BSDF times cos_o, pdf, transmitted, singular); pdf 0 when nothing valid was drawn. Singular lobes
    give value and pdf both scaled by SINGULAR_PDF (their ratio is the throughput weight)."""
    cos_ni = wp.dot(n, wi)
    nothing = wp.vec3(0.0)
    if cos_ni <= 0.0:
        return nothing, nothing, 0.0, False, False
    alpha2 = lobe.alpha * lobe.alpha
    singular = alpha2 <= SPECULAR_ALPHA2
    h = n
    cos_nh = float(1.0)
    sin2_nh = float(0.0)
    if not singular:
        tx, ty = tangent_frame(n)
        local_h = sample_vndf(wp.vec3(wp.dot(tx, wi), wp.dot(ty, wi), cos_ni), lobe.alpha, u1, u2)
        h = local_h[0] * tx + local_h[1] * ty + local_h[2] * n
        cos_nh = local_h[2]
        sin2_nh = local_h[0] * local_h[0] + local_h[1] * local_h[1]
    cos_hi = wp.dot(h, wi)
    r, t, cos_t = lobe_fresnel(lobe, cos_hi)
    total = average(r + t)
    if total <= 0.0:
        return nothing, nothing, 0.0, False, False
    pdf_reflect = average(r) / total
    transmit = u3 >= pdf_reflect
    wo = 2.0 * cos_hi * h - wi
    if transmit:
        wo = refract(wi, h, cos_t, 1.0 / lobe.eta)
    cos_no = wp.dot(n, wo)
    if (wp.dot(ng, wo) < 0.0) != transmit or (cos_no < 0.0) != transmit:
        return nothing, nothing, 0.0, False, False
    value = r
    pdf = pdf_reflect
    if transmit:
        value = t
        pdf = 1.0 - pdf_reflect
        singular = singular or wp.abs(lobe.eta - 1.0) < 1.0e-4
    if singular:
        return wo, value * SINGULAR_PDF, pdf * SINGULAR_PDF, transmit, True
    d = ggx_D(alpha2, cos_nh, sin2_nh)
    lambda_o = ggx_lambda(alpha2, cos_no)
    lambda_i = ggx_lambda(alpha2, cos_ni)
    common = d / cos_ni * 0.25
    if transmit:
        denom = cos_hi / lobe.eta - cos_t
        common = d / cos_ni * wp.abs(cos_hi * cos_t) / (denom * denom)
    return wo, value * (common / (1.0 + lambda_i + lambda_o)), pdf * common / (1.0 + lambda_i), transmit, False


@wp.func
def diffuse_eval(n: wp.vec3, wo: wp.vec3):
    c = wp.max(wp.dot(n, wo), 0.0) / wp.pi
    return c, c


@wp.func
def diffuse_sample(n: wp.vec3, ng: wp.vec3, u1: float, u2: float):
    """(wo, cos_o / pi, pdf): cosine-weighted about ``n``, refused (pdf 0) below the geometric surface."""
    r = wp.sqrt(u1)
    phi = 2.0 * wp.pi * u2
    tx, ty = tangent_frame(n)
    wo = wp.normalize(r * wp.cos(phi) * tx + r * wp.sin(phi) * ty + wp.sqrt(wp.max(0.0, 1.0 - u1)) * n)
    c = wp.max(wp.dot(n, wo), 0.0) / wp.pi
    if wp.dot(ng, wo) <= 0.0:
        return wo, 0.0, 0.0
    return wo, c, c
