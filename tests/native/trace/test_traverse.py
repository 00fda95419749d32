"""Closest-hit and any-hit traversal against Embree on real meshes, on instanced scenes, and
watertightness on rays aimed exactly at shared edges and vertices."""

from __future__ import annotations

import numpy as np
import pytest

from native.bvh.wide import EMPTY_SLOT_BOUND
from native.meshio import load_mesh
from native.render.geometry import GeometryPool
from native.scene import MeshArrays, SceneArrays
from native.scene.procedural import box_mesh, rotated_rooms, single_mesh_scene, uv_sphere
from native.trace.cast import cast_rays_numpy
from native.trace.intersect import make_ray_frame
from native.trace.traverse import MISSED, wide_child_entry
from tests.conftest import devices, shared_scene
from tests.embree_reference import compare_with_embree

import warp as wp


def pool_for(scene: SceneArrays, device, builder: str = "lbvh") -> GeometryPool:
    pool = GeometryPool(wp.get_device(device), builder)
    pool.update(scene)
    return pool


def cast(pool: GeometryPool, origins, directions, device, **kw):
    return cast_rays_numpy(pool.geometry, origins, directions, device, **kw)


def random_rays(rng, positions, n):
    """Rays from points around the mesh's bounds towards random points inside it (hits and misses)."""
    lo, hi = positions.min(0), positions.max(0)
    center, extent = 0.5 * (lo + hi), (hi - lo)
    origins = center + extent * (rng.random((n, 3)) - 0.5) * 3.0
    targets = lo + extent * rng.random((n, 3))
    d = targets - origins
    return origins.astype(np.float32), (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


@pytest.mark.parametrize("builder", ["lbvh", "hlbvh2", "grid_sah"])
@pytest.mark.parametrize("device,mesh_name,rays", [
    pytest.param("cpu", "stanford-bunny.obj", 40_000, id="cpu-bunny"),
    pytest.param("cuda:0", "dragon_vrip.ply.gz", 1_000_000, id="cuda-dragon", marks=pytest.mark.gpu),
    pytest.param("cuda:0", "stanford-bunny.obj", 1_000_000, id="cuda-bunny", marks=pytest.mark.gpu),
])
def test_closest_hits_agree_with_embree(device, mesh_name, rays, builder, rng):
    positions, triangles = load_mesh(shared_scene(mesh_name))
    pool = pool_for(single_mesh_scene(positions, triangles), device, builder)
    origins, directions = random_rays(rng, positions, rays)
    t, inst, tri = cast(pool, origins, directions, device)
    tri = np.where(inst >= 0, tri, -1)
    report = compare_with_embree(positions, triangles, origins, directions, t, tri)
    assert report["hits"] > rays // 10, report
    assert report["mismatches"] == 0, report


@pytest.mark.parametrize("device", devices())
def test_rays_with_zero_and_negative_direction_components_agree_with_embree(device, rng):
    """Wide nodes take each axis's near plane by the sign of the ray's inverse direction: rays along the
    axes and along face diagonals, with +0 and -0 components (whose inverse is +1e30 either way) and
    negative ones, must hit what Embree hits (a wrong pick culls boxes the ray enters)."""
    positions, triangles = load_mesh(shared_scene("stanford-bunny.obj"))
    pool = pool_for(single_mesh_scene(positions, triangles), device, "grid_sah")
    axes = np.eye(3, dtype=np.float32)
    diagonals = [np.float32(np.sqrt(0.5)) * (axes[a] * sa + axes[b] * sb)
                 for a, b in ((0, 1), (1, 2), (0, 2)) for sa in (1, -1) for sb in (1, -1)]
    directions = np.concatenate([axes, -axes, np.array(diagonals)])
    directions = np.where(directions == 0, np.where(rng.random(directions.shape) < 0.5, 0.0, -0.0),
                          directions).astype(np.float32)
    n = 3_000
    lo, hi = positions.min(0), positions.max(0)
    targets = lo + (hi - lo) * rng.random((n, 3))
    d = directions[rng.integers(0, len(directions), n)]
    origins = (targets - 2.0 * np.linalg.norm(hi - lo) * d).astype(np.float32)
    assert (np.signbit(d) & (d == 0)).any() and ((d == 0) & ~np.signbit(d)).any()
    t, inst, tri = cast(pool, origins, d, device)
    tri = np.where(inst >= 0, tri, -1)
    report = compare_with_embree(positions, triangles, origins, d, t, tri)
    assert report["hits"] > n // 4, report
    assert report["mismatches"] == 0, report


@wp.kernel
def empty_slot_entries(origins: wp.array(dtype=wp.vec3), directions: wp.array(dtype=wp.vec3),
                       t_min: wp.array(dtype=float), t_max: wp.array(dtype=float), out: wp.array(dtype=float)):
    """``wide_child_entry`` of the empty slot's box, planes picked by the ray's signs as ``visit_wide_node``
    picks them."""
    i = wp.tid()
    f = make_ray_frame(origins[i], directions[i])
    lo = wp.vec3(EMPTY_SLOT_BOUND)
    hi = wp.vec3(-EMPTY_SLOT_BOUND)
    near = wp.vec3(wp.where(f.inv_direction[0] < 0.0, hi[0], lo[0]), wp.where(f.inv_direction[1] < 0.0, hi[1], lo[1]),
                   wp.where(f.inv_direction[2] < 0.0, hi[2], lo[2]))
    far = wp.vec3(wp.where(f.inv_direction[0] < 0.0, lo[0], hi[0]), wp.where(f.inv_direction[1] < 0.0, lo[1], hi[1]),
                  wp.where(f.inv_direction[2] < 0.0, lo[2], hi[2]))
    out[i] = wide_child_entry(f, near, far, t_min[i], t_max[i])


def test_every_ray_misses_an_empty_wide_slot(rng):
    """Traversal tests no child codes: an empty slot must be missed by its box alone (else EMPTY_CHILD, the
    stack's end marker, would be pushed and the ray would stop early). Rays of every sign pattern with +0,
    -0, tiny and huge components (object-space rays are not normalised), origins up to 1e20 from the world's
    origin (a quarter aimed at the box from afar), t ranges from 0 to 1e30."""
    n = 200_000
    magnitudes = 10.0 ** rng.uniform(-40, 30, (n, 3))
    directions = np.where(rng.random((n, 3)) < 0.5, -1.0, 1.0) * magnitudes
    directions[rng.random((n, 3)) < 0.15] = 0.0
    directions[rng.random((n, 3)) < 0.1] = -0.0
    origins = np.where(rng.random((n, 3)) < 0.5, -1.0, 1.0) * 10.0 ** rng.uniform(-30, 20, (n, 3))
    origins[rng.random((n, 3)) < 0.1] = 0.0
    # and a quarter aimed at the box's centre from afar, where every axis's entry and exit distances
    # nearly agree (an empty box of [1, -1] is entered from about 1e7 on: the far scale covers the gap)
    aimed = slice(0, n // 4)
    unit = directions[aimed] / np.maximum(np.linalg.norm(directions[aimed], axis=1, keepdims=True), 1e-30)
    unit[~np.isfinite(unit).all(1) | (np.abs(unit).sum(1) == 0)] = np.sqrt(1 / 3)
    directions[aimed] = unit
    origins[aimed] = -10.0 ** rng.uniform(5, 20, (n // 4, 1)) * unit
    t_min = np.where(rng.random(n) < 0.5, 0.0, 10.0 ** rng.uniform(-10, 3, n)).astype(np.float32)
    t_max = np.float32(1e30) * np.ones(n, np.float32)
    t_max[: n // 2] = 10.0 ** rng.uniform(0, 30, n // 2)
    args = [wp.array(a.astype(np.float32), dtype=wp.vec3, device="cpu") for a in (origins, directions)]
    out = wp.empty(n, dtype=float, device="cpu")
    wp.launch(empty_slot_entries, dim=n, inputs=[*args, wp.array(t_min, device="cpu"), wp.array(t_max, device="cpu"),
                                                 out], device="cpu")
    entries = out.numpy()
    assert (entries == np.float32(MISSED)).all(), f"{int((entries != np.float32(MISSED)).sum())} rays enter it"


@pytest.mark.parametrize("device", devices())
def test_instanced_scene_agrees_with_flattened_embree(device, rng):
    """Four transformed instances of two meshes against Embree over the flattened world triangles; then the
    next frames, same meshes: two instances moved, then one given the other mesh (the top level is built
    anew for each, where a frame of the same instances only refits it)."""
    from native.scene import ChangeKind

    sphere_p, sphere_t = uv_sphere(24, 48)
    box_p, box_t = box_mesh(np.array([1.0, 2.0, 0.5]))
    meshes = [MeshArrays("sphere", sphere_p, sphere_t, np.zeros(len(sphere_t), np.int32)),
              MeshArrays("box", box_p, box_t, np.zeros(len(box_t), np.int32))]
    xfs = []
    for k in range(4):
        a = rng.standard_normal((3, 3)) * 0.3 + np.eye(3) * (0.5 + 0.3 * k)
        xfs.append(np.concatenate([a, rng.uniform(-3, 3, (3, 1))], 1))
    scene = SceneArrays(meshes, np.array([0, 1, 0, 1], np.int32), np.array(xfs, np.float32))
    pool = pool_for(scene, device)

    def check_against_embree():
        world_p, world_t, tri_base = [], [], []
        base = 0
        for inst, m in enumerate(scene.instance_mesh):
            p = meshes[m].positions.astype(np.float64) @ scene.instance_to_world[inst][:, :3].T.astype(np.float64) \
                + scene.instance_to_world[inst][:, 3]
            tri_base.append(sum(len(w) for w in world_t))
            world_t.append(meshes[m].triangles + base)
            world_p.append(p)
            base += len(p)
        world_p, world_t = np.concatenate(world_p).astype(np.float32), np.concatenate(world_t)
        origins, directions = random_rays(rng, world_p, 20_000)
        t, inst, tri = cast(pool, origins, directions, device)
        flat = np.where(inst >= 0, np.asarray(tri_base)[np.maximum(inst, 0)] + tri, -1)
        report = compare_with_embree(world_p, world_t, origins, directions, t, flat, rel_tol=1e-4)
        assert report["hits"] > 2000, report
        assert report["mismatches"] == 0, report

    check_against_embree()
    for m in meshes:
        m.change = ChangeKind.UNCHANGED
    moved = scene.instance_to_world.copy()
    moved[0, :, 3] += 2.5
    moved[3, :, 3] -= 1.5
    scene.instance_to_world = moved
    pool.update(scene)
    check_against_embree()
    scene.instance_mesh = np.array([0, 1, 1, 1], np.int32)
    pool.update(scene)
    check_against_embree()


@pytest.mark.parametrize("device", devices())
def test_any_hit_agrees_with_closest_hit(device, rng):
    p, tris = uv_sphere(16, 32)
    pool = pool_for(single_mesh_scene(p, tris), device)
    origins, directions = random_rays(rng, p, 5000)
    t, inst, _ = cast(pool, origins, directions, device)
    for limit in (0.5, 2.0, 10.0):
        _, occluded, _ = cast(pool, origins, directions, device, t_max=limit, any_hit=True)
        assert np.array_equal(occluded >= 0, (inst >= 0) & (t < limit))


def edge_and_vertex_targets(positions, triangles, rng, count):
    """Points exactly on shared vertices and (rounded) on shared edges of a closed mesh."""
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    s = rng.random((len(edges), 1)).astype(np.float32)
    on_edges = positions[edges[:, 0]] * (1 - s) + positions[edges[:, 1]] * s
    mids = 0.5 * (positions[edges[:, 0]] + positions[edges[:, 1]])
    targets = np.concatenate([positions, on_edges, mids]).astype(np.float32)
    return targets[rng.permutation(len(targets))[:count]]


@pytest.mark.parametrize("device", devices())
def test_watertight_on_shared_edges_and_vertices(device, rng):
    """Rays from inside a closed mesh through its vertices and edges must all hit (no leaks)."""
    p, tris = uv_sphere(120, 240)
    pool = pool_for(single_mesh_scene(p, tris), device)
    targets = edge_and_vertex_targets(p, tris, rng, 100_000)
    assert len(targets) >= 100_000
    for origin in ([0.0, 0.0, 0.0], [0.1, -0.2, 0.05], [0.31, 0.27, -0.4]):
        o = np.tile(np.float32(origin), (len(targets), 1))
        d = targets - o
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        _, inst, _ = cast(pool, o, d, device)
        assert int((inst < 0).sum()) == 0, f"{int((inst < 0).sum())} leaks from {origin}"


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("builder", ["lbvh", "hlbvh2", "grid_sah"])
def test_hits_stay_exact_after_a_refit(device, builder, rng):
    """Moved vertices, same topology: the refit tree must still find exactly Embree's hits on the moved
    mesh."""
    from native.scene import ChangeKind

    p, tris = uv_sphere(24, 48)
    scene = single_mesh_scene(p, tris)
    pool = pool_for(scene, device, builder)
    pool.forced_mode = "refit"
    moved = (p * 1.1 + 0.01 * rng.standard_normal(p.shape)).astype(np.float32)
    scene.meshes[0] = MeshArrays("mesh", moved, tris, np.zeros(len(tris), np.int32), change=ChangeKind.POSITIONS)
    stats = pool.update(scene)
    assert stats.refit == ["mesh"]
    origins, directions = random_rays(rng, moved, 20_000)
    t, inst, tri = cast(pool, origins, directions, device)
    report = compare_with_embree(moved, tris, origins, directions, t, np.where(inst >= 0, tri, -1))
    assert report["hits"] > 2000 and report["mismatches"] == 0, report


@pytest.mark.parametrize("device", devices())
def test_split_trees_of_slanted_walls_stay_exact_before_and_after_a_refit(device, rng):
    """Meshes of small well-shaped triangles are no longer split (bvh/triangle_split.py), so the split tree
    is held to Embree's hits here, on rotated rooms whose walls are split, built and then refit after the
    vertices moved: the refit cuts the moved triangles into the build's pieces, so the policy keeps it
    (with whole-triangle boxes its SAH grew 2.4x, and the policy rebuilt the mesh every frame)."""
    from native.bvh.triangle_split import split_pieces
    from native.scene import ChangeKind

    p, tris = rotated_rooms(4, 60)
    pieces = split_pieces(wp.array(p, dtype=wp.vec3, device=device),
                          wp.array(tris.astype(np.int32), dtype=wp.int32, device=device), 1.3).numpy()
    assert pieces.sum() > 1.2 * len(tris)
    scene = single_mesh_scene(p, tris)
    pool = pool_for(scene, device, "grid_sah")
    for step in range(2):
        if step == 1:
            p = (p * 1.02 + 0.002 * rng.standard_normal(p.shape)).astype(np.float32)
            scene.meshes[0] = MeshArrays("mesh", p, tris, np.zeros(len(tris), np.int32), change=ChangeKind.POSITIONS)
            assert pool.update(scene).refit == ["mesh"]
        origins, directions = random_rays(rng, p, 20_000)
        t, inst, tri = cast(pool, origins, directions, device)
        report = compare_with_embree(p, tris, origins, directions, t, np.where(inst >= 0, tri, -1))
        assert report["hits"] > 5000 and report["mismatches"] == 0, (step, report)


@pytest.mark.parametrize("builder", ["lbvh", "hlbvh2"])
@pytest.mark.parametrize("device", devices())
def test_repeated_rebuilds_replay_one_captured_build_and_stay_exact(device, builder, rng):
    """A mesh rebuilt every frame (the update policy forced to rebuild) is rebuilt directly
    the first time, then through one captured build (recorded at the second, replayed after; on the CPU a
    "replay" is a direct build). Every frame moves the vertices differently, and its hits must be
    Embree's over that frame's positions: a replay over stale positions, or over the triangles of another
    pool layout, shows as mismatches."""
    from native.scene import ChangeKind

    p, tris = uv_sphere(24, 48)
    scene = single_mesh_scene(p, tris)
    pool = pool_for(scene, device, builder)
    pool.forced_mode = "rebuild"
    for frame in range(1, 5):
        moved = (p * (1.0 + 0.2 * frame) + 0.05 * rng.standard_normal(p.shape)).astype(np.float32)
        scene.meshes[0] = MeshArrays("mesh", moved, tris, np.zeros(len(tris), np.int32), change=ChangeKind.POSITIONS)
        stats = pool.update(scene)
        assert stats.built == ["mesh"], f"frame {frame}: {stats}"
        slot = pool.slots["mesh"]
        assert slot.rebuilds == frame
        assert (slot.captured is not None) == (frame >= 2)
        if frame >= 2:
            copies = slot.positions.capacity + slot.triangles.capacity  # (and on a GPU the graph's tree)
            assert pool.nbytes >= slot.captured.held_bytes >= copies
            assert (slot.captured.held_bytes > copies) == pool.device.is_cuda
            assert slot.captured.builds == frame - 1
            assert slot.captured.replays == (frame - 1 if pool.device.is_cuda else 0)
        origins, directions = random_rays(rng, moved, 20_000)
        t, inst, tri = cast(pool, origins, directions, device)
        report = compare_with_embree(moved, tris, origins, directions, t, np.where(inst >= 0, tri, -1))
        assert report["hits"] > 2000 and report["mismatches"] == 0, (frame, report)
    pool.release()


def test_profiled_pool_times_each_refit_stage_and_traces_the_same(rng):
    """``profile_stages`` only adds synchronised timers: every refit stage shows up, and the moved mesh's hits
    are those of an unprofiled pool."""
    from native.scene import ChangeKind

    p, tris = uv_sphere(16, 32)
    moved = (p * 1.05).astype(np.float32)
    hits = []
    for profile in (False, True):
        scene = single_mesh_scene(p, tris)
        pool = GeometryPool(wp.get_device("cpu"), "lbvh", profile_stages=profile)
        pool.update(scene)
        scene.meshes[0] = MeshArrays("mesh", moved, tris, np.zeros(len(tris), np.int32), change=ChangeKind.POSITIONS)
        assert pool.update(scene).refit == ["mesh"]
        origins, directions = random_rays(np.random.default_rng(3), moved, 2000)
        hits.append(cast(pool, origins, directions, "cpu"))
        if profile:
            stages = set(pool.stage_seconds)
            assert {"refit: upload positions", "refit: binary tree", "refit: wide boxes",
                    "instances and top level"} <= stages
            assert all(v >= 0.0 for v in pool.stage_seconds.values())
        else:
            assert pool.stage_seconds is None
    for plain, profiled in zip(*hits):
        assert np.array_equal(plain, profiled)


def test_a_shading_change_reuploads_materials_without_bvh_work():
    """ChangeKind.SHADING (faces given other materials, same geometry): no refit, no build, and the pool's
    per-triangle material ids are the new ones."""
    from native.scene import ChangeKind

    p, tris = uv_sphere(8, 16)
    scene = single_mesh_scene(p, tris)
    pool = GeometryPool(wp.get_device("cpu"), "lbvh")
    pool.update(scene)
    materials = np.arange(len(tris), dtype=np.int32) % 3
    scene.meshes[0] = MeshArrays("mesh", p, tris, materials, change=ChangeKind.SHADING)
    stats = pool.update(scene)
    assert stats.built == [] and stats.refit == [] and stats.unchanged == ["mesh"]
    assert np.array_equal(pool.shading["triangle_material"].numpy(), materials)


def test_changed_meshes_rewrite_only_their_own_shading_ranges(rng):
    """A deforming mesh's positions change every frame, its materials rarely: a frame rewrites a changed
    mesh's range of the material ids and corner normals only where they differ from what was uploaded, and
    everything again only when the layout changes (here a mesh losing its normals). After every frame the
    arrays must hold exactly the concatenation of every mesh's current shading."""
    from native.scene import ChangeKind

    p, tris = uv_sphere(8, 16)
    t = len(tris)

    def normals(scale):
        n = rng.standard_normal((t, 3, 3)).astype(np.float32) * scale
        return n / np.linalg.norm(n, axis=2, keepdims=True)

    meshes = [MeshArrays("a", p, tris, np.zeros(t, np.int32)),
              MeshArrays("b", p + 3.0, tris, np.ones(t, np.int32), corner_normals=normals(1.0)),
              MeshArrays("c", p + 6.0, tris, np.full(t, 2, np.int32), corner_normals=normals(1.0))]
    scene = SceneArrays(meshes, np.arange(3, dtype=np.int32), np.repeat(np.eye(4, dtype=np.float32)[None, :3], 3, 0))
    pool = GeometryPool(wp.get_device("cpu"), "lbvh")
    pool.update(scene)
    for m in scene.meshes:
        m.change = ChangeKind.UNCHANGED

    def expect_current():
        ordered = [next(m for m in scene.meshes if m.key == k) for k in pool.order]
        assert np.array_equal(pool.shading["triangle_material"].numpy(),
                              np.concatenate([m.material_indices for m in ordered]))
        with_normals = [m.corner_normals.reshape(-1, 3) for m in ordered if m.corner_normals is not None]
        if with_normals:
            assert np.array_equal(pool.shading["corner_normals"].numpy(), np.concatenate(with_normals))

    def frame(**changes):
        before = dict(pool.shading)
        for key, (change, fields) in changes.items():
            i = next(i for i, m in enumerate(scene.meshes) if m.key == key)
            old = scene.meshes[i]
            kept = dict(positions=old.positions, triangles=old.triangles, material_indices=old.material_indices.copy(),
                        corner_normals=None if old.corner_normals is None else old.corner_normals.copy())
            kept.update(fields)
            scene.meshes[i] = MeshArrays(key, kept["positions"], kept["triangles"], kept["material_indices"],
                                         corner_normals=kept["corner_normals"], change=change)
        pool.update(scene)
        expect_current()
        for m in scene.meshes:
            m.change = ChangeKind.UNCHANGED
        return all(pool.shading[k] is before[k] for k in before)

    # a moves, same materials; b moves with new normals and one face repainted: ranges rewritten in place
    assert frame(a=(ChangeKind.POSITIONS, dict(positions=p * 1.01)))
    repainted = scene.meshes[1].material_indices.copy()
    repainted[5] = 7
    assert frame(b=(ChangeKind.POSITIONS, dict(positions=p * 1.02 + 3.0, corner_normals=normals(2.0),
                                               material_indices=repainted)))
    assert frame(c=(ChangeKind.SHADING, dict(material_indices=np.full(t, 4, np.int32))))
    # c shaded flat now: where b's normals end and whose they are changed, so everything is uploaded again
    assert not frame(c=(ChangeKind.SHADING, dict(corner_normals=None)))
    assert frame(b=(ChangeKind.POSITIONS, dict(positions=p + 3.0, corner_normals=normals(3.0))))
    # a caller repainting a face in place, the same array object marked changed
    scene.meshes[0].material_indices[3] = 9
    scene.meshes[0].change = ChangeKind.SHADING
    pool.update(scene)
    expect_current()


@pytest.mark.parametrize("device", devices())
def test_the_top_level_follows_a_refit_mesh_out_of_its_old_box(device, rng):
    """Two meshes, one refit far beyond its old bounds: the top level reads each mesh's root box from the
    pool (written in place by the refit), so rays towards the moved mesh still find Embree's hits there and
    the unmoved mesh keeps its own."""
    from native.scene import ChangeKind

    sphere_p, sphere_t = uv_sphere(16, 32)
    box_p, box_t = box_mesh(np.array([1.0, 1.0, 1.0]))
    meshes = [MeshArrays("sphere", sphere_p, sphere_t, np.zeros(len(sphere_t), np.int32)),
              MeshArrays("box", box_p, box_t, np.zeros(len(box_t), np.int32))]
    identity = np.concatenate([np.eye(3), np.zeros((3, 1))], 1)
    scene = SceneArrays(meshes, np.array([0, 1], np.int32), np.array([identity, identity + [[0, 0, 0, 5]] * 3],
                                                                       np.float32))
    pool = pool_for(scene, device)
    moved = (sphere_p * 1.2 + np.array([0.0, 4.0, 0.0])).astype(np.float32)  # out of its first box
    scene.meshes[0] = MeshArrays("sphere", moved, sphere_t, np.zeros(len(sphere_t), np.int32),
                                 change=ChangeKind.POSITIONS)
    scene.meshes[1].change = ChangeKind.UNCHANGED
    stats = pool.update(scene)
    assert stats.refit == ["sphere"] or stats.built == ["sphere"]
    world_p = np.concatenate([moved, box_p + 5.0]).astype(np.float32)
    world_t = np.concatenate([sphere_t, box_t + len(moved)])
    origins, directions = random_rays(rng, world_p, 20_000)
    t, inst, tri = cast(pool, origins, directions, device)
    flat = np.where(inst >= 0, np.where(inst == 0, tri, tri + len(sphere_t)), -1)
    report = compare_with_embree(world_p, world_t, origins, directions, t, flat, rel_tol=1e-4)
    assert report["hits"] > 2000 and report["mismatches"] == 0, report
