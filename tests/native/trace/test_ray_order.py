"""Coherent ray order (trace/ray_order.py): a permutation of the batch, sorted by a key that follows the
float64 two-point Morton codes, the same hits ray by ray as the batch order, and warps that wait less."""

from __future__ import annotations

import numpy as np
import pytest

from native.render.geometry import GeometryPool
from native.scene import MeshArrays, SceneArrays
from native.scene.procedural import box_mesh, displaced_grid, single_mesh_scene, uv_sphere
from native.trace.cast import cast_rays, count_traversal_steps_kernel
from native.trace.ray_order import KEY_CELLS, KEY_REACH, coherent_ray_order, two_point_keys
from tests.conftest import devices

import warp as wp


def reference_keys(origins, directions, lo, hi, reach=KEY_REACH):
    """The two-point key in float64: each point's cell on the 32³ grid over the box, Morton-coded (x
    highest), the origin's code in the odd bits."""
    extent = hi - lo
    def code(p):
        cell = np.clip(np.floor((p - lo) / extent * KEY_CELLS), 0, KEY_CELLS - 1).astype(np.int64)
        out = np.zeros(len(p), np.int64)
        for bit in range(5):
            for axis in range(3):
                out |= ((cell[:, axis] >> bit) & 1) << (3 * bit + 2 - axis)
        return out
    a = code(origins.astype(np.float64))
    b = code(origins.astype(np.float64) + reach * np.linalg.norm(extent) * directions.astype(np.float64))
    key = np.zeros(len(a), np.int64)
    for bit in range(15):
        key |= ((a >> bit) & 1) << (2 * bit + 1)
        key |= ((b >> bit) & 1) << (2 * bit)
    return key


def instanced_scene(rng) -> SceneArrays:
    sphere_p, sphere_t = uv_sphere(16, 32)
    box_p, box_t = box_mesh(np.array([1.0, 2.0, 0.5]))
    meshes = [MeshArrays("sphere", sphere_p, sphere_t, np.zeros(len(sphere_t), np.int32)),
              MeshArrays("box", box_p, box_t, np.zeros(len(box_t), np.int32))]
    xfs = [np.concatenate([np.eye(3) * (0.6 + 0.3 * k), rng.uniform(-3, 3, (3, 1))], 1) for k in range(4)]
    return SceneArrays(meshes, np.array([0, 1, 0, 1], np.int32), np.array(xfs, np.float32))


def random_rays(rng, lo, hi, n):
    origins = lo + (hi - lo) * (rng.random((n, 3)) * 1.4 - 0.2)  # some start outside the box
    d = rng.standard_normal((n, 3))
    return origins.astype(np.float32), (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


def world_bounds(scene: SceneArrays) -> tuple[np.ndarray, np.ndarray]:
    points = [scene.meshes[m].positions.astype(np.float64) @ scene.instance_to_world[i][:, :3].T.astype(np.float64)
              + scene.instance_to_world[i][:, 3] for i, m in enumerate(scene.instance_mesh)]
    points = np.concatenate(points)
    return points.min(0), points.max(0)


@pytest.mark.parametrize("device", devices())
def test_order_is_a_permutation_sorted_by_the_two_point_key(device, rng):
    scene = instanced_scene(rng)
    pool = GeometryPool(wp.get_device(device), "lbvh")
    pool.update(scene)
    lo, hi = world_bounds(scene)
    o, d = random_rays(rng, lo, hi, 50_000)
    dev = wp.get_device(device)
    order = coherent_ray_order(pool.geometry, wp.array(o, dtype=wp.vec3, device=dev),
                               wp.array(d, dtype=wp.vec3, device=dev)).numpy()
    assert np.array_equal(np.sort(order), np.arange(len(o)))
    keys = wp.empty(len(o), dtype=int, device=dev)
    wp.launch(two_point_keys, dim=len(o), device=dev, inputs=[pool.geometry, wp.array(o, dtype=wp.vec3, device=dev),
              wp.array(d, dtype=wp.vec3, device=dev), KEY_REACH, keys, wp.empty(len(o), dtype=int, device=dev)])
    keys = keys.numpy()
    assert (np.diff(keys[order]) >= 0).all(), "not sorted by its key"
    same_keys = keys[order][1:] == keys[order][:-1]
    assert (np.diff(order)[same_keys] > 0).all(), "equal keys must keep their batch order (a stable sort)"
    # The device key against float64 (the top level's box is the instances' float32 boxes, so a ray on a
    # cell boundary may land on either side of it)
    mismatch = (keys != reference_keys(o, d, lo, hi)).mean()
    assert mismatch < 2e-3, mismatch
    pool.release()


@pytest.mark.parametrize("device", devices())
def test_reordered_casts_return_the_batch_orders_hits(device, rng):
    scene = instanced_scene(rng)
    pool = GeometryPool(wp.get_device(device), "grid_sah")
    pool.update(scene)
    lo, hi = world_bounds(scene)
    o, d = random_rays(rng, lo, hi, 40_000)
    dev = wp.get_device(device)
    wo, wd = wp.array(o, dtype=wp.vec3, device=dev), wp.array(d, dtype=wp.vec3, device=dev)
    for any_hit in (False, True):
        plain = [a.numpy() for a in cast_rays(pool.geometry, wo, wd, any_hit=any_hit)]
        ordered = [a.numpy() for a in cast_rays(pool.geometry, wo, wd, any_hit=any_hit, reorder=True)]
        hits = plain[1] >= 0
        assert hits.sum() > 1000
        assert np.array_equal(plain[1], ordered[1])
        assert np.array_equal(plain[2][hits], ordered[2][hits])
        if not any_hit:  # (the first hit found depends only on the ray too, but closest hits pin t exactly)
            assert np.array_equal(plain[0][hits], ordered[0][hits])
    pool.release()


@pytest.mark.parametrize("device", devices())
def test_ordered_warps_wait_less_for_their_slowest_lane(device, rng):
    """Rays from points of a bumpy surface in every direction, shuffled: in key order, a warp of 32 rays
    spends (by the counting traversal's node visits) less on its slowest lane than in batch order. A
    key that orders nothing (all equal, or the cells' bits scrambled) leaves the ratio near 1."""
    positions, triangles = displaced_grid(120, seed=3)
    pool = GeometryPool(wp.get_device(device), "grid_sah")
    pool.update(single_mesh_scene(positions, triangles))
    n = 1 << 17  # (fewer rays leave each key cell too few for warps of alike rays)
    a, b, c = (positions[triangles[:, k]].astype(np.float64) for k in range(3))
    pick = rng.integers(0, len(triangles), n)
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    p = a[pick] + u[:, None] * (b - a)[pick] + v[:, None] * (c - a)[pick]
    n_hat = np.cross(b - a, c - a)[pick]
    n_hat /= np.linalg.norm(n_hat, axis=1, keepdims=True)
    o = (p + 1e-3 * n_hat).astype(np.float32)
    d = rng.standard_normal((n, 3))
    d = np.where((d * n_hat).sum(1, keepdims=True) < 0, -d, d)
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    dev = wp.get_device(device)
    wo, wd = wp.array(o, dtype=wp.vec3, device=dev), wp.array(d, dtype=wp.vec3, device=dev)
    nodes, tris = wp.empty(n, dtype=int, device=dev), wp.empty(n, dtype=int, device=dev)
    wp.launch(count_traversal_steps_kernel, dim=n, device=dev, inputs=[pool.geometry, wo, wd, 0.0, 1e30, 0, nodes, tris])
    steps = nodes.numpy()
    order = coherent_ray_order(pool.geometry, wo, wd).numpy()

    def slowest_lane_over_mean(s):
        warps = s.reshape(-1, 32)
        return warps.max(1).sum() / warps.mean(1).sum()

    shuffled, ordered = slowest_lane_over_mean(steps), slowest_lane_over_mean(steps[order])
    assert ordered < 0.88 * shuffled  # 0.82 measured (1.75 against 2.14), (ordered, shuffled)
    pool.release()


@pytest.mark.parametrize("device", devices())
def test_empty_batches_and_flat_scenes(device):
    """No rays: an empty order. A scene flat along an axis (one quad): that axis gives every ray cell 0,
    no NaN key, and the reordered cast still agrees."""
    dev = wp.get_device(device)
    quad_p = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    quad_t = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    pool = GeometryPool(dev, "lbvh")
    pool.update(single_mesh_scene(quad_p, quad_t))
    none = wp.empty(0, dtype=wp.vec3, device=dev)
    assert coherent_ray_order(pool.geometry, none, none).shape == (0,)
    assert cast_rays(pool.geometry, none, none, reorder=True)[0].shape == (0,)
    rng = np.random.default_rng(5)
    o = np.concatenate([rng.random((500, 2)), np.ones((500, 1))], 1).astype(np.float32)
    d = np.tile(np.array([[0, 0, -1]], np.float32), (500, 1))
    wo, wd = wp.array(o, dtype=wp.vec3, device=dev), wp.array(d, dtype=wp.vec3, device=dev)
    t, inst, _ = cast_rays(pool.geometry, wo, wd, reorder=True)
    assert (inst.numpy() >= 0).all() and np.allclose(t.numpy(), 1.0)
    order = coherent_ray_order(pool.geometry, wo, wd).numpy()
    assert np.array_equal(np.sort(order), np.arange(500))
    pool.release()
