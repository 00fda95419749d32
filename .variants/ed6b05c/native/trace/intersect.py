"""Robust primitives of traversal: watertight ray/triangle, conservative ray/box, self-intersection offset.

- Triangles: Woop, Benthin and Wald, "Watertight Ray/Triangle Intersection", JCGT 2013. The ray is
  sheared so it runs along +z; edge functions of the projected triangle decide the hit; an edge function
  that rounds to exactly zero is recomputed in float64, so a ray through a shared edge or vertex hits
  at least one of the triangles around it.
- Boxes: slabs with the far distance scaled by 1 + 2*gamma(3) (Ize, "Robust BVH Ray Traversal",
  JCGT 2013), so rounding never culls a box the ray touches.
- Offsets: spawned rays start from the hit point pushed along the geometric normal by an amount that
  grows with the point's magnitude, in the manner of Wächter and Binder, "A Fast and Robust Method for
  Avoiding Self-Intersection" (Ray Tracing Gems, 2019): a fixed ulp count for large coordinates, an
  absolute floor near the origin.
"""

from __future__ import annotations

import warp as wp

from ..intrinsics import difference_of_products_rounded, float_as_int, int_as_float

FLOAT_EPSILON = 5.960464477539063e-08  # 2^-24, float32 unit roundoff
GAMMA3 = 3.0 * FLOAT_EPSILON / (1.0 - 3.0 * FLOAT_EPSILON)
BOX_FAR_SCALE = 1.0 + 2.0 * GAMMA3
TINY_DIRECTION = 1.0e-30  # a zero direction component becomes this, so 1/d stays finite (no 0*inf NaN)

OFFSET_INT_SCALE = 256.0  # ulps pushed along the normal, for coordinates beyond OFFSET_ORIGIN
OFFSET_FLOAT_SCALE = 1.0 / 65536.0  # absolute push near the origin, where ulps are too small
OFFSET_ORIGIN = 1.0 / 32.0


@wp.struct
class RayFrame:
    """A ray prepared for traversal: inverse direction for boxes, shear for triangles. The axis
    permutation (kx, ky, kz) is applied with selects, never dynamic vector indexing, which would put
    vectors in GPU local memory."""

    origin: wp.vec3
    direction: wp.vec3
    inv_direction: wp.vec3
    kx: int
    ky: int
    kz: int
    shear: wp.vec3  # Sx, Sy, Sz


@wp.func
def component(v: wp.vec3, k: int) -> float:
    return wp.where(k == 0, v[0], wp.where(k == 1, v[1], v[2]))


@wp.func
def safe_inverse(d: float) -> float:
    if wp.abs(d) < TINY_DIRECTION:
        if d < 0.0:
            return -1.0 / TINY_DIRECTION
        return 1.0 / TINY_DIRECTION
    return 1.0 / d


@wp.func
def make_ray_frame(origin: wp.vec3, direction: wp.vec3) -> RayFrame:
    f = RayFrame()
    f.origin = origin
    f.direction = direction
    f.inv_direction = wp.vec3(safe_inverse(direction[0]), safe_inverse(direction[1]), safe_inverse(direction[2]))
    ad = wp.vec3(wp.abs(direction[0]), wp.abs(direction[1]), wp.abs(direction[2]))
    kz = int(0)
    if ad[1] > ad[kz]:
        kz = 1
    if ad[2] > ad[kz]:
        kz = 2
    kx = (kz + 1) % 3
    ky = (kx + 1) % 3
    if component(direction, kz) < 0.0:
        swap = kx
        kx = ky
        ky = swap
    f.kx = kx
    f.ky = ky
    f.kz = kz
    dz = component(direction, kz)
    f.shear = wp.vec3(component(direction, kx) / dz, component(direction, ky) / dz, 1.0 / dz)
    return f


@wp.func
def intersect_box(f: RayFrame, lo: wp.vec3, hi: wp.vec3, t_min: float, t_max: float) -> float:
    """Entry distance of the ray into [lo, hi] within [t_min, t_max], or -1 if it misses."""
    t0 = wp.cw_mul(lo - f.origin, f.inv_direction)
    t1 = wp.cw_mul(hi - f.origin, f.inv_direction)
    near = wp.max(wp.max(wp.min(t0[0], t1[0]), wp.min(t0[1], t1[1])), wp.max(wp.min(t0[2], t1[2]), t_min))
    far = wp.min(wp.min(wp.max(t0[0], t1[0]), wp.max(t0[1], t1[1])), wp.min(wp.max(t0[2], t1[2]), t_max))
    if near <= far * BOX_FAR_SCALE:
        return near
    return -1.0


@wp.func
def edge_function_f64(ax: float, ay: float, bx: float, by: float) -> float:
    return float(wp.float64(ax) * wp.float64(by) - wp.float64(ay) * wp.float64(bx))


@wp.func
def intersect_triangle(f: RayFrame, a: wp.vec3, b: wp.vec3, c: wp.vec3, t_min: float, t_max: float):
    """Watertight test. Returns (hit, t, barycentric of b, barycentric of c); two-sided."""
    A = a - f.origin
    B = b - f.origin
    C = c - f.origin
    sx = f.shear[0]
    sy = f.shear[1]
    sz = f.shear[2]
    a_z = component(A, f.kz)
    b_z = component(B, f.kz)
    c_z = component(C, f.kz)
    ax = component(A, f.kx) - sx * a_z
    ay = component(A, f.ky) - sy * a_z
    bx = component(B, f.kx) - sx * b_z
    by = component(B, f.ky) - sy * b_z
    cx = component(C, f.kx) - sx * c_z
    cy = component(C, f.ky) - sy * c_z
    u = difference_of_products_rounded(cx, by, cy, bx)
    v = difference_of_products_rounded(ax, cy, ay, cx)
    w = difference_of_products_rounded(bx, ay, by, ax)
    if u == 0.0 or v == 0.0 or w == 0.0:
        u = edge_function_f64(cx, cy, bx, by)
        v = edge_function_f64(ax, ay, cx, cy)
        w = edge_function_f64(bx, by, ax, ay)
    miss = (u < 0.0 or v < 0.0 or w < 0.0) and (u > 0.0 or v > 0.0 or w > 0.0)
    det = u + v + w
    if miss or det == 0.0:
        return False, 0.0, 0.0, 0.0
    az = sz * a_z
    bz = sz * b_z
    cz = sz * c_z
    t_scaled = u * az + v * bz + w * cz
    if det < 0.0:
        t_scaled = -t_scaled
        det = -det
        u = -u
        v = -v
        w = -w
    if t_scaled <= t_min * det or t_scaled >= t_max * det:
        return False, 0.0, 0.0, 0.0
    inv_det = 1.0 / det
    return True, t_scaled * inv_det, v * inv_det, w * inv_det


@wp.func
def offset_ray_origin(p: wp.vec3, n: wp.vec3) -> wp.vec3:
    """Push p off its surface along the geometric normal n (the side the new ray leaves from)."""
    out = wp.vec3()
    for k in range(3):
        moved_bits = float_as_int(p[k])
        step = int(OFFSET_INT_SCALE * n[k])
        if p[k] < 0.0:
            step = -step
        p_int = int_as_float(moved_bits + step)
        if wp.abs(p[k]) < OFFSET_ORIGIN:
            out[k] = p[k] + OFFSET_FLOAT_SCALE * n[k]
        else:
            out[k] = p_int
    return out
