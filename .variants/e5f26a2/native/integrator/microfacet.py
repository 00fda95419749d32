"""GGX microfacet lobes and Fresnel terms, in Cycles' conventions (Blender 5.0's ``bsdf_microfacet.h`` and
``bsdf_util.h`` are the reference the renders are compared with).

Local frames have the normal on +z. ``alpha`` is the GGX width (roughness squared). Smith masking-shadowing
is the height-correlated form G = 1 / (1 + Lambda(wi) + Lambda(wo)); the lobe's pdf is the visible-normal
density (Heitz, "Sampling the GGX Distribution of Visible Normals", JCGT 2018) D G1(wi) / (4 cos_i) for
reflection and the Walter et al. 2007 Jacobian for refraction. Below ``SPECULAR_ALPHA2`` a lobe is a mirror
or a perfect refraction (sampled, never evaluated), as Cycles' ``roughness_is_almost_specular``.

Fresnel modes (``FRESNEL_*``): the real dielectric curve (coat); F82-tint conductors (Kutz et al., "Novel
aspects of the Adobe Standard Material"; Principled metallic); the generalized Schlick model remapped onto
the real dielectric curve (Principled specular and transmission, Glass BSDF): F = mix(f0, 1, s) with s the
real curve's position between its own F0 and 1; and none (Glossy BSDF: F = 1, the color is the weight).
"""

from __future__ import annotations

import warp as wp

from ..kernel_options import KERNEL_OPTIONS

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

SPECULAR_ALPHA2 = 2.0e-10  # alpha_x * alpha_y at or below which a lobe is singular (Cycles' threshold)
FRESNEL_NONE = 0
FRESNEL_DIELECTRIC = 1
FRESNEL_F82 = 2
FRESNEL_SCHLICK_IOR = 3


@wp.func
def ggx_D(alpha2: float, cos_nh: float, sin2_nh: float) -> float:
    """GGX's normal distribution from cos and sin^2 of the half vector's angle: sin^2 passed separately
    (from the sampled local half vector, or a cross product) keeps narrow lobes accurate where 1 - cos^2
    cancels in float32 (at alpha 0.006 it changed D by 1%, and sampled and evaluated pdfs disagreed)."""
    c2 = wp.min(cos_nh * cos_nh, 1.0)
    d = wp.max(sin2_nh, 0.0) + alpha2 * c2
    return alpha2 / (wp.pi * d * d)


@wp.func
def ggx_lambda(alpha2: float, cos_n: float) -> float:
    tan2 = wp.max(1.0 / (cos_n * cos_n) - 1.0, 0.0)
    return 0.5 * (wp.sqrt(1.0 + alpha2 * tan2) - 1.0)


@wp.func
def sample_vndf(wi: wp.vec3, alpha: float, u1: float, u2: float) -> wp.vec3:
    """A visible normal (local frame) for local direction ``wi`` (z > 0): Heitz 2018, isotropic."""
    v = wp.normalize(wp.vec3(alpha * wi[0], alpha * wi[1], wi[2]))
    lensq = v[0] * v[0] + v[1] * v[1]
    t1 = wp.vec3(1.0, 0.0, 0.0)
    if lensq > 1.0e-7:
        t1 = wp.vec3(-v[1], v[0], 0.0) / wp.sqrt(lensq)
    t2 = wp.cross(v, t1)
    r = wp.sqrt(u1)
    phi = 2.0 * wp.pi * u2
    x = r * wp.cos(phi)
    y = r * wp.sin(phi)
    s = 0.5 * (1.0 + v[2])
    y = (1.0 - s) * wp.sqrt(wp.max(1.0 - x * x, 0.0)) + s * y
    z = wp.sqrt(wp.max(1.0 - x * x - y * y, 0.0))
    h = x * t1 + y * t2 + z * v
    return wp.normalize(wp.vec3(alpha * h[0], alpha * h[1], wp.max(0.0, h[2])))


@wp.func
def fresnel_dielectric(cos_i: float, eta: float):
    """Unpolarised reflectance for relative IOR ``eta`` (far side over near side) and the refracted cosine
    (1 and 0 under total internal reflection); the sign of ``cos_i`` is ignored, as Cycles does (a refraction
    half vector out of a denser medium points away from the incident side)."""
    cos_i = wp.abs(cos_i)
    sin_t2 = (1.0 - cos_i * cos_i) / (eta * eta)
    if sin_t2 >= 1.0:
        return 1.0, 0.0
    cos_t = wp.sqrt(1.0 - sin_t2)
    rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (rs * rs + rp * rp), cos_t


@wp.func
def f0_from_ior(ior: float) -> float:
    r = (ior - 1.0) / (ior + 1.0)
    return r * r


@wp.func
def ior_from_f0(f0: float) -> float:
    s = wp.sqrt(wp.clamp(f0, 0.0, 0.99))
    return (1.0 + s) / (1.0 - s)


@wp.func
def fresnel_dielectric_fss(eta: float) -> float:
    """The cosine-weighted average of the dielectric reflectance (Kulla and Conty's fit, as Cycles)."""
    if eta < 1.0:
        return 0.997118 + eta * (0.1014 - eta * (0.965241 + eta * 0.130607))
    return (eta - 1.0) / (4.08567 + 1.00071 * eta)


@wp.func
def f82_tint_b(f0: wp.vec3, tint: wp.vec3) -> wp.vec3:
    """The F82-tint model's edge term: the Schlick curve times ``tint`` at cos = 1/7."""
    f = 6.0 / 7.0
    f5 = f * f * f * f * f
    schlick = f0 * (1.0 - f5) + wp.vec3(f5)
    return wp.cw_mul(schlick * (7.0 / (f5 * f)), wp.vec3(1.0) - tint)


@wp.func
def fresnel_f82(cos_i: float, f0: wp.vec3, b: wp.vec3) -> wp.vec3:
    s = wp.clamp(1.0 - cos_i, 0.0, 1.0)
    s5 = s * s * s * s * s
    f = f0 * (1.0 - s5) + wp.vec3(s5) - b * (cos_i * s5 * s)
    return wp.vec3(wp.clamp(f[0], 0.0, 1.0), wp.clamp(f[1], 0.0, 1.0), wp.clamp(f[2], 0.0, 1.0))


@wp.func
def fresnel_f82_fss(f0: wp.vec3, b: wp.vec3) -> wp.vec3:
    return f0 * (20.0 / 21.0) + wp.vec3(1.0 / 21.0) - b * (1.0 / 126.0)


@wp.func
def schlick_ior_position(cos_i: float, ior: float):
    """(s, cos_t) of the generalized Schlick model remapped onto the dielectric curve: s = (F - F0) / (1 - F0)
    for the real reflectance F of ``ior``, clamped to [0, 1]."""
    f, cos_t = fresnel_dielectric(cos_i, ior)
    f0 = f0_from_ior(ior)
    s = float(1.0)
    if f0 < 1.0:
        s = wp.clamp((f - f0) / (1.0 - f0), 0.0, 1.0)
    return s, cos_t


@wp.func
def refract(wi: wp.vec3, h: wp.vec3, cos_t: float, inv_eta: float) -> wp.vec3:
    """``wi`` (pointing away) refracted through microfacet ``h`` given the refracted cosine."""
    return (inv_eta * wp.dot(h, wi) - cos_t) * h - inv_eta * wi
