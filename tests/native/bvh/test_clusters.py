"""Triangle clusters (bvh/clusters.py): they partition the mesh into edge-connected clusters, the tree over
them is valid in float64 at every frame of a deforming mesh, its hits are Embree's, and the update policy
(render/update_policy.py) changes mode when a mesh explodes and when its topology changes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import warp as wp

from native.bvh import build_triangle_bvh, sah_cost, triangle_bounds
from native.bvh.clusters import (DeviceClusters, build_cluster_bvh, cluster_triangles, shared_edges,
                                 topology_signature)
from native.render.geometry import GeometryPool
from native.scene import ChangeKind, MeshArrays
from native.scene.procedural import displaced_grid, single_mesh_scene, uv_sphere
from tests.conftest import SHARED_SCENES, devices
from tests.embree_reference import compare_with_embree

from .checks import check_tree


def fragments(count: int, rng, size: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """``count`` separate tetrahedra (4 triangles each, their own vertices): an explosion's pieces."""
    corners = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32) * size
    centres = rng.random((count, 1, 3)).astype(np.float32) * 4.0
    positions = (centres + corners[None]).reshape(-1, 3)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    triangles = (faces[None] + 4 * np.arange(count)[:, None, None]).reshape(-1, 3)
    return positions, triangles


def explode(positions: np.ndarray, amount: float, rng) -> np.ndarray:
    """Each tetrahedron flies off at its own random velocity and tumbles (constant connectivity)."""
    pieces = positions.reshape(-1, 4, 3).astype(np.float64)
    centre = pieces.mean(axis=1, keepdims=True)
    angle = amount * rng.random(len(pieces)) * 6.0
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    local = pieces - centre
    spun = np.stack([c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1], local[..., 2]], -1)
    velocity = rng.standard_normal((len(pieces), 1, 3))  # each piece its own way: neighbours part
    return (spun + centre + 8.0 * amount * velocity).reshape(-1, 3).astype(np.float32)


def mesh_cases(rng):
    sphere = uv_sphere(24, 48)
    yield "sphere", sphere[0], sphere[1]
    grid = displaced_grid(40)
    yield "grid", grid[0], grid[1]
    yield "fragments", *fragments(60, rng)
    horse = Path(os.environ.get("LANTERN_SHARED_SCENES", SHARED_SCENES)) / "horse_gallop.npz"
    if horse.exists():  # (absent: the synthetic cases still run)
        data = np.load(horse)
        yield "horse", data["vertices"][0], data["indices"].reshape(-1, 3)


def check_partition_and_connectivity(clusters, positions, triangles) -> None:
    n = len(triangles)
    assert np.array_equal(np.sort(clusters.order), np.arange(n)), "every triangle in exactly one cluster"
    assert clusters.first[0] == 0 and clusters.last[-1] == n - 1
    assert np.array_equal(clusters.first[1:], clusters.last[:-1] + 1), "clusters are contiguous ranges"
    assert (np.diff(clusters.cluster_of) >= 0).all()
    cluster = np.empty(n, np.int64)
    cluster[clusters.order] = clusters.cluster_of - 1
    a, b = shared_edges(positions, triangles)
    inside = cluster[a] == cluster[b]
    neighbours = {}
    for x, y in zip(a[inside], b[inside]):
        neighbours.setdefault(int(x), []).append(int(y))
        neighbours.setdefault(int(y), []).append(int(x))
    for c in range(clusters.count):
        members = clusters.order[clusters.first[c]:clusters.last[c] + 1]
        seen, stack = {int(members[0])}, [int(members[0])]
        while stack:
            for other in neighbours.get(stack.pop(), []):
                if other not in seen:
                    seen.add(other)
                    stack.append(other)
        assert seen == set(members.tolist()), f"cluster {c} of {len(members)} triangles is not edge-connected"
    inner = clusters.keys
    for c in range(clusters.count):
        keys = inner[clusters.first[c]:clusters.last[c] + 1]
        assert (np.diff(keys) >= 0).all(), "keys sorted inside each cluster (the climb's radix trees)"


def test_clusters_partition_the_mesh_into_edge_connected_clusters(rng):
    for name, positions, triangles in mesh_cases(rng):
        clusters = cluster_triangles(positions, triangles)
        check_partition_and_connectivity(clusters, positions, triangles)
        if name == "fragments":  # pieces of four triangles: each its own cluster, none merged across a gap
            assert clusters.count == len(triangles) // 4 and (clusters.sizes == 4).all()
        else:
            assert 4.0 <= clusters.sizes.mean() <= 32.0, (name, clusters.sizes.mean())


def test_split_vertices_still_connect():
    """glTF meshes repeat a vertex per corner: shared edges are found by position, so clusters stay whole."""
    positions, triangles = uv_sphere(12, 24)
    corners = positions[triangles].reshape(-1, 3)
    unshared = np.arange(len(corners)).reshape(-1, 3)
    a, b = shared_edges(corners, unshared)
    a0, b0 = shared_edges(positions, triangles)
    assert len(a) == len(a0) > 0
    check_partition_and_connectivity(cluster_triangles(corners, unshared), corners, unshared)


def test_one_and_two_triangles():
    for n in (1, 2):
        positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
        triangles = np.array([[0, 1, 2], [1, 3, 2]])[:n]
        clusters = cluster_triangles(positions, triangles)
        assert clusters.count == 1 and len(clusters.order) == n
        device = wp.get_device("cpu")
        pos = wp.array(positions, dtype=wp.vec3, device=device)
        lo, hi = triangle_bounds(pos, wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device))
        tree = build_cluster_bvh(lo, hi, DeviceClusters(clusters, device)).to_host()
        check_tree(tree, lo.numpy().astype(np.float64), hi.numpy().astype(np.float64))


def test_no_triangles_is_named():
    with pytest.raises(ValueError, match="no triangles"):
        cluster_triangles(np.zeros((3, 3), np.float32), np.zeros((0, 3), np.int64))


def test_signature_follows_topology_only():
    _, triangles = uv_sphere(8, 16)
    assert topology_signature(triangles) == topology_signature(triangles.copy())
    changed = triangles.copy()
    changed[0] = changed[0][::-1]
    assert topology_signature(changed) != topology_signature(triangles)


@pytest.mark.parametrize("device", devices())
def test_tree_over_clusters_is_valid_and_close_to_a_full_build_every_frame(device, rng):
    """The clusters of the first frame serve every later frame: the tree is valid in float64 and its SAH
    cost stays within 25% of a grid-SAH build over the triangles of that frame (BENCHMARKS.md has the
    measured figures, about 5-11% on the horse)."""
    positions, triangles = displaced_grid(48)
    clusters = DeviceClusters(cluster_triangles(positions, triangles), device)
    tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
    for frame in range(4):
        moved = positions.copy()
        moved[:, 2] += 0.3 * frame * np.sin(3.0 * positions[:, 0] + frame)
        pos = wp.array(moved, dtype=wp.vec3, device=device)
        lo, hi = triangle_bounds(pos, tri)
        tree = build_cluster_bvh(lo, hi, clusters).to_host()
        check_tree(tree, lo.numpy().astype(np.float64), hi.numpy().astype(np.float64))
        full = sah_cost(build_triangle_bvh(pos, tri, "grid_sah").to_host())
        assert sah_cost(tree) <= 1.25 * full, (frame, sah_cost(tree), full)


def cast_against_embree(pool, positions, triangles, rng, device):
    from tests.native.trace.test_traverse import cast, random_rays

    origins, directions = random_rays(rng, positions, 20_000)
    t, inst, tri = cast(pool, origins, directions, device)
    return compare_with_embree(positions, triangles, origins, directions, t, np.where(inst >= 0, tri, -1))


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("mode", ["refit", "restructure", "local", "clusters", "rebuild"])
def test_every_update_mode_keeps_embree_hits(device, mode, rng):
    """Each mode, forced on an exploding mesh frame after frame: the traced hits are Embree's over that
    frame's positions."""
    positions, triangles = fragments(300, rng, size=0.4)
    scene = single_mesh_scene(positions, triangles)
    pool = GeometryPool(wp.get_device(device), "hlbvh2")
    pool.forced_mode = mode
    pool.update(scene)
    for frame in range(1, 4):
        moved = explode(positions, 0.1 * frame, np.random.default_rng(frame))
        scene.meshes[0] = MeshArrays("mesh", moved, triangles, np.zeros(len(triangles), np.int32),
                                     change=ChangeKind.POSITIONS)
        stats = pool.update(scene)
        assert {"refit": stats.refit, "restructure": stats.restructured, "local": stats.local,
                "clusters": stats.clustered, "rebuild": stats.built}[mode] == ["mesh"]
        report = cast_against_embree(pool, moved, triangles, rng, device)
        assert report["hits"] > 1000 and report["mismatches"] == 0, (mode, frame, str(report))
        slot = pool.slots["mesh"]
        assert (slot.clusters is not None) == (mode == "clusters")
    pool.release()


@pytest.mark.parametrize("device", devices())
def test_the_policy_changes_mode_when_the_mesh_explodes(device, rng):
    """A cloud that barely moves keeps its tree (refit, perhaps rotated); once its fragments fly apart
    (refit SAH far above a fresh tree's) the policy rebuilds; every decision logs its numbers."""
    positions, triangles = fragments(400, rng)
    scene = single_mesh_scene(positions, triangles)
    scene.settings.width = scene.settings.height = 256
    pool = GeometryPool(wp.get_device(device), "hlbvh2")
    pool.update(scene)
    modes = []
    for frame, amount in enumerate([0.0, 0.001, 0.4, 0.8], start=1):
        moved = explode(positions, amount, np.random.default_rng(7))
        scene.meshes[0] = MeshArrays("mesh", moved, triangles, np.zeros(len(triangles), np.int32),
                                     change=ChangeKind.POSITIONS)
        stats = pool.update(scene)
        (decision,) = stats.decisions
        assert {"refit", "restructure", "clusters", "rebuild"} <= set(decision.seconds)
        assert decision.key in decision.line()
        modes.append(decision.mode)
    kept = ("refit", "restructure")  # (a rotation sweep gains on a fresh HLBVH2 tree too)
    assert modes[0] in kept and modes[1] in kept and modes[2] not in kept, modes
    pool.release()


@pytest.mark.parametrize("device", devices())
def test_a_topology_change_rebuilds_and_reclusters(device, rng):
    """New topology: a full build (not a decision), and the old clusters are not reused."""
    positions, triangles = displaced_grid(24)
    scene = single_mesh_scene(positions, triangles)
    pool = GeometryPool(wp.get_device(device), "hlbvh2")
    pool.forced_mode = "clusters"
    pool.update(scene)
    scene.meshes[0] = MeshArrays("mesh", positions * 1.01, triangles, np.zeros(len(triangles), np.int32),
                                 change=ChangeKind.POSITIONS)
    assert pool.update(scene).clustered == ["mesh"]
    old = pool.slots["mesh"].clusters
    fewer = triangles[: len(triangles) // 2]
    scene.meshes[0] = MeshArrays("mesh", positions, fewer, np.zeros(len(fewer), np.int32),
                                 change=ChangeKind.TOPOLOGY)
    stats = pool.update(scene)
    assert stats.built == ["mesh"] and stats.decisions == []
    scene.meshes[0] = MeshArrays("mesh", positions * 1.02, fewer, np.zeros(len(fewer), np.int32),
                                 change=ChangeKind.POSITIONS)
    assert pool.update(scene).clustered == ["mesh"]
    assert pool.slots["mesh"].clusters is not old
    assert pool.slots["mesh"].clusters.triangle_count == len(fewer)
    pool.release()


@pytest.mark.parametrize("device", devices())
def test_a_cancelled_frame_leaves_the_previous_tree_usable(device, rng):
    """An update that fails half-way (here the renderer's validation stops a NaN frame before the pool)
    leaves the last frame's trees tracing exactly."""
    from native.errors import SceneError
    from native.render.renderer import Renderer

    positions, triangles = uv_sphere(24, 48)
    scene = single_mesh_scene(positions, triangles)
    renderer = Renderer(device)
    renderer.update(scene)
    bad = positions.copy()
    bad[3] = np.nan
    scene.meshes[0] = MeshArrays("mesh", bad, triangles, np.zeros(len(triangles), np.int32),
                                 change=ChangeKind.POSITIONS)
    with pytest.raises(SceneError):
        renderer.update(scene)
    report = cast_against_embree(renderer.pool, positions, triangles, rng, device)
    assert report["hits"] > 2000 and report["mismatches"] == 0, report
    renderer.release()


@pytest.mark.parametrize("device", devices())
def test_a_mesh_whose_instances_alone_moved_is_rigid(device):
    """Unchanged geometry whose instance transform moved: no mesh work, counted as rigid (the top level)."""
    from native.scene import SceneArrays

    p, t = uv_sphere(8, 16)
    meshes = [MeshArrays("a", p, t, np.zeros(len(t), np.int32)), MeshArrays("b", p, t, np.zeros(len(t), np.int32))]
    xf = np.repeat(np.eye(4, dtype=np.float32)[None, :3], 2, axis=0)
    scene = SceneArrays(meshes, np.arange(2, dtype=np.int32), xf.copy())
    pool = GeometryPool(wp.get_device(device), "hlbvh2")
    pool.update(scene)
    for m in scene.meshes:
        m.change = ChangeKind.UNCHANGED
    moved = xf.copy()
    moved[1, :, 3] = [3.0, 0.0, 0.0]
    stats = pool.update(scene.replace(instance_to_world=moved))
    assert stats.rigid == ["b"] and stats.unchanged == ["a"] and stats.built == [] and stats.decisions == []
    assert "1 rigid / 1 unchanged" in stats.modes()
    pool.release()
