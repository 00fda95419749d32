"""The BSDF of every closure kind (``surface``): what ``bsdf_sample`` returns must be what ``bsdf_eval`` says
of the same directions (multiple importance sampling weighs one by the other, so a mismatch is a bias), the
estimate of its albedo by sampling must equal the estimate by uniform directions through ``bsdf_eval``, and
white closures must neither gain nor (with multiscatter compensation) lose energy in a white furnace.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from native.integrator.energy_tables import EnergyTables, energy_tables
from native.integrator.materials import pack_closures
from native.integrator.surface import (LABEL_SINGULAR, Closures, bsdf_eval, bsdf_sample, closure_bsdf,
                                      constant_inputs)
from native.scene import Closure, ClosureKind, Material, SceneArrays
from tests.conftest import devices

N = 1 << 16
CLOSURES = {
    "diffuse": Closure(ClosureKind.DIFFUSE, base_color=(0.7, 0.5, 0.3)),
    "plastic": Closure(base_color=(0.6, 0.2, 0.1), roughness=0.25),
    "rough_metal": Closure(base_color=(0.95, 0.64, 0.37), metallic=1.0, roughness=0.45,
                           specular_tint=(1.0, 0.9, 0.8)),
    "coat": Closure(base_color=(0.7, 0.05, 0.05), roughness=0.6, coat_weight=1.0, coat_roughness=0.08),
    "rough_glass": Closure(base_color=(0.9, 0.95, 1.0), transmission=1.0, roughness=0.3, ior=1.45),
    "glossy": Closure(ClosureKind.GLOSSY, base_color=(0.8, 0.8, 0.9), roughness=0.25),
    "glass_node": Closure(ClosureKind.GLASS, base_color=(1.0, 1.0, 1.0), roughness=0.5, ior=1.5),
}
WHITE = {
    "glossy_r1": Closure(ClosureKind.GLOSSY, base_color=(1, 1, 1), roughness=1.0),
    "metal_r07": Closure(base_color=(1, 1, 1), metallic=1.0, roughness=0.7),
    "glass_r05": Closure(ClosureKind.GLASS, base_color=(1, 1, 1), roughness=0.5, ior=1.5),
}


@wp.kernel
def consistency(c: Closures, t: EnergyTables, k: int, cos_i: float, backfacing: int, seed: int,
                out: wp.array2d(dtype=float)):
    """Per sample: sampled value/pdf, eval's f/pdf at the sampled wo, their pdfs, singular flag; and the
    uniform-sphere estimate f / (1 / 4pi) of a random direction."""
    i = wp.tid()
    state = wp.rand_init(seed, i)
    n = wp.vec3(0.0, 0.0, 1.0)
    wi = wp.vec3(wp.sqrt(1.0 - cos_i * cos_i), 0.0, cos_i)
    b = closure_bsdf(c, k, constant_inputs(c, k), t, n, n, n, wi, backfacing != 0, 1.0)
    wo, value, pdf, label = bsdf_sample(b, wi, wp.randf(state), wp.randf(state), wp.randf(state))
    if pdf > 0.0:
        f, pdf_e = bsdf_eval(b, wi, wo)
        out[i, 0] = value[1] / pdf
        out[i, 1] = pdf
        out[i, 2] = pdf_e
        out[i, 3] = f[1]
        out[i, 4] = value[1]
        out[i, 5] = wp.where((label & LABEL_SINGULAR) != 0, 1.0, 0.0)
    z = 1.0 - 2.0 * wp.randf(state)
    r = wp.sqrt(wp.max(0.0, 1.0 - z * z))
    phi = 2.0 * wp.pi * wp.randf(state)
    d = wp.vec3(r * wp.cos(phi), r * wp.sin(phi), z)
    f2, _p = bsdf_eval(b, wi, d)
    out[i, 6] = f2[1] * 4.0 * wp.pi


def run(closure: Closure, device, cos_i: float, backfacing: bool = False, seed: int = 3) -> np.ndarray:
    scene = SceneArrays(materials=[Material("m", closures=[closure])])
    c = pack_closures(scene, device)
    out = wp.zeros((N, 7), dtype=float, device=device)
    wp.launch(consistency, dim=N, device=device,
              inputs=[c, energy_tables(device), 0, cos_i, int(backfacing), seed, out])
    return out.numpy().astype(np.float64)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("name", sorted(CLOSURES))
@pytest.mark.parametrize("cos_i", [0.9, 0.3])
def test_sampling_agrees_with_evaluation(device, name, cos_i):
    o = run(CLOSURES[name], device, cos_i)
    sampled = o[:, 1] > 0
    smooth = sampled & (o[:, 5] == 0)
    assert smooth.sum() > N // 4
    # the pdf bsdf_sample reports is the one bsdf_eval computes for the same pair of directions
    rel = np.abs(o[smooth, 2] / o[smooth, 1] - 1.0)
    assert np.quantile(rel, 0.999) < 1e-3, f"{name}: pdf mismatch {np.quantile(rel, 0.999):.2e}"
    gap = np.abs(o[smooth, 3] - o[smooth, 4]) / np.maximum(np.abs(o[smooth, 4]), 1e-6)
    assert np.quantile(gap, 0.999) < 1e-3, f"{name}: value mismatch {np.quantile(gap, 0.999):.2e}"
    # the albedo: by importance sampling, and by uniform directions (singular lobes excepted)
    by_sampling = np.where(smooth, o[:, 0], 0.0)
    by_uniform = o[:, 6]
    se = np.hypot(by_sampling.std(), by_uniform.std()) / np.sqrt(N)
    assert abs(by_sampling.mean() - by_uniform.mean()) < 5 * se + 2e-3, \
        f"{name}: albedo {by_sampling.mean():.4f} by sampling, {by_uniform.mean():.4f} by uniform directions"


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("name", sorted(WHITE))
def test_white_closures_keep_their_energy(device, name):
    """Multiscatter GGX of white color reflects (and transmits) everything: albedo 1, from any angle."""
    for cos_i, backfacing in ((0.9, False), (0.4, False), (0.7, True)):
        o = run(WHITE[name], device, cos_i, backfacing)
        albedo = np.where(o[:, 1] > 0, o[:, 0], 0.0)
        se = albedo.std() / np.sqrt(N)
        assert abs(albedo.mean() - 1.0) < 4 * se + 0.01, f"{name} at cos {cos_i}: albedo {albedo.mean():.4f}"


@pytest.mark.parametrize("name", ["ggx_E", "ggx_Eavg", "ggx_glass_E", "ggx_schlick5_s"])
def test_shipped_energy_tables_match_a_fresh_integration(name):
    """The shipped tables are what this code integrates (a cheaper run agrees within its own noise)."""
    from native.integrator.energy_tables import _host_tables, compute_table

    fresh = compute_table(name, 1 << 11)
    shipped = _host_tables()[name]
    assert np.abs(fresh - shipped).max() < 0.03 and np.abs(fresh - shipped).mean() < 3e-3


EXTREMES = {
    "ior_0": Closure(base_color=(0.8, 0.8, 0.8), ior=0.0, transmission=0.5, roughness=0.3),
    "ior_1_glass": Closure(base_color=(1, 1, 1), ior=1.0, transmission=1.0, roughness=0.0),
    "ior_1_rough": Closure(ClosureKind.GLASS, base_color=(1, 1, 1), ior=1.0, roughness=0.4),
    "roughness_0_metal": Closure(base_color=(0.9, 0.6, 0.3), metallic=1.0, roughness=0.0),
    "roughness_1_all": Closure(base_color=(0.9, 0.6, 0.3), metallic=0.5, roughness=1.0, transmission=0.5,
                               coat_weight=1.0, coat_roughness=1.0),
    "coat_ior_0": Closure(base_color=(0.5, 0.5, 0.5), coat_weight=1.0, coat_ior=0.0),
    "negative_color": Closure(base_color=(-1.0, 2.0, 0.5), specular_tint=(-1.0, 3.0, 1.0), specular_level=5.0),
}


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("name", sorted(EXTREMES))
def test_extreme_parameters_give_finite_values(device, name):
    """IOR 0 and 1, roughness 0 and 1, out-of-range colors: every sample and evaluation stays finite."""
    for cos_i, backfacing in ((0.9, False), (0.05, False), (0.6, True)):
        o = run(EXTREMES[name], device, cos_i, backfacing)
        assert np.isfinite(o).all(), f"{name}: non-finite values at cos {cos_i}"
        assert (o[:, 1] >= 0).all() and (o[:, 0] >= 0).all()
