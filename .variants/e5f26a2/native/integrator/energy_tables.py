"""Precomputed albedos of single-scattering GGX lobes, for energy compensation ("multiscatter GGX") and for
the layering of the Principled BSDF, as Cycles tabulates them (``cycles_precompute.cpp``; the same grids and
parametrisations, so the same lookups): each entry is the hemispherical albedo of this module's own lobes
(``lobes.py``), integrated by quasi-Monte Carlo.

Grids: x = roughness (sqrt(alpha)) and y = cos(theta_i) at i / (n - 1), each clamped to [1e-4, 1]; z = an IOR
parameter at i / (n - 1) clamped to [1e-4, 0.99], the IOR being ior_from_f0(z^4) (most resolution where IORs
are common). Lookups are piecewise linear in every axis (Cycles' ``lookup_table_read_*``).

    ggx_E [32 x 32]           reflection albedo E(rough, mu), white Fresnel
    ggx_Eavg [32]             its cosine-weighted average over mu
    ggx_glass_E [16^3]        glass (reflection + refraction, dielectric Fresnel), IOR > 1
    ggx_glass_Eavg [16 x 16]  its average over mu, by (rough, z)
    ggx_glass_inv_E, ggx_glass_inv_Eavg   the same for 1 / IOR (rays leaving a medium)
    ggx_schlick_ior_s [16^3]  where between F0 and 1 the dielectric-Fresnel reflection albedo lies (s), IOR > 1
    ggx_schlick5_s [16 x 16]  the same for Schlick's exponent-5 curve, as Cycles reads it at z = 0.5 (halfway
                              between its exponent slices 7 and 8 of 16): the F82 metals' albedo

    python3 -m native.integrator.energy_tables    recompute native/integrator/energy_tables.npz (a few minutes)
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import numpy as np
import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from .lobes import Microfacet, microfacet_sample
from .microfacet import FRESNEL_DIELECTRIC, FRESNEL_NONE, FRESNEL_SCHLICK_IOR, ior_from_f0

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

TABLE_FILE = Path(__file__).with_name("energy_tables.npz")
# name: (x, y, z sizes, samples per cell); the layout is [z][y][x]
TABLES = {
    "ggx_E": (32, 32, 1, 1 << 16),
    "ggx_Eavg": (32, 1, 1, 1 << 18),
    "ggx_glass_E": (16, 16, 16, 1 << 16),
    "ggx_glass_Eavg": (16, 1, 16, 1 << 18),
    "ggx_glass_inv_E": (16, 16, 16, 1 << 16),
    "ggx_glass_inv_Eavg": (16, 1, 16, 1 << 18),
    "ggx_schlick_ior_s": (16, 16, 16, 1 << 16),
    "ggx_schlick5_s": (16, 16, 1, 1 << 17),
}
KIND_REFLECT, KIND_GLASS, KIND_GLASS_INV, KIND_SCHLICK_IOR, KIND_SCHLICK5 = range(5)
KINDS = {"ggx_E": KIND_REFLECT, "ggx_Eavg": KIND_REFLECT, "ggx_glass_E": KIND_GLASS, "ggx_glass_Eavg": KIND_GLASS,
         "ggx_glass_inv_E": KIND_GLASS_INV, "ggx_glass_inv_Eavg": KIND_GLASS_INV,
         "ggx_schlick_ior_s": KIND_SCHLICK_IOR, "ggx_schlick5_s": KIND_SCHLICK5}
# R_4 low-discrepancy sequence (Roberts 2018): fractional multiples of 1/phi_4^k, in 32-bit fixed point so
# that the k-th point is exact for any k (k * alpha in float32 has no fractional bits left past k ~ 2^23).
_PHI4 = 1.1673039782614187
R4 = tuple(1.0 / _PHI4 ** k % 1.0 for k in range(1, 5))
R4_1, R4_2, R4_3, R4_4 = (wp.constant(wp.uint32(int(v * 2.0 ** 32) & 0xFFFFFFFF)) for v in R4)
INV_2_32 = wp.constant(1.0 / 2.0 ** 32)


@wp.struct
class EnergyTables:
    """Every table concatenated (``data``), each at its offset."""

    data: wp.array(dtype=float)
    ggx_E: int
    ggx_Eavg: int
    ggx_glass_E: int
    ggx_glass_Eavg: int
    ggx_glass_inv_E: int
    ggx_glass_inv_Eavg: int
    ggx_schlick_ior_s: int
    ggx_schlick5_s: int


@wp.func
def read_1d(data: wp.array(dtype=float), x: float, offset: int, size: int) -> float:
    x = wp.clamp(x, 0.0, 1.0) * float(size - 1)
    i = wp.min(int(x), size - 1)
    j = wp.min(i + 1, size - 1)
    t = x - float(i)
    return (1.0 - t) * data[offset + i] + t * data[offset + j]


@wp.func
def read_2d(data: wp.array(dtype=float), x: float, y: float, offset: int, xsize: int, ysize: int) -> float:
    y = wp.clamp(y, 0.0, 1.0) * float(ysize - 1)
    i = wp.min(int(y), ysize - 1)
    j = wp.min(i + 1, ysize - 1)
    t = y - float(i)
    return (1.0 - t) * read_1d(data, x, offset + xsize * i, xsize) + t * read_1d(data, x, offset + xsize * j, xsize)


@wp.func
def read_3d(data: wp.array(dtype=float), x: float, y: float, z: float, offset: int, n: int) -> float:
    """An n x n x n table."""
    z = wp.clamp(z, 0.0, 1.0) * float(n - 1)
    i = wp.min(int(z), n - 1)
    j = wp.min(i + 1, n - 1)
    t = z - float(i)
    return (1.0 - t) * read_2d(data, x, y, offset + n * n * i, n, n) + t * read_2d(data, x, y, offset + n * n * j, n, n)


@wp.func
def ior_axis(ior: float) -> float:
    """The tables' z for an IOR >= 1 (the inverse of ``ior_from_f0(z^4)``)."""
    return wp.sqrt(wp.abs((ior - 1.0) / (ior + 1.0)))


@wp.func
def cell_lobe(kind: int, rough: float, z: float) -> Microfacet:
    lobe = Microfacet()
    lobe.alpha = rough * rough
    lobe.eta = 1.0
    lobe.fresnel = FRESNEL_NONE
    lobe.has_reflection = 1
    lobe.has_transmission = 0
    lobe.f0 = wp.vec3(0.0)
    lobe.tint_r = wp.vec3(1.0)
    lobe.tint_t = wp.vec3(1.0)
    if kind == KIND_GLASS or kind == KIND_GLASS_INV:
        ior = ior_from_f0(z * z * z * z)
        lobe.eta = wp.where(kind == KIND_GLASS, ior, 1.0 / ior)
        lobe.fresnel = FRESNEL_DIELECTRIC
        lobe.has_transmission = 1
    elif kind == KIND_SCHLICK_IOR:  # f0 0 in the first channel, 1 in the second: F = s, 1
        lobe.eta = ior_from_f0(z * z * z * z)
        lobe.fresnel = FRESNEL_SCHLICK_IOR
        lobe.f0 = wp.vec3(0.0, 1.0, 0.0)
    return lobe


@wp.func
def schlick_s_sample(rough: float, mu: float, exponent: float, u1: float, u2: float) -> float:
    """One sample of where between F0 and 1 Schlick's curve of ``exponent`` lies over a GGX reflection lobe:
    (1 - cos_hi)^exponent at a visible normal, 0 where the reflected direction is invalid (Cycles averages
    these ratios unweighted)."""
    lobe = cell_lobe(KIND_REFLECT, rough, 0.0)
    n = wp.vec3(0.0, 0.0, 1.0)
    wi = wp.vec3(wp.sqrt(1.0 - mu * mu), 0.0, mu)
    wo, value, pdf, transmit, singular = microfacet_sample(lobe, n, n, wi, u1, u2, 0.5)
    if pdf <= 0.0:
        return 0.0
    cos_hi = wp.clamp(wp.dot(wp.normalize(wi + wo), wi), 0.0, 1.0)
    return wp.pow(1.0 - cos_hi, exponent)


@wp.kernel
def integrate_cells(kind: int, nx: int, ny: int, nz: int, samples: int, out: wp.array(dtype=float)):
    cell = wp.tid()
    x = cell % nx
    y = (cell // nx) % ny
    z = cell // (nx * ny)
    rough = wp.clamp(float(x) / float(wp.max(nx - 1, 1)), 1.0e-4, 1.0)
    mu_fixed = wp.clamp(float(y) / float(wp.max(ny - 1, 1)), 1.0e-4, 1.0)
    zf = wp.clamp(float(z) / float(wp.max(nz - 1, 1)), 1.0e-4, 0.99)
    state = wp.rand_init(7919, cell)
    shift = wp.vec4ui(wp.uint32(wp.randi(state)), wp.uint32(wp.randi(state)), wp.uint32(wp.randi(state)),
                      wp.uint32(wp.randi(state)))  # a Cranley-Patterson rotation per cell
    lobe = cell_lobe(kind, rough, zf)
    n = wp.vec3(0.0, 0.0, 1.0)
    total = float(0.0)
    for k in range(samples):
        uk = wp.uint32(k)
        u = wp.vec4(float(uk * R4_1 + shift[0]) * INV_2_32, float(uk * R4_2 + shift[1]) * INV_2_32,
                    float(uk * R4_3 + shift[2]) * INV_2_32, float(uk * R4_4 + shift[3]) * INV_2_32)
        u = wp.vec4(wp.min(u[0], 0.99999994), wp.min(u[1], 0.99999994), wp.min(u[2], 0.99999994),
                    wp.min(u[3], 0.99999994))
        mu = wp.where(ny == 1, wp.max(u[3], 1.0e-4), mu_fixed)
        weight = wp.where(ny == 1, 2.0 * mu, 1.0)  # an average over mu: 2 mu E(mu)
        value_k = float(0.0)
        if kind == KIND_SCHLICK5:
            value_k = 0.5 * (schlick_s_sample(rough, mu, 5.0 * (1.0 - 7.0 / 15.0) / (7.0 / 15.0), u[0], u[1])
                             + schlick_s_sample(rough, mu, 5.0 * (1.0 - 8.0 / 15.0) / (8.0 / 15.0), u[0], u[1]))
        else:
            wi = wp.vec3(wp.sqrt(1.0 - mu * mu), 0.0, mu)
            wo, value, pdf, transmit, singular = microfacet_sample(lobe, n, n, wi, u[0], u[1], u[2])
            if pdf > 0.0:
                if kind == KIND_SCHLICK_IOR:  # s itself: the F0 = 0 channel over the F0 = 1 one
                    value_k = wp.clamp(value[0] / wp.max(value[1], 1.0e-30), 0.0, 1.0)
                else:
                    value_k = (value[0] + value[1] + value[2]) / 3.0 / pdf
        total += weight * value_k
    out[cell] = wp.clamp(total / float(samples), 0.0, 1.0)


def compute_table(name: str, samples: int | None = None) -> np.ndarray:
    """One table (float32, [z][y][x] flattened) on the CPU."""
    nx, ny, nz, default_samples = TABLES[name]
    out = wp.zeros(nx * ny * nz, dtype=float, device="cpu")
    wp.launch(integrate_cells, dim=nx * ny * nz, device="cpu",
              inputs=[KINDS[name], nx, ny, nz, samples or default_samples, out])
    return out.numpy().astype(np.float32)


def compute_all(samples: int | None = None) -> dict[str, np.ndarray]:
    return {name: compute_table(name, samples) for name in TABLES}


@functools.lru_cache(maxsize=None)
def _host_tables() -> dict[str, np.ndarray]:
    if not TABLE_FILE.exists():
        raise FileNotFoundError(f"{TABLE_FILE} is missing: run python3 -m native.integrator.energy_tables")
    with np.load(TABLE_FILE) as data:
        return {name: data[name] for name in TABLES}


def energy_tables(device) -> EnergyTables:
    """The tables on ``device`` (one array; offsets by name)."""
    tables = _host_tables()
    out = EnergyTables()
    offsets, cursor = {}, 0
    for name in TABLES:
        offsets[name] = cursor
        cursor += int(tables[name].size)
    out.data = wp.array(np.concatenate([tables[n] for n in TABLES]).astype(np.float32), dtype=float, device=device)
    for name, offset in offsets.items():
        setattr(out, name, offset)
    return out


if __name__ == "__main__":
    wp.config.quiet = True
    samples = int(sys.argv[1]) if len(sys.argv) > 1 else None
    np.savez_compressed(TABLE_FILE, **compute_all(samples))
    print(f"wrote {TABLE_FILE}")
