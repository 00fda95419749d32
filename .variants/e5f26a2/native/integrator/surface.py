"""The BSDF at a shading point: a material's closure (``scene.arrays.Closure``) turned into weighted lobes as
Cycles' SVM does it (Blender 5.0, ``svm/closure.h``), then evaluated and sampled the way Cycles' integrator
combines closures (``surface_shader.h``: a lobe picked by its sample weight, the others evaluated beside it,
the pdf the sample-weighted mean).

The Principled BSDF is layered top down, each layer attenuating what lies below it by its directional albedo
(``closure_layering_weight``): alpha (a transparent lobe of weight 1 - alpha) → coat (dielectric GGX, its
tint by Beer's law along the refracted view ray) → emission → metallic (F82-tint GGX) → transmission (GGX
glass, the base color's square root on refraction) → specular (GGX with the dielectric Fresnel curve remapped
to F0 · specular tint, F0 scaled by the specular IOR level) → diffuse (Lambert). Multiscatter GGX (the default
distribution) compensates every GGX lobe's lost energy from ``energy_tables`` (Turquin's scale 1 / E, with
Kulla and Conty's multi-bounce Fresnel darkening for colored lobes). The Diffuse, Glossy, Glass, Transparent
and Emission shader nodes are closures of their own kinds with the same lobes.
"""

from __future__ import annotations

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from .energy_tables import EnergyTables, ior_axis, read_1d, read_2d, read_3d
from .lobes import Microfacet, average, diffuse_eval, diffuse_sample, microfacet_eval, microfacet_sample
from .microfacet import (FRESNEL_DIELECTRIC, FRESNEL_F82, FRESNEL_NONE, FRESNEL_SCHLICK_IOR, f0_from_ior,
                         f82_tint_b, fresnel_dielectric_fss, fresnel_f82_fss, ggx_lambda, ior_from_f0)

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

CLOSURE_PRINCIPLED = 0
CLOSURE_DIFFUSE = 1
CLOSURE_GLOSSY = 2
CLOSURE_GLASS = 3
CLOSURE_TRANSPARENT = 4
CLOSURE_EMISSION = 5
WEIGHT_CUTOFF = 1.0e-5  # Cycles' CLOSURE_WEIGHT_CUTOFF: lighter closures are left out

LOBE_NONE = 0
LOBE_DIFFUSE = 1
LOBE_SPECULAR = 2
LOBE_METAL = 3
LOBE_GLASS = 4
LOBE_COAT = 5
LOBE_TRANSPARENT = 6
# Sampled-direction labels (Cycles' LABEL_*): which bounce limit a scattering event counts against.
LABEL_REFLECT = 1
LABEL_TRANSMIT = 2
LABEL_DIFFUSE = 4
LABEL_GLOSSY = 8
LABEL_SINGULAR = 16
LABEL_TRANSPARENT = 32
Vec6 = wp.types.vector(length=6, dtype=float)  # the lobes' sample weights, in LOBE_* order from LOBE_DIFFUSE


@wp.struct
class Closures:
    """Every material's closures on the device (``materials.MaterialTable`` packs them): material m owns
    closures [first[m], first[m] + count[m]), each with its mix weight; parameters per closure."""

    first: wp.array(dtype=int)
    count: wp.array(dtype=int)
    kind: wp.array(dtype=int)
    weight: wp.array(dtype=float)
    multiscatter: wp.array(dtype=int)
    base_color: wp.array(dtype=wp.vec3)
    metallic: wp.array(dtype=float)
    roughness: wp.array(dtype=float)
    ior: wp.array(dtype=float)
    specular_level: wp.array(dtype=float)
    specular_tint: wp.array(dtype=wp.vec3)
    transmission: wp.array(dtype=float)
    coat_weight: wp.array(dtype=float)
    coat_roughness: wp.array(dtype=float)
    coat_ior: wp.array(dtype=float)
    coat_tint: wp.array(dtype=wp.vec3)
    alpha: wp.array(dtype=float)
    emission: wp.array(dtype=wp.vec3)
    bump_correction: wp.array(dtype=int)  # the material's Bump Map Correction (Cycles' default: on)


@wp.struct
class VaryingInputs:
    """The closure inputs that textures can vary from one shading point to the next (``texturing``); the
    closure's constants where they are not textured."""

    base_color: wp.vec3
    roughness: float
    metallic: float
    alpha: float
    emission: wp.vec3


@wp.func
def constant_inputs(c: Closures, k: int) -> VaryingInputs:
    v = VaryingInputs()
    v.base_color = c.base_color[k]
    v.roughness = c.roughness[k]
    v.metallic = c.metallic[k]
    v.alpha = c.alpha[k]
    v.emission = c.emission[k]
    return v


@wp.struct
class Bsdf:
    """The lobes of one closure at one shading point, for one view direction: weights (color, energy
    compensation included), sample weights and the lobes' parameters. Normals face the view: ``n`` the
    closure's (normal-mapped), ``n_glossy`` the microfacet lobes' (``n`` bent so that its mirror reflection
    stays above the surface, Cycles' bump map correction), ``n_smooth`` the interpolated one."""

    n: wp.vec3
    n_glossy: wp.vec3
    n_smooth: wp.vec3
    bump_correction: int
    ng: wp.vec3
    diffuse_w: wp.vec3
    diffuse_s: float
    specular: Microfacet
    specular_w: wp.vec3
    specular_s: float
    metal: Microfacet
    metal_w: wp.vec3
    metal_s: float
    glass: Microfacet
    glass_w: wp.vec3
    glass_s: float
    coat: Microfacet
    coat_w: wp.vec3
    coat_s: float
    transparent_w: wp.vec3
    transparent_s: float
    emission: wp.vec3
    energy_specular: float
    energy_metal: float
    energy_glass: float
    energy_coat: float


@wp.func
def clamp_color(c: wp.vec3) -> wp.vec3:
    return wp.vec3(wp.clamp(c[0], 0.0, 1.0), wp.clamp(c[1], 0.0, 1.0), wp.clamp(c[2], 0.0, 1.0))


@wp.func
def max_component(c: wp.vec3) -> float:
    return wp.max(c[0], wp.max(c[1], c[2]))


@wp.func
def reflect_lobe(alpha: float, eta: float, fresnel: int, f0: wp.vec3, tint_r: wp.vec3) -> Microfacet:
    lobe = Microfacet()
    lobe.alpha = alpha
    lobe.eta = eta
    lobe.fresnel = fresnel
    lobe.f0 = f0
    lobe.tint_r = tint_r
    lobe.tint_t = wp.vec3(0.0)
    lobe.has_reflection = 1
    lobe.has_transmission = 0
    return lobe


@wp.func
def albedo_estimate(t: EnergyTables, lobe: Microfacet, cos_ni: float, with_transmission: bool) -> wp.vec3:
    """The lobe's Fresnel-weighted albedo seen from ``cos_ni`` (``bsdf_microfacet_estimate_albedo``)."""
    rough = wp.sqrt(lobe.alpha)
    r = wp.vec3(1.0)
    tr = wp.vec3(0.0)
    if lobe.fresnel == FRESNEL_SCHLICK_IOR:
        s_ior = read_3d(t.data, rough, cos_ni, ior_axis(lobe.eta), t.ggx_schlick_ior_s, 16)
        f_schlick = lobe.f0 * (1.0 - s_ior) + wp.vec3(s_ior)
        r = wp.cw_mul(f_schlick, lobe.tint_r)
        tr = wp.cw_mul(wp.vec3(1.0) - f_schlick, lobe.tint_t)
    elif lobe.fresnel == FRESNEL_F82:
        s5 = read_2d(t.data, rough, cos_ni, t.ggx_schlick5_s, 16, 16)
        r = lobe.f0 * (1.0 - s5) + wp.vec3(s5)
    elif lobe.fresnel == FRESNEL_DIELECTRIC and lobe.eta > 1.0:
        s_real = read_3d(t.data, rough, cos_ni, ior_axis(lobe.eta), t.ggx_schlick_ior_s, 16)
        f_real = f0_from_ior(lobe.eta) * (1.0 - s_real) + s_real
        r = wp.vec3(f_real)
        tr = wp.vec3(1.0 - f_real)
    r = r * float(lobe.has_reflection)
    tr = tr * float(lobe.has_transmission)
    if with_transmission:
        return r + tr
    return r


@wp.func
def energy_compensation(t: EnergyTables, lobe: Microfacet, cos_ni: float, fss: wp.vec3):
    """(energy scale, darkening) of a multiscatter GGX lobe (``microfacet_ggx_preserve_energy``): the BSDF is
    scaled by 1 / E(mu) and its weight by the multi-bounce Fresnel's darkening for a colored ``fss``."""
    rough = wp.sqrt(lobe.alpha)
    e = float(1.0)
    e_avg = float(1.0)
    if lobe.has_transmission != 0:
        if lobe.eta >= 1.0:
            z = ior_axis(lobe.eta)
            e = read_3d(t.data, rough, cos_ni, z, t.ggx_glass_E, 16)
            e_avg = read_2d(t.data, rough, z, t.ggx_glass_Eavg, 16, 16)
        else:
            z = ior_axis(1.0 / lobe.eta)
            e = read_3d(t.data, rough, cos_ni, z, t.ggx_glass_inv_E, 16)
            e_avg = read_2d(t.data, rough, z, t.ggx_glass_inv_Eavg, 16, 16)
    else:
        e = read_2d(t.data, rough, cos_ni, t.ggx_E, 32, 32)
        e_avg = read_1d(t.data, rough, t.ggx_Eavg, 32)
    e = wp.max(e, 1.0e-6)
    missing = (1.0 - e) / e
    scale = 1.0 + missing
    darkening = wp.vec3(1.0)
    if fss[0] != 1.0 or fss[1] != 1.0 or fss[2] != 1.0:
        fms = wp.cw_div(fss * e_avg, wp.vec3(1.0) - fss * (1.0 - e_avg))
        darkening = (wp.vec3(1.0) + fms * missing) / scale
    return scale, darkening


@wp.func
def empty_bsdf(n: wp.vec3, ng: wp.vec3) -> Bsdf:
    b = Bsdf()
    b.n = n
    b.n_glossy = n
    b.n_smooth = n
    b.bump_correction = 0
    b.ng = ng
    b.diffuse_w = wp.vec3(0.0)
    b.specular_w = wp.vec3(0.0)
    b.metal_w = wp.vec3(0.0)
    b.glass_w = wp.vec3(0.0)
    b.coat_w = wp.vec3(0.0)
    b.transparent_w = wp.vec3(0.0)
    b.emission = wp.vec3(0.0)
    b.diffuse_s = 0.0
    b.specular_s = 0.0
    b.metal_s = 0.0
    b.glass_s = 0.0
    b.coat_s = 0.0
    b.transparent_s = 0.0
    b.energy_specular = 1.0
    b.energy_metal = 1.0
    b.energy_glass = 1.0
    b.energy_coat = 1.0
    blank = reflect_lobe(0.0, 1.0, FRESNEL_NONE, wp.vec3(0.0), wp.vec3(1.0))
    b.specular = blank
    b.metal = blank
    b.glass = blank
    b.coat = blank
    return b


@wp.func
def glass_lobe(alpha: float, eta: float, f0: wp.vec3, tint_r: wp.vec3, tint_t: wp.vec3) -> Microfacet:
    lobe = reflect_lobe(alpha, eta, FRESNEL_SCHLICK_IOR, clamp_color(f0), tint_r)
    lobe.tint_t = tint_t
    lobe.has_transmission = 1
    return lobe


@wp.func
def set_glass(b: Bsdf, t: EnergyTables, lobe: Microfacet, weight: wp.vec3, cos_ni: float, multiscatter: int) -> Bsdf:
    b.glass = lobe
    b.glass_s = average(weight) * average(albedo_estimate(t, lobe, cos_ni, True))
    b.glass_w = weight
    if multiscatter != 0:
        scale, darkening = energy_compensation(t, lobe, cos_ni, lobe.tint_t)
        b.energy_glass = scale
        b.glass_w = wp.cw_mul(weight, darkening)
        b.glass_s = b.glass_s * average(darkening)
    return b


@wp.func
def principled_bsdf(c: Closures, k: int, v: VaryingInputs, t: EnergyTables, b: Bsdf, wi: wp.vec3,
                    backfacing: bool, scale: float) -> Bsdf:
    """The Principled BSDF's lobes (closure k of kind CLOSURE_PRINCIPLED, inputs ``v``) with its weight
    times ``scale``, into ``b`` (normals set)."""
    cos_ni = wp.clamp(wp.dot(b.n_glossy, wi), 0.0, 1.0)
    weight = wp.vec3(scale)
    multiscatter = c.multiscatter[k]
    base = wp.vec3(wp.max(v.base_color[0], 0.0), wp.max(v.base_color[1], 0.0), wp.max(v.base_color[2], 0.0))
    clamped_base = clamp_color(base)
    roughness = wp.clamp(v.roughness, 0.0, 1.0)
    alpha = roughness * roughness
    ior = wp.max(c.ior[k], 1.0e-5)
    metallic = wp.clamp(v.metallic, 0.0, 1.0)
    transmission = wp.clamp(c.transmission[k], 0.0, 1.0)
    spec_tint = c.specular_tint[k]
    opacity = wp.clamp(v.alpha, 0.0, 1.0)
    if opacity < 1.0:
        b.transparent_w = weight * (1.0 - opacity)
        b.transparent_s = average(b.transparent_w)
        weight = weight * opacity
    coat_weight = wp.max(c.coat_weight[k], 0.0)
    if coat_weight > WEIGHT_CUTOFF:
        coat_rough = wp.clamp(c.coat_roughness[k], 0.0, 1.0)
        coat_ior = wp.max(c.coat_ior[k], 1.0)
        coat = reflect_lobe(coat_rough * coat_rough, coat_ior, FRESNEL_DIELECTRIC, wp.vec3(0.0), wp.vec3(1.0))
        w = weight * coat_weight
        b.coat_s = average(w) * average(albedo_estimate(t, coat, cos_ni, True))
        scale_e, darkening = energy_compensation(t, coat, cos_ni, wp.vec3(fresnel_dielectric_fss(coat_ior)))
        b.energy_coat = scale_e
        w = wp.cw_mul(w, darkening)
        b.coat_s = b.coat_s * average(darkening)
        b.coat = coat
        b.coat_w = w
        albedo = wp.cw_mul(w, albedo_estimate(t, coat, cos_ni, False))
        weight = weight * wp.clamp(1.0 - max_component(wp.cw_div(albedo, weight)), 0.0, 1.0)
        tint = c.coat_tint[k]
        if tint[0] != 1.0 or tint[1] != 1.0 or tint[2] != 1.0:
            cos_t = wp.sqrt(1.0 - (1.0 - cos_ni * cos_ni) / (coat_ior * coat_ior))
            depth = 1.0 / cos_t
            absorbed = wp.vec3(wp.pow(wp.max(tint[0], 0.0), depth), wp.pow(wp.max(tint[1], 0.0), depth),
                               wp.pow(wp.max(tint[2], 0.0), depth))
            weight = wp.cw_mul(weight, wp.vec3(1.0) * (1.0 - coat_weight) + absorbed * coat_weight)
    b.emission = wp.cw_mul(v.emission, weight)
    if metallic > WEIGHT_CUTOFF:
        f82 = wp.vec3(wp.min(spec_tint[0], 1.0), wp.min(spec_tint[1], 1.0), wp.min(spec_tint[2], 1.0))
        bterm = wp.vec3(0.0)
        if f82[0] != 1.0 or f82[1] != 1.0 or f82[2] != 1.0:
            bterm = f82_tint_b(clamped_base, f82)
        metal = reflect_lobe(alpha, 1.0, FRESNEL_F82, clamped_base, bterm)
        w = weight * metallic
        b.metal_s = average(w) * average(albedo_estimate(t, metal, cos_ni, True))
        if multiscatter != 0:
            scale_e, darkening = energy_compensation(t, metal, cos_ni, fresnel_f82_fss(clamped_base, bterm))
            b.energy_metal = scale_e
            w = wp.cw_mul(w, darkening)
            b.metal_s = b.metal_s * average(darkening)
        b.metal = metal
        b.metal_w = w
        weight = weight * (1.0 - metallic)
    if transmission > WEIGHT_CUTOFF:
        eta = wp.where(backfacing, 1.0 / ior, ior)
        sq = wp.vec3(wp.sqrt(clamped_base[0]), wp.sqrt(clamped_base[1]), wp.sqrt(clamped_base[2]))
        lobe = glass_lobe(alpha, eta, f0_from_ior(ior) * spec_tint, wp.vec3(1.0), sq)
        b = set_glass(b, t, lobe, weight * transmission, cos_ni, multiscatter)
        weight = weight * (1.0 - transmission)
    eta = ior
    f0 = f0_from_ior(eta)
    level = wp.max(c.specular_level[k], 0.0)
    if level != 0.5:
        f0 = f0 * 2.0 * level
        eta = ior_from_f0(f0)
        if ior < 1.0:
            eta = 1.0 / eta
    if eta != 1.0:
        tint = wp.vec3(wp.max(spec_tint[0], 0.0), wp.max(spec_tint[1], 0.0), wp.max(spec_tint[2], 0.0))
        spec = reflect_lobe(alpha, eta, FRESNEL_SCHLICK_IOR, tint * f0, wp.vec3(1.0))
        spec.f0 = clamp_color(spec.f0)
        w = weight
        b.specular_s = average(w) * average(albedo_estimate(t, spec, cos_ni, True))
        if multiscatter != 0:
            f0_real = f0_from_ior(eta)
            s = wp.clamp((fresnel_dielectric_fss(eta) - f0_real) / (1.0 - f0_real), 0.0, 1.0)
            scale_e, darkening = energy_compensation(t, spec, cos_ni, spec.f0 * (1.0 - s) + wp.vec3(s))
            b.energy_specular = scale_e
            w = wp.cw_mul(w, darkening)
            b.specular_s = b.specular_s * average(darkening)
        b.specular = spec
        b.specular_w = w
        albedo = wp.cw_mul(w, albedo_estimate(t, spec, cos_ni, False))
        weight = weight * wp.clamp(1.0 - max_component(wp.cw_div(albedo, weight)), 0.0, 1.0)
    b.diffuse_w = wp.cw_mul(base, weight)
    b.diffuse_s = average(b.diffuse_w)
    return b


@wp.func
def valid_specular_normal(ng: wp.vec3, wi: wp.vec3, n: wp.vec3) -> wp.vec3:
    """``n`` turned towards ``ng`` just enough that the mirror reflection of ``wi`` about it rises at least
    min(0.9 cos, 0.01) above the surface (Cycles' ``ensure_valid_specular_reflection``): solving
    dot(2 dot(n', wi) n' - wi, ng) = t for n' in the plane of ``ng`` and ``n``, a quadratic in n'.z^2."""
    reflected = 2.0 * wp.dot(n, wi) * n - wi
    iz = wp.dot(wi, ng)
    threshold = wp.min(0.9 * iz, 0.01)
    if wp.dot(ng, reflected) >= threshold:
        return n
    x = n - wp.dot(n, ng) * ng
    len_x = wp.length(x)
    if len_x <= 0.0:
        return n
    x = x / len_x
    ix = wp.dot(wi, x)
    a = ix * ix + iz * iz
    b = 2.0 * (a + iz * threshold)
    c = (threshold + iz) * (threshold + iz)
    root = wp.sqrt(wp.max(b * b - 4.0 * a * c, 0.0))
    nz2 = wp.where(ix < 0.0, 0.25 * (b + root) / a, 0.25 * (b - root) / a)
    return wp.sqrt(wp.max(1.0 - nz2, 0.0)) * x + wp.sqrt(wp.max(nz2, 0.0)) * ng


@wp.func
def closure_bsdf(c: Closures, k: int, v: VaryingInputs, t: EnergyTables, n: wp.vec3, n_smooth: wp.vec3,
                 ng: wp.vec3, wi: wp.vec3, backfacing: bool, scale: float) -> Bsdf:
    """Closure k's lobes for inputs ``v`` at a point of closure normal ``n`` (``n_smooth`` before normal
    mapping), its weight scaled by ``scale`` (the closure-choice probability's inverse)."""
    b = empty_bsdf(n, ng)
    b.n_smooth = n_smooth
    b.bump_correction = c.bump_correction[k]
    if b.bump_correction != 0 and wp.dot(n, ng) < 1.0 - 1.0e-7:
        b.n_glossy = valid_specular_normal(ng, wi, n)
    kind = c.kind[k]
    if kind == CLOSURE_PRINCIPLED:
        return principled_bsdf(c, k, v, t, b, wi, backfacing, scale)
    tint = v.base_color
    tint = wp.vec3(wp.max(tint[0], 0.0), wp.max(tint[1], 0.0), wp.max(tint[2], 0.0))
    color = tint * scale
    cos_ni = wp.clamp(wp.dot(b.n_glossy, wi), 0.0, 1.0)
    roughness = wp.clamp(v.roughness, 0.0, 1.0)
    if kind == CLOSURE_DIFFUSE:
        b.diffuse_w = color
        b.diffuse_s = average(color)
    elif kind == CLOSURE_GLOSSY:  # constant Fresnel: the color is the weight
        metal = reflect_lobe(roughness * roughness, 1.0, FRESNEL_NONE, wp.vec3(1.0), wp.vec3(1.0))
        b.metal = metal
        b.metal_w = color
        b.metal_s = average(color)
        if c.multiscatter[k] != 0:
            scale_e, darkening = energy_compensation(t, metal, cos_ni, tint)
            b.energy_metal = scale_e
            b.metal_w = wp.cw_mul(color, darkening)
            b.metal_s = b.metal_s * average(darkening)
    elif kind == CLOSURE_GLASS:
        ior = wp.max(c.ior[k], 1.0e-5)
        lobe = glass_lobe(roughness * roughness, wp.where(backfacing, 1.0 / ior, ior), wp.vec3(f0_from_ior(ior)),
                          tint, tint)
        b = set_glass(b, t, lobe, wp.vec3(scale), cos_ni, c.multiscatter[k])
    elif kind == CLOSURE_TRANSPARENT:
        b.transparent_w = color
        b.transparent_s = average(color)
    elif kind == CLOSURE_EMISSION:
        b.emission = v.emission * scale
    return b


@wp.func
def bump_shadowing(b: Bsdf, n: wp.vec3, wo: wp.vec3, diffuse: bool, is_eval: bool) -> float:
    """Cycles' ``bump_shadowing_term`` for a lobe of normal ``n`` that differs from the smooth normal: no light
    through the back of the smooth surface (both normals and ``wo`` must agree on a side; evaluations and
    diffuse lobes), and for diffuse lobes with bump map correction a GGX shadowing of roughness growing with
    the normals' deviation, which hides the terminator a normal map draws."""
    if wp.dot(n, b.n_smooth) >= 1.0 - 1.0e-7:
        return 1.0
    cos_si = wp.dot(b.n_smooth, wo)
    cos_sn = wp.dot(b.n_smooth, n)
    if cos_si * cos_sn * wp.dot(n, wo) < 0.0 and (is_eval or diffuse):
        return 0.0
    if not diffuse or b.bump_correction == 0:
        return 1.0
    cos_i = wp.abs(cos_si)
    cos_d = wp.abs(cos_sn)
    if cos_d >= 1.0 or cos_i >= 1.0:
        return 1.0
    if cos_i < 1.0e-6:
        return 0.0
    bump_alpha2 = wp.clamp(0.125 * (1.0 / (cos_d * cos_d) - 1.0), 0.0, 1.0)
    return 1.0 / (1.0 + ggx_lambda(bump_alpha2, cos_i))


@wp.func
def bsdf_eval(b: Bsdf, wi: wp.vec3, wo: wp.vec3):
    """(sum of weight x BSDF x cos_o over the lobes, sample-weighted mean pdf) for directions ``wi``, ``wo``."""
    total = wp.vec3(0.0)
    pdf_sum = float(0.0)
    s_sum = b.diffuse_s + b.specular_s + b.metal_s + b.glass_s + b.coat_s + b.transparent_s
    if b.diffuse_s > 0.0:
        vd, pd = diffuse_eval(b.n, wo)
        total += b.diffuse_w * (vd * bump_shadowing(b, b.n, wo, True, True))
        pdf_sum += pd * b.diffuse_s
    glossy = bump_shadowing(b, b.n_glossy, wo, False, True)
    if b.specular_s > 0.0:
        v, p = microfacet_eval(b.specular, b.n_glossy, wi, wo)
        total += wp.cw_mul(b.specular_w, v) * (b.energy_specular * glossy)
        pdf_sum += p * b.specular_s
    if b.metal_s > 0.0:
        v, p = microfacet_eval(b.metal, b.n_glossy, wi, wo)
        total += wp.cw_mul(b.metal_w, v) * (b.energy_metal * glossy)
        pdf_sum += p * b.metal_s
    if b.glass_s > 0.0:
        v, p = microfacet_eval(b.glass, b.n_glossy, wi, wo)
        total += wp.cw_mul(b.glass_w, v) * (b.energy_glass * glossy)
        pdf_sum += p * b.glass_s
    if b.coat_s > 0.0:
        v, p = microfacet_eval(b.coat, b.n_glossy, wi, wo)
        total += wp.cw_mul(b.coat_w, v) * (b.energy_coat * glossy)
        pdf_sum += p * b.coat_s
    if s_sum <= 0.0:
        return wp.vec3(0.0), 0.0
    return total, pdf_sum / s_sum


@wp.func
def bsdf_sample(b: Bsdf, wi: wp.vec3, u1: float, u2: float, u3: float):
    """(wo, weight x BSDF x cos_o, pdf, label): a lobe picked by sample weight (``u3``, then rescaled for the
    lobe's own choice), the value and pdf over every lobe as Cycles' one-sample MIS; label 0: none."""
    s_sum = b.diffuse_s + b.specular_s + b.metal_s + b.glass_s + b.coat_s + b.transparent_s
    nothing = wp.vec3(0.0)
    if s_sum <= 0.0:
        return nothing, nothing, 0.0, 0
    r = u3 * s_sum
    lobe = int(LOBE_NONE)
    chosen_s = float(0.0)
    partial = float(0.0)
    weights = Vec6(b.diffuse_s, b.specular_s, b.metal_s, b.glass_s, b.coat_s, b.transparent_s)
    for i in range(6):
        s_i = weights[i]
        if lobe == LOBE_NONE and s_i > 0.0 and (r < partial + s_i or i == 5):
            lobe = i + 1  # LOBE_DIFFUSE .. LOBE_TRANSPARENT in the order above
            chosen_s = s_i
        if lobe == LOBE_NONE:
            partial += s_i
    if lobe == LOBE_NONE:
        return nothing, nothing, 0.0, 0
    u3 = wp.clamp((r - partial) / chosen_s, 0.0, 1.0 - 1.0e-7)
    wo = wp.vec3(0.0)
    value = wp.vec3(0.0)
    pdf = float(0.0)
    label = int(0)
    transmit = bool(False)
    singular = bool(False)
    if lobe == LOBE_DIFFUSE:
        wo, vd, pdf = diffuse_sample(b.n, b.ng, u1, u2)
        value = b.diffuse_w * (vd * bump_shadowing(b, b.n, wo, True, False))
        label = LABEL_REFLECT | LABEL_DIFFUSE
    elif lobe == LOBE_TRANSPARENT:
        wo = -wi
        value = b.transparent_w * 1.0e6
        pdf = 1.0e6
        label = LABEL_TRANSMIT | LABEL_TRANSPARENT
        singular = True
    else:
        m = b.specular
        w = b.specular_w * b.energy_specular
        if lobe == LOBE_METAL:
            m = b.metal
            w = b.metal_w * b.energy_metal
        elif lobe == LOBE_GLASS:
            m = b.glass
            w = b.glass_w * b.energy_glass
        elif lobe == LOBE_COAT:
            m = b.coat
            w = b.coat_w * b.energy_coat
        wo, v, pdf, transmit, singular = microfacet_sample(m, b.n_glossy, b.ng, wi, u1, u2, u3)
        value = wp.cw_mul(w, v)
        label = wp.where(transmit, LABEL_TRANSMIT, LABEL_REFLECT) | wp.where(singular, LABEL_SINGULAR, LABEL_GLOSSY)
    if pdf <= 0.0:
        return nothing, nothing, 0.0, 0
    # the other lobes' values and pdfs at wo (Cycles' _surface_shader_bsdf_eval_mis skips the sampled one)
    pdf_sum = pdf * chosen_s
    glossy = bump_shadowing(b, b.n_glossy, wo, False, True)
    if lobe != LOBE_DIFFUSE and b.diffuse_s > 0.0:
        vd, pd = diffuse_eval(b.n, wo)
        value += b.diffuse_w * (vd * bump_shadowing(b, b.n, wo, True, True))
        pdf_sum += pd * b.diffuse_s
    if lobe != LOBE_SPECULAR and b.specular_s > 0.0:
        v, p = microfacet_eval(b.specular, b.n_glossy, wi, wo)
        value += wp.cw_mul(b.specular_w, v) * (b.energy_specular * glossy)
        pdf_sum += p * b.specular_s
    if lobe != LOBE_METAL and b.metal_s > 0.0:
        v, p = microfacet_eval(b.metal, b.n_glossy, wi, wo)
        value += wp.cw_mul(b.metal_w, v) * (b.energy_metal * glossy)
        pdf_sum += p * b.metal_s
    if lobe != LOBE_GLASS and b.glass_s > 0.0:
        v, p = microfacet_eval(b.glass, b.n_glossy, wi, wo)
        value += wp.cw_mul(b.glass_w, v) * (b.energy_glass * glossy)
        pdf_sum += p * b.glass_s
    if lobe != LOBE_COAT and b.coat_s > 0.0:
        v, p = microfacet_eval(b.coat, b.n_glossy, wi, wo)
        value += wp.cw_mul(b.coat_w, v) * (b.energy_coat * glossy)
        pdf_sum += p * b.coat_s
    return wo, value, pdf_sum / s_sum, label
