"""Restructuring a refit tree in place: rotations (bvh/rotations.py) and local rebuilds of its exploded
subtrees (bvh/local_rebuild.py), checked in float64, against a fresh build, and against Embree."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from native.bvh import build_triangle_bvh, refit_bottom_up, sah_cost, triangle_bounds
from native.bvh.local_rebuild import (find_exploded, subtree_references, rebuild_subtrees, refresh_references,
                                      value_of_excess)
from native.bvh.rotations import rotate_tree
from native.render.geometry import GeometryPool
from native.scene import ChangeKind, MeshArrays
from native.scene.procedural import single_mesh_scene
from tests.conftest import devices

from .checks import check_tree
from .test_clusters import cast_against_embree, explode, fragments


def corner_explosion(positions: np.ndarray, amount: float) -> np.ndarray:
    """The fragments in one corner of the cloud fly apart; the rest hold still."""
    pieces = positions.reshape(-1, 4, 3)
    corner = (pieces.mean(axis=1)[:, :2] < 1.2).all(axis=1)
    blown = explode(positions, amount, np.random.default_rng(3)).reshape(-1, 4, 3)
    moved = pieces.copy()
    moved[corner] = blown[corner]
    return moved.reshape(-1, 3)


def refit_to(tree, positions: np.ndarray, triangles: wp.array, device):
    pos = wp.array(positions, dtype=wp.vec3, device=device)
    lo, hi = triangle_bounds(pos, triangles)
    refit_bottom_up(tree, lo, hi)
    return pos, lo, hi


def worth_rebuilding(tree, reference):
    """The knapsack of ``find_exploded`` where one unit of the tree's SAH is worth a second and a primitive's
    build 1e-5 s (a subtree of 1000 triangles must remove 0.01 SAH)."""
    return find_exploded(tree, reference, value_of_excess(1.0, tree.root_box.numpy()), 1e-5, 0.0)


def host_boxes(lo, hi):
    return lo.numpy().astype(np.float64), hi.numpy().astype(np.float64)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("builder", ["lbvh", "hlbvh2", "grid_sah"])
def test_rotations_keep_the_tree_valid_and_never_raise_the_sah(device, builder, rng):
    positions, triangles = fragments(500, rng, 0.05)
    tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
    tree = build_triangle_bvh(wp.array(positions, dtype=wp.vec3, device=device), tri, builder, split_budget=1.0)
    _, lo, hi = refit_to(tree, explode(positions, 0.3, np.random.default_rng(5)), tri, device)
    sah = [sah_cost(tree.to_host())]
    for _ in range(3):
        rotate_tree(tree)
        host = tree.to_host()
        check_tree(host, *host_boxes(lo, hi))
        sah.append(sah_cost(host))
    assert all(b <= a * (1 + 1e-6) for a, b in zip(sah, sah[1:])), sah
    assert sah[1] < 0.9 * sah[0], sah  # an exploded refit tree has much for rotations to fix


@pytest.mark.parametrize("device", devices())
def test_a_local_rebuild_fixes_the_exploded_corner_and_touches_nothing_else(device, rng):
    positions, triangles = fragments(1500, rng, 0.05)
    tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
    tree = build_triangle_bvh(wp.array(positions, dtype=wp.vec3, device=device), tri, "hlbvh2")
    reference = subtree_references(tree)
    assert len(worth_rebuilding(tree, reference).roots) == 0  # a fresh tree has nothing to rebuild
    moved = corner_explosion(positions, 0.3)
    pos, lo, hi = refit_to(tree, moved, tri, device)
    refit_sah = sah_cost(tree.to_host())
    exploded = worth_rebuilding(tree, reference)
    assert 0 < len(exploded.roots) and exploded.primitives < 0.5 * len(triangles), exploded
    before = tree.to_host()
    segment = rebuild_subtrees(tree, exploded, lo, hi, "hlbvh2")
    refresh_references(tree, reference, segment)
    after = tree.to_host()
    check_tree(after, *host_boxes(lo, hi))
    outside = segment.numpy() < 0
    assert (before.children[outside] == after.children[outside]).all()  # nodes outside keep their rows
    forecast = refit_sah - exploded.sah_saving(tree.root_box.numpy())
    fresh = sah_cost(build_triangle_bvh(pos, tri, "hlbvh2").to_host())
    assert sah_cost(after) < refit_sah - 0.5 * (refit_sah - forecast), (sah_cost(after), forecast, refit_sah)
    assert sah_cost(after) < 1.15 * fresh, (sah_cost(after), fresh)
    assert len(worth_rebuilding(tree, reference).roots) <= len(exploded.roots)  # the rebuilt ones are fresh again


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("mode", ["restructure", "local"])
def test_split_trees_restructure_and_rebuild_locally_against_embree(device, mode, rng):
    """Grid SAH over split triangles: a leaf holds a piece of a triangle; rotations move whole leaves and
    local rebuilds permute the pieces with their triangles, and the hits stay Embree's."""
    positions, triangles = fragments(300, rng, size=0.4)
    scene = single_mesh_scene(positions, triangles)
    pool = GeometryPool(wp.get_device(device), "grid_sah")
    pool.forced_mode = mode
    pool.update(scene)
    assert pool.slots["mesh"].bvh.split_references is not None  # (the case this test is for)
    for frame in range(1, 3):
        moved = corner_explosion(positions, 0.2 * frame)
        scene.meshes[0] = MeshArrays("mesh", moved, triangles, np.zeros(len(triangles), np.int32),
                                     change=ChangeKind.POSITIONS)
        stats = pool.update(scene)
        assert (stats.restructured if mode == "restructure" else stats.local) == ["mesh"]
        report = cast_against_embree(pool, moved, triangles, rng, device)
        assert report["hits"] > 1000 and report["mismatches"] == 0, (mode, frame, str(report))
    pool.release()


@pytest.mark.parametrize("device", devices())
def test_the_policy_rebuilds_locally_when_one_corner_explodes(device, rng):
    """Most of a fragment cloud holds still (kept, or rotated: a sweep gains on a fresh HLBVH2 tree too) while
    one corner flies apart: the policy's cheapest choice is then the local rebuild (the whole tree's rebuild
    costs far more for the same gain), and it logs its numbers. A viewport pass (320x240, 1 sample): the
    update's cost matters next to the trace's."""
    positions, triangles = fragments(3000, rng, 0.05)
    scene = single_mesh_scene(positions, triangles)
    scene.settings.width, scene.settings.height, scene.settings.samples = 320, 240, 1
    pool = GeometryPool(wp.get_device(device), "hlbvh2")
    pool.update(scene)
    modes = []
    for amount in (0.0, 0.1):
        scene.meshes[0] = MeshArrays("mesh", corner_explosion(positions, amount), triangles,
                                     np.zeros(len(triangles), np.int32), change=ChangeKind.POSITIONS)
        (decision,) = pool.update(scene).decisions
        modes.append(decision.mode)
    assert modes[0] in ("refit", "restructure") and modes[1] == "local", (modes, decision.line())
    assert "local" in decision.line() and "rebuild" in decision.line()
    pool.release()


def host_subtree_costs(host) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """float64 K(N), primitives and leaf surface Λ(N) of every reachable node, by recursion over the host tree."""
    lo, hi = host.child_boxes()
    nodes = len(host.children)
    cost, count, leaves = np.zeros(nodes), np.zeros(nodes), np.zeros(nodes)

    def half(a, b):
        d = np.maximum(b - a, 0.0)
        return d[0] * d[1] + d[1] * d[2] + d[2] * d[0]

    def visit(node):
        k, n, surface = 0.0, 0, 0.0
        for side in (0, 1):
            c = int(host.children[node, side])
            area = 2.0 * half(lo[node, side], hi[node, side])
            k += area * (1.0 if c >= 0 else ((~c) & 15) + 1)
            if c >= 0:
                visit(c)
                k, n, surface = k + cost[c], n + count[c], surface + leaves[c]
            else:
                n, surface = n + ((~c) & 15) + 1, surface + area
        cost[node], count[node], leaves[node] = k, n, surface

    import sys
    sys.setrecursionlimit(10_000)
    visit(0)
    return cost, count, leaves


@pytest.mark.parametrize("device", devices())
def test_subtree_costs_and_the_knapsack_match_float64_references(device, rng):
    """K(N), the counts and the leaf surfaces against a float64 recursion; the chosen subtrees against the
    knapsack solved by a float64 recursion (value, best, topmost nodes that take their own value)."""
    from native.bvh.local_rebuild import MIN_SUBTREE_PRIMS, subtree_costs

    positions, triangles = fragments(800, rng, 0.05)
    tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
    tree = build_triangle_bvh(wp.array(positions, dtype=wp.vec3, device=device), tri, "hlbvh2")
    reference = subtree_references(tree)
    refit_to(tree, corner_explosion(positions, 0.3), tri, device)
    host = tree.to_host()
    cost, count, leaves = host_subtree_costs(host)
    device_costs = subtree_costs(tree).numpy().reshape(-1, 4)
    reached = count > 0
    assert np.allclose(device_costs[reached, 0], cost[reached], rtol=1e-4)
    assert (device_costs[reached, 1] == count[reached]).all()
    assert np.allclose(device_costs[reached, 3], leaves[reached], rtol=1e-4)

    per_excess, per_prim = value_of_excess(1.0, host.root_box), 1e-5
    ref = reference.numpy().astype(np.float64).reshape(-1, 2)
    excess = cost - ref[:, 0] * leaves / np.where(ref[:, 1] > 0, ref[:, 1], 1.0)
    value = np.where((count >= MIN_SUBTREE_PRIMS) & (count <= 0.5 * len(triangles)),
                     excess * per_excess - per_prim * count, -1.0)
    chosen = []

    def best(node):
        split = sum(best(int(c)) for c in host.children[node] if c >= 0)
        return max(value[node], split, 0.0)

    def choose(node):
        split = sum(best(int(c)) for c in host.children[node] if c >= 0)
        if value[node] > 0 and value[node] >= split:
            chosen.append(node)
        else:
            for c in host.children[node]:
                if c >= 0:
                    choose(int(c))

    choose(0)
    exploded = find_exploded(tree, reference, per_excess, per_prim, 0.0, max_subtrees=10_000)
    assert len(chosen) > 0 and sorted(exploded.roots.tolist()) == sorted(chosen)
