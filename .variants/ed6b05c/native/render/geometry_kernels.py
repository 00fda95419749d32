"""The device kernels and small array helpers the geometry pool (``geometry``) launches, kept apart so the pool
module holds its per-frame logic only."""

from __future__ import annotations

import numpy as np
import warp as wp

from ..kernel_options import KERNEL_OPTIONS

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)


@wp.kernel
def compute_instance_bounds(mesh_box: wp.array2d(dtype=wp.vec3), instance_mesh: wp.array(dtype=int),
                            to_world: wp.array(dtype=wp.mat44), lo_out: wp.array(dtype=wp.vec3),
                            hi_out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    m = instance_mesh[i]
    lo = mesh_box[m, 0]
    hi = mesh_box[m, 1]
    xf = to_world[i]
    out_lo = wp.vec3(1.0e38)
    out_hi = wp.vec3(-1.0e38)
    for corner in range(8):
        p = wp.vec3(wp.where((corner & 1) != 0, hi[0], lo[0]), wp.where((corner & 2) != 0, hi[1], lo[1]),
                    wp.where((corner & 4) != 0, hi[2], lo[2]))
        q = wp.transform_point(xf, p)
        out_lo = wp.min(out_lo, q)
        out_hi = wp.max(out_hi, q)
    lo_out[i] = out_lo
    hi_out[i] = out_hi


@wp.kernel
def gather_leaf_vertices(prim_order: wp.array(dtype=int), triangles: wp.array(dtype=wp.vec3i),
                         positions: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec4)):
    k = wp.tid()
    idx = triangles[prim_order[k]]
    for j in range(3):
        p = positions[idx[j]]
        out[3 * k + j] = wp.vec4(p[0], p[1], p[2], 0.0)


def half_area(lo: np.ndarray, hi: np.ndarray) -> float:
    d = np.maximum(hi - lo, 0.0)
    return float(d[0] * d[1] + d[1] * d[2] + d[2] * d[0])


def affine_inverse(m: np.ndarray) -> np.ndarray:
    """Inverses of affine 4x4 matrices [N,4,4] in float64 (a singular one, e.g. zero scale, becomes a
    matrix that sends every ray far away, so the instance is never hit)."""
    a = m[:, :3, :3].astype(np.float64)
    det = np.linalg.det(a)
    singular = np.abs(det) < 1e-30
    a[singular] = np.eye(3)
    inv = np.linalg.inv(a)
    out = np.zeros_like(m, dtype=np.float64)
    out[:, :3, :3] = inv
    out[:, :3, 3] = -np.einsum("nij,nj->ni", inv, m[:, :3, 3].astype(np.float64))
    out[:, 3, 3] = 1.0
    out[singular, :3, 3] = 1.0e30
    return out.astype(np.float32)
