"""Closest-hit and any-hit traversal of the two-level structure (a top-level BVH over instances, one
bottom-level BVH per mesh), one ray per thread with a short local stack, nearer child first.

``SceneGeometry`` is the device view the tracer reads; ``native/render/geometry.py`` owns its arrays.
Bottom-level trees are concatenated: mesh m's nodes start at ``mesh_node_base[m]``, its leaf slots at
``mesh_prim_base[m]`` (of ``blas_prim_order``), its triangles at ``mesh_triangle_base[m]`` and its
vertices at ``mesh_vertex_base[m]``; indices stored inside each tree are local to it. Leaves read their
triangles' corners from ``leaf_vertices`` (three vec4 per leaf slot, in leaf order), not through the index
buffer. Instance rays are transformed, not renormalised, into object space, so ``t`` means the same at
both levels.
"""

from __future__ import annotations

import warp as wp

from ..bvh.layout import leaf_count, leaf_first
from ..bvh.wide import CODES_ROW
from ..bvh.wide import NODE_ROWS as WIDE_ROWS
from ..intrinsics import float_as_int, load_vec4_read_only, lowest_set_bit
from .intersect import BOX_FAR_SCALE, RayFrame, intersect_box, intersect_triangle, make_ray_frame

STACK_SIZE = 96  # entries shared by both levels: a four-wide level pushes up to 3 a node (geometry.py checks)
NO_HIT = -1
STACK_EMPTY = -2147483648  # no node or leaf encodes to INT_MIN: leaf codes are ~(first << 4 | count-1)
MISSED = 3.0e38  # entry distance of a child the ray misses (sorts last)


@wp.struct
class SceneGeometry:
    blas_nodes: wp.array(dtype=wp.vec4)  # four-wide mesh trees (bvh/wide.py layout), concatenated
    blas_prim_order: wp.array(dtype=int)
    leaf_vertices: wp.array(dtype=wp.vec4)  # 3 per leaf slot, indexed like blas_prim_order
    positions: wp.array(dtype=wp.vec3)
    triangles: wp.array(dtype=wp.vec3i)
    mesh_node_base: wp.array(dtype=int)
    mesh_prim_base: wp.array(dtype=int)
    mesh_triangle_base: wp.array(dtype=int)
    mesh_vertex_base: wp.array(dtype=int)
    tlas_bounds: wp.array(dtype=wp.vec4)
    tlas_children: wp.array(dtype=wp.vec2i)
    tlas_prim_order: wp.array(dtype=int)
    instance_mesh: wp.array(dtype=int)
    world_to_object: wp.array(dtype=wp.mat44)
    # how far rays leaving a mesh start off its surface beyond the float offset: 0, or for a mesh traced
    # through quantized pages the bound of its snapping (render/paged_layer.py), lest they hit the snapped copy
    mesh_spawn_offset: wp.array(dtype=float)


@wp.struct
class Hit:
    t: float
    instance: int  # NO_HIT when the ray missed
    triangle: int  # local to the instance's mesh
    b1: float  # barycentric weight of the triangle's second vertex
    b2: float
    nodes_visited: int  # internal nodes whose child boxes were tested (counting traversal only)
    triangles_tested: int  # (counting traversal only)


@wp.func
def transform_ray_frame(m: wp.mat44, origin: wp.vec3, direction: wp.vec3) -> RayFrame:
    o = wp.vec3(m[0, 0] * origin[0] + m[0, 1] * origin[1] + m[0, 2] * origin[2] + m[0, 3],
                m[1, 0] * origin[0] + m[1, 1] * origin[1] + m[1, 2] * origin[2] + m[1, 3],
                m[2, 0] * origin[0] + m[2, 1] * origin[1] + m[2, 2] * origin[2] + m[2, 3])
    d = wp.vec3(m[0, 0] * direction[0] + m[0, 1] * direction[1] + m[0, 2] * direction[2],
                m[1, 0] * direction[0] + m[1, 1] * direction[1] + m[1, 2] * direction[2],
                m[2, 0] * direction[0] + m[2, 1] * direction[1] + m[2, 2] * direction[2])
    return make_ray_frame(o, d)


@wp.func
def child_boxes(bounds: wp.array(dtype=wp.vec4), node: int):
    n0 = load_vec4_read_only(bounds, 3 * node + 0)
    n1 = load_vec4_read_only(bounds, 3 * node + 1)
    n2 = load_vec4_read_only(bounds, 3 * node + 2)
    return (wp.vec3(n0[0], n0[2], n2[0]), wp.vec3(n0[1], n0[3], n2[1]),
            wp.vec3(n1[0], n1[2], n2[2]), wp.vec3(n1[1], n1[3], n2[3]))


@wp.func
def descend(stack: wp.array(dtype=int), sp: int, pair: wp.vec2i, t_left: float, t_right: float):
    """The next node after testing an internal node's two children (nearer first, the other pushed),
    or STACK_EMPTY when both missed (the caller pops). Returns (node, stack size)."""
    if t_left >= 0.0 and t_right >= 0.0:
        near = pair[0]
        far = pair[1]
        if t_right < t_left:
            near = pair[1]
            far = pair[0]
        if sp < stack.shape[0]:
            stack[sp] = far
            return near, sp + 1
        return near, sp
    if t_left >= 0.0:
        return pair[0], sp
    if t_right >= 0.0:
        return pair[1], sp
    return STACK_EMPTY, sp


@wp.func
def wide_child_entry(f: RayFrame, near_plane: wp.vec3, far_plane: wp.vec3, t_min: float, t_max: float) -> float:
    """Entry distance into one child of a wide node, MISSED when the ray misses it (an empty slot's box,
    ``wide.EMPTY_SLOT_BOUND``, is missed by every ray, so its code needs no test here). The caller picked
    each axis's near and far plane by the sign of the ray's direction, so the slab test needs no min/max per
    axis; the distances, and so every decision, are bit for bit ``intersect_box``'s (for a positive inverse
    direction (lo - o) * inv <= (hi - o) * inv after rounding, and conversely)."""
    t_near = wp.cw_mul(near_plane - f.origin, f.inv_direction)
    t_far = wp.cw_mul(far_plane - f.origin, f.inv_direction)
    near = wp.max(wp.max(t_near[0], t_near[1]), wp.max(t_near[2], t_min))
    far = wp.min(wp.min(t_far[0], t_far[1]), wp.min(t_far[2], t_max))
    if near <= far * BOX_FAR_SCALE:
        return near
    return MISSED


@wp.func
def visit_wide_node(nodes: wp.array(dtype=wp.vec4), node: int, f: RayFrame, t_min: float, t_max: float,
                    stack: wp.array(dtype=int), sp: int, floor: int):
    """Test a wide node's four children; continue with the nearest hit child and push the others far to
    near (a sorting network of five compare-exchanges orders the four). When none is hit, pop (not below
    ``floor``). Returns (next node or STACK_EMPTY, stack size).

    The node's rows are lo/hi x, y, z of its four children (bvh/wide.py): each axis's near row is lo
    where the ray's direction is positive there and hi where negative, read as such."""
    base = WIDE_ROWS * node
    flip_x = wp.where(f.inv_direction[0] < 0.0, 1, 0)
    flip_y = wp.where(f.inv_direction[1] < 0.0, 1, 0)
    flip_z = wp.where(f.inv_direction[2] < 0.0, 1, 0)
    near_x = load_vec4_read_only(nodes, base + 0 + flip_x)
    far_x = load_vec4_read_only(nodes, base + 1 - flip_x)
    near_y = load_vec4_read_only(nodes, base + 2 + flip_y)
    far_y = load_vec4_read_only(nodes, base + 3 - flip_y)
    near_z = load_vec4_read_only(nodes, base + 4 + flip_z)
    far_z = load_vec4_read_only(nodes, base + 5 - flip_z)
    codes = load_vec4_read_only(nodes, base + CODES_ROW)
    c0 = float_as_int(codes[0])
    c1 = float_as_int(codes[1])
    c2 = float_as_int(codes[2])
    c3 = float_as_int(codes[3])
    t0 = wide_child_entry(f, wp.vec3(near_x[0], near_y[0], near_z[0]), wp.vec3(far_x[0], far_y[0], far_z[0]),
                          t_min, t_max)
    t1 = wide_child_entry(f, wp.vec3(near_x[1], near_y[1], near_z[1]), wp.vec3(far_x[1], far_y[1], far_z[1]),
                          t_min, t_max)
    t2 = wide_child_entry(f, wp.vec3(near_x[2], near_y[2], near_z[2]), wp.vec3(far_x[2], far_y[2], far_z[2]),
                          t_min, t_max)
    t3 = wide_child_entry(f, wp.vec3(near_x[3], near_y[3], near_z[3]), wp.vec3(far_x[3], far_y[3], far_z[3]),
                          t_min, t_max)
    t0, c0, t1, c1 = order_pair(t0, c0, t1, c1)
    t2, c2, t3, c3 = order_pair(t2, c2, t3, c3)
    t0, c0, t2, c2 = order_pair(t0, c0, t2, c2)
    t1, c1, t3, c3 = order_pair(t1, c1, t3, c3)
    t1, c1, t2, c2 = order_pair(t1, c1, t2, c2)
    if t0 == MISSED:
        if sp > floor:
            return stack[sp - 1], sp - 1
        return STACK_EMPTY, sp
    if t3 != MISSED:
        stack[sp] = c3
        sp += 1
    if t2 != MISSED:
        stack[sp] = c2
        sp += 1
    if t1 != MISSED:
        stack[sp] = c1
        sp += 1
    return c0, sp


@wp.func
def order_pair(ta: float, ca: int, tb: float, cb: int):
    if tb < ta:
        return tb, cb, ta, ca
    return ta, ca, tb, cb


def make_intersect_leaf(counting: bool):
    """A leaf's triangles against the ray (each one's corners from ``leaf_vertices``, in leaf order),
    specialised like ``make_trace_ray``."""

    @wp.func
    def intersect_leaf(geo: SceneGeometry, code: int, prim_base: int, instance: int, f: RayFrame, t_min: float,
                       hit: Hit) -> Hit:
        h = hit
        first = leaf_first(code)
        for k in range(leaf_count(code)):
            slot = prim_base + first + k
            if wp.static(counting):
                h.triangles_tested += 1
            v0 = load_vec4_read_only(geo.leaf_vertices, 3 * slot + 0)
            v1 = load_vec4_read_only(geo.leaf_vertices, 3 * slot + 1)
            v2 = load_vec4_read_only(geo.leaf_vertices, 3 * slot + 2)
            ok, t, b1, b2 = intersect_triangle(f, wp.vec3(v0[0], v0[1], v0[2]), wp.vec3(v1[0], v1[1], v1[2]),
                                               wp.vec3(v2[0], v2[1], v2[2]), t_min, h.t)
            if ok:
                h.t = t
                h.instance = instance
                h.triangle = geo.blas_prim_order[slot]
                h.b1 = b1
                h.b2 = b2
        return h

    return intersect_leaf


def make_trace_ray(counting: bool):
    """The traversal, specialised at code generation: with ``counting`` it also tallies the nodes visited
    and triangles tested per ray (the quality figures of the benchmarks); without, those lines vanish."""
    intersect_leaf = make_intersect_leaf(counting)

    @wp.func
    def trace_ray(geo: SceneGeometry, origin: wp.vec3, direction: wp.vec3, t_min: float, t_max: float,
                  any_hit: bool, stack: wp.array(dtype=int)) -> Hit:
        """Nearest hit in (t_min, t_max), or with ``any_hit`` the first one found (for shadow rays).
        ``stack`` is the calling kernel's, of STACK_SIZE entries (``wp.zeros(shape=STACK_SIZE, dtype=int)``
        once per thread): a local array made here would be zeroed and copied on every ray.

        Two nested loops share one stack (Aila and Laine's while-while shape, per level): the outer one walks
        the top level; reaching an instance, the inner one walks that mesh's tree down to the stack depth it
        started at, so the inner loop, where nearly all the time goes, carries no top-level branches."""
        hit = Hit()
        hit.t = t_max
        hit.instance = NO_HIT
        sp = int(0)
        world = make_ray_frame(origin, direction)
        node = int(0)
        while node != STACK_EMPTY:
            if node >= 0:
                l_lo, l_hi, r_lo, r_hi = child_boxes(geo.tlas_bounds, node)
                pair = geo.tlas_children[node]
                t_left = intersect_box(world, l_lo, l_hi, t_min, hit.t)
                t_right = float(-1.0)
                if pair[1] != pair[0]:  # a one-instance top level repeats its leaf in both slots: visit it once
                    t_right = intersect_box(world, r_lo, r_hi, t_min, hit.t)
                node, sp = descend(stack, sp, pair, t_left, t_right)
            else:
                # Top-level leaves hold one instance each (built by lbvh): walk its mesh's tree.
                instance = geo.tlas_prim_order[leaf_first(node)]
                mesh = geo.instance_mesh[instance]
                node_base = geo.mesh_node_base[mesh]
                prim_base = geo.mesh_prim_base[mesh]
                f = transform_ray_frame(geo.world_to_object[instance], origin, direction)
                floor = sp
                inner = int(0)
                while inner != STACK_EMPTY:
                    if inner >= 0:
                        if wp.static(counting):
                            hit.nodes_visited += 1
                        inner, sp = visit_wide_node(geo.blas_nodes, node_base + inner, f, t_min, hit.t, stack,
                                                    sp, floor)
                    else:
                        hit = intersect_leaf(geo, inner, prim_base, instance, f, t_min, hit)
                        if any_hit and hit.instance != NO_HIT:
                            return hit
                        inner = STACK_EMPTY
                        if sp > floor:
                            sp -= 1
                            inner = stack[sp]
                node = STACK_EMPTY
            if node == STACK_EMPTY and sp > 0:
                sp -= 1
                node = stack[sp]
        return hit

    return trace_ray


trace_ray = make_trace_ray(False)
trace_ray_counting = make_trace_ray(True)


def trace_function(counting: bool = False):
    """The traversal, or with ``counting`` its copy that tallies nodes and triangles per ray."""
    return trace_ray_counting if counting else trace_ray
