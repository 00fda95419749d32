"""BVH v1: a linear BVH from Morton codes (Karras, "Maximizing Parallelism in the Construction of
BVHs, Octrees, and k-d Trees", HPG 2012), as Warp kernels for CPU and CUDA.

Steps: centroid bounds → 30-bit Morton codes → one radix sort (code, primitive id) → the radix tree and
its boxes in one climb from the leaves (``climb``) → the root moved to node 0. One primitive per leaf, as
every builder here: the tracer's wide collapse (``wide_sah``) chooses the multi-primitive leaves by the SAH.

Lantern builds its top level over instances with it (a few to a few thousand boxes, rebuilt every frame),
and the tests take it as the simplest valid tree. Meshes use HLBVH2 (fast) or grid SAH (best rays).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..intrinsics import aggregated_grow_box
from .climb import climb_radix_tree, move_root_to_node_zero
from .layout import NO_PARENT, Bvh2, check_build_inputs
from .refit import refit_bottom_up

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

MORTON_BITS_PER_AXIS = 10
MORTON_GRID = float(1 << MORTON_BITS_PER_AXIS)
CENTROID_CHUNK = 32  # centroids folded per thread before the warp's one atomic per component
BIG = 1.0e30


@wp.func
def expand_bits_10(v: int) -> int:
    """Spread the low 10 bits of v so two zeros separate each (…x9 0 0 x8 0 0 …)."""
    v = (v | (v << 16)) & 0x030000FF
    v = (v | (v << 8)) & 0x0300F00F
    v = (v | (v << 4)) & 0x030C30C3
    v = (v | (v << 2)) & 0x09249249
    return v


@wp.func
def morton_code_30(p: wp.vec3) -> int:
    """Interleaved x, y, z in [0, 1): x takes the highest bit."""
    top = MORTON_GRID - 1.0
    x = int(wp.clamp(p[0] * MORTON_GRID, 0.0, top))
    y = int(wp.clamp(p[1] * MORTON_GRID, 0.0, top))
    z = int(wp.clamp(p[2] * MORTON_GRID, 0.0, top))
    return (expand_bits_10(x) << 2) | (expand_bits_10(y) << 1) | expand_bits_10(z)


@wp.kernel
def reduce_centroid_bounds(prim_lo: wp.array(dtype=wp.vec3), prim_hi: wp.array(dtype=wp.vec3), count: int,
                           threads: int, out_lo: wp.array(dtype=wp.vec3), out_hi: wp.array(dtype=wp.vec3)):
    """Each thread folds the centroids i, i + threads, ... (neighbouring threads read neighbouring boxes),
    then the warp's threads merge theirs into one integer atomic per component."""
    lo = wp.vec3(BIG)
    hi = wp.vec3(-BIG)
    for i in range(wp.tid(), count, threads):
        c = 0.5 * (prim_lo[i] + prim_hi[i])
        lo = wp.min(lo, c)
        hi = wp.max(hi, c)
    aggregated_grow_box(out_lo, out_hi, 0, lo, hi)


@wp.kernel
def compute_morton_codes(prim_lo: wp.array(dtype=wp.vec3), prim_hi: wp.array(dtype=wp.vec3),
                         centroid_lo: wp.array(dtype=wp.vec3), centroid_hi: wp.array(dtype=wp.vec3),
                         keys: wp.array(dtype=int), values: wp.array(dtype=int)):
    """One scale on every axis (the centroids' largest extent): per-axis scales stretch a flat scene's thin
    axis (a terrain 100 x 100 x 6 gets 17 times the resolution in height), and the curve then jumps between
    heights instead of following the surface: 2.2 distinct vertices a triangle in runs of 400 consecutive
    triangles of such a terrain, against 1.03 with one scale (bench numbers in BENCHMARKS.md)."""
    i = wp.tid()
    lo = centroid_lo[0]
    extent = centroid_hi[0] - lo
    widest = wp.max(wp.max(extent[0], extent[1]), extent[2])
    inv = float(0.0)
    if widest > 0.0:
        inv = 1.0 / widest
    c = 0.5 * (prim_lo[i] + prim_hi[i])
    keys[i] = morton_code_30((c - lo) * inv)
    values[i] = i


def _climbed_lbvh(prim_lo: wp.array, prim_hi: wp.array) -> Bvh2:
    """One-primitive leaves: the radix tree and its boxes in one climb from the leaves (``climb``), its root
    then moved to node 0 (Karras' emit and a separate refit pass do the same in two)."""
    device = prim_lo.device
    n = int(prim_lo.shape[0])
    keys, order = sorted_morton_codes(prim_lo, prim_hi)
    children = wp.empty((n - 1, 2), dtype=int, device=device)
    node_parent = wp.full(n - 1, NO_PARENT, dtype=int, device=device)
    bounds = wp.empty((3 * (n - 1), 4), dtype=float, device=device)
    other_end = wp.full(n - 1, -1, dtype=int, device=device)
    root = wp.empty(1, dtype=int, device=device)
    root_box = wp.empty(2, dtype=wp.vec3, device=device)
    wp.launch(climb_radix_tree, dim=n, device=device,
              inputs=[keys, n, wp.empty(0, dtype=int, device=device), order, prim_lo, prim_hi, other_end, children,
                      node_parent, bounds.flatten(), root, root_box[0:1], root_box[1:2]])
    del other_end, keys
    one_cluster = wp.ones(1, dtype=int, device=device)
    wp.launch(move_root_to_node_zero, dim=1, device=device,
              inputs=[root, one_cluster, root, root_box[0:1], root_box[1:2], root_box, children, node_parent,
                      bounds.view(wp.vec4), root_box])
    return Bvh2(bounds, children, order, node_parent, root_box, "lbvh", n)


def centroid_bounds(prim_lo: wp.array, prim_hi: wp.array) -> tuple[wp.array, wp.array]:
    """Device vec3 [1] lo and hi of the primitive centroids."""
    device, n = prim_lo.device, int(prim_lo.shape[0])
    # Filled on the device (a fill, not a copy from host memory): a build stays capturable as a graph (a
    # graph replays a host copy from its host buffer's address), and the host never blocks on a copy.
    lo = wp.full(1, wp.vec3(np.inf), dtype=wp.vec3, device=device)
    hi = wp.full(1, wp.vec3(-np.inf), dtype=wp.vec3, device=device)
    threads = max(1, (n + CENTROID_CHUNK - 1) // CENTROID_CHUNK)
    wp.launch(reduce_centroid_bounds, dim=threads, inputs=[prim_lo, prim_hi, n, threads, lo, hi], device=device)
    return lo, hi


SORT_PEAK_BYTES_PER_PRIM = 20  # sorted_morton_codes at its peak: keys and ids [2P] each, plus one [P] copy


def sorted_morton_codes(prim_lo: wp.array, prim_hi: wp.array) -> tuple[wp.array, wp.array]:
    """(codes, primitive ids), both int32 [P], sorted by code. The sort needs [2P] arrays (its scratch
    half); the results are copied out so the scratch is freed before the hierarchy is built."""
    device, n = prim_lo.device, int(prim_lo.shape[0])
    keys = wp.empty(2 * n, dtype=int, device=device)
    values = wp.empty(2 * n, dtype=int, device=device)
    lo, hi = centroid_bounds(prim_lo, prim_hi)
    wp.launch(compute_morton_codes, dim=n, inputs=[prim_lo, prim_hi, lo, hi, keys, values], device=device)
    wp.utils.radix_sort_pairs(keys, values, n)
    keys = wp.clone(keys[:n])
    return keys, wp.clone(values[:n])


def build_lbvh(prim_lo: wp.array, prim_hi: wp.array) -> Bvh2:
    """A Bvh2 over primitive boxes ``prim_lo``/``prim_hi`` (vec3 [P], P >= 1) on their device."""
    device = prim_lo.device
    n = int(prim_lo.shape[0])
    check_build_inputs("build_lbvh", n)
    if n > 1:
        return _climbed_lbvh(prim_lo, prim_hi)
    # One internal node whose two slots are both the one primitive's leaf (first 0, count 1).
    children = wp.array(np.array([[~0, ~0]], dtype=np.int32), dtype=int, device=device)
    node_parent = wp.full(1, NO_PARENT, dtype=int, device=device)
    bounds = wp.empty((3, 4), dtype=float, device=device)
    tree = Bvh2(bounds, children, wp.zeros(1, dtype=int, device=device), node_parent,
                wp.empty(2, dtype=wp.vec3, device=device), "lbvh", 1)
    refit_bottom_up(tree, prim_lo, prim_hi)
    return tree
