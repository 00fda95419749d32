"""Coherent order for a batch of incoherent rays (Meister et al., "On Ray Reordering Techniques for Faster
GPU Ray Tracing", I3D 2020): rays sorted by a two-point key, the Morton codes of the origin and of a point a
little way along the direction, interleaved. Neighbouring rays of the sorted batch then start near each other
and head the same way, so the threads of a warp walk mostly the same nodes: one-bounce diffuse rays of a
camera frame, in pixel order, leave a warp's lanes waiting for its slowest lane 2.2x as long as they work;
in key order 1.7x (dragon, bench traversal counts).

The key is 30 bits: 5 bits per axis for each point (finer keys measured no better), in the box of the
scene's top level, read on the device, so ordering a batch needs nothing back from it."""

from __future__ import annotations

import warp as wp

from .traverse import SceneGeometry, child_boxes

wp.set_module_options({"enable_backward": False})

# How far along its direction a ray's second key point lies, in scene diagonals: 0.05 to 0.25 order the
# dragon's diffuse rays alike (0.1 best); 1 is as coarse as ordering by direction alone.
KEY_REACH = 0.1
KEY_BITS = 30
KEY_CELLS = 32.0  # 5 bits per axis and point


@wp.func
def spread_bits_5(v: int) -> int:
    """The low 5 bits of v with two zeros after each (…x4 0 0 x3 0 0 …): one point's axis of the key."""
    v = (v | (v << 8)) & 0x0000F00F
    v = (v | (v << 4)) & 0x000C30C3
    v = (v | (v << 2)) & 0x00249249
    return v


@wp.func
def spread_bits_15(v: int) -> int:
    """The low 15 bits of v with one zero after each: two points' codes interleave into one key."""
    v = (v | (v << 8)) & 0x00FF00FF
    v = (v | (v << 4)) & 0x0F0F0F0F
    v = (v | (v << 2)) & 0x33333333
    v = (v | (v << 1)) & 0x55555555
    return v


@wp.func
def cell_code(p: wp.vec3, lo: wp.vec3, scale: wp.vec3) -> int:
    """The 15-bit Morton code of p's cell on the key's 32³ grid over [lo, lo + 32 / scale]; outside it, the
    nearest cell (rays start anywhere, and their second points leave the box)."""
    top = KEY_CELLS - 1.0
    x = int(wp.clamp((p[0] - lo[0]) * scale[0], 0.0, top))
    y = int(wp.clamp((p[1] - lo[1]) * scale[1], 0.0, top))
    z = int(wp.clamp((p[2] - lo[2]) * scale[2], 0.0, top))
    return (spread_bits_5(x) << 2) | (spread_bits_5(y) << 1) | spread_bits_5(z)


@wp.kernel
def two_point_keys(geo: SceneGeometry, origins: wp.array(dtype=wp.vec3), directions: wp.array(dtype=wp.vec3),
                   reach: float, keys: wp.array(dtype=int), order: wp.array(dtype=int)):
    i = wp.tid()
    l_lo, l_hi, r_lo, r_hi = child_boxes(geo.tlas_bounds, 0)
    lo = wp.min(l_lo, r_lo)
    extent = wp.max(l_hi, r_hi) - lo
    scale = wp.vec3(0.0)
    for k in range(3):  # a flat axis (or a scene of nothing, its box inside out) gives every ray cell 0
        if extent[k] > 0.0:
            scale[k] = KEY_CELLS / extent[k]
    o = origins[i]
    along = o + directions[i] * (reach * wp.length(wp.max(extent, wp.vec3(0.0))))
    keys[i] = (spread_bits_15(cell_code(o, lo, scale)) << 1) | spread_bits_15(cell_code(along, lo, scale))
    order[i] = i


def coherent_ray_order(geo: SceneGeometry, origins: wp.array, directions: wp.array,
                       reach: float = KEY_REACH) -> wp.array:
    """The rays' indices in two-point key order (a stable sort: equal keys keep their batch order), on the
    rays' device; ``geo`` gives the scene box. Takes 16 bytes a ray while it sorts."""
    n = int(origins.shape[0])
    device = origins.device
    if n == 0:
        return wp.empty(0, dtype=int, device=device)
    keys = wp.empty(2 * n, dtype=int, device=device)
    order = wp.empty(2 * n, dtype=int, device=device)
    wp.launch(two_point_keys, dim=n, device=device, inputs=[geo, origins, directions, reach, keys, order])
    wp.utils.radix_sort_pairs(keys, order, n, end_bit=KEY_BITS)
    return order[:n]
