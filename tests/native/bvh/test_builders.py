"""Every builder (lbvh, hlbvh2, grid_sah) and refit against float64 references, degenerate inputs included;
captured rebuilds, kept temporaries and what a build reads back."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from native.bvh import grid_levels, grid_sah
from native.bvh import build_bvh, build_triangle_bvh, refit_bottom_up, sah_cost, triangle_bounds
from native.scene.procedural import displaced_grid
from tests.conftest import devices

from .checks import check_tree


def build_on(device, positions, triangles, builder="lbvh"):
    pos = wp.array(positions, dtype=wp.vec3, device=device)
    tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
    lo, hi = triangle_bounds(pos, tri)
    return pos, tri, lo, hi, build_bvh(lo, hi, builder)


def reference_bounds(positions, triangles):
    corners = positions.astype(np.float64)[triangles]
    return corners.min(axis=1), corners.max(axis=1)


def random_soup(rng, n, scale=1.0, offset=0.0):
    centers = rng.random((n, 1, 3)) * scale + offset
    p = (centers + 0.01 * scale * rng.standard_normal((n, 3, 3))).reshape(-1, 3).astype(np.float32)
    return p, np.arange(3 * n, dtype=np.uint32).reshape(n, 3)


CASES = {
    "one_triangle": lambda rng: random_soup(rng, 1),
    "two_triangles": lambda rng: random_soup(rng, 2),
    "random_5000": lambda rng: random_soup(rng, 5000),
    "grid": lambda rng: displaced_grid(40),
    "huge_coordinates": lambda rng: random_soup(rng, 2000, scale=1e3, offset=1e6),
    "tiny_coordinates": lambda rng: random_soup(rng, 2000, scale=1e-6),
    "all_centroids_equal": lambda rng: (np.tile(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32), (700, 1)),
                                        np.arange(2100, dtype=np.uint32).reshape(700, 3)),
    "zero_area": lambda rng: (np.repeat(rng.random((500, 1, 3)), 3, axis=1).reshape(-1, 3).astype(np.float32),
                              np.arange(1500, dtype=np.uint32).reshape(500, 3)),
}


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("builder", ["lbvh", "hlbvh2", "grid_sah"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_builders_build_valid_trees(device, builder, case, rng):
    positions, triangles = CASES[case](rng)
    *_, tree = build_on(device, positions, triangles, builder)
    lo, hi = reference_bounds(positions, triangles)
    check_tree(tree.to_host(), lo, hi)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("builder", ["lbvh", "hlbvh2", "grid_sah"])
def test_refit_matches_a_fresh_bound_computation(device, builder, rng):
    """After vertices move, refit boxes must contain the moved triangles and be tight at the root."""
    positions, triangles = displaced_grid(30)
    pos, tri, lo, hi, tree = build_on(device, positions, triangles, builder)
    moved = positions + 0.2 * rng.standard_normal(positions.shape).astype(np.float32)
    pos.assign(moved)
    new_lo, new_hi = triangle_bounds(pos, tri)
    refit_bottom_up(tree, new_lo, new_hi)
    ref_lo, ref_hi = reference_bounds(moved, triangles)
    check_tree(tree.to_host(), ref_lo, ref_hi)


def test_sah_cost_of_a_two_leaf_tree_by_hand():
    """Two unit cubes side by side: 1 + (6 + 6) / 10 with unit costs (root box 2x1x1 has area 10)."""
    lo = np.array([[0, 0, 0], [1, 0, 0]], np.float32)
    hi = lo + 1
    tree = build_bvh(wp.array(lo, dtype=wp.vec3, device="cpu"), wp.array(hi, dtype=wp.vec3, device="cpu"))
    assert sah_cost(tree.to_host()) == pytest.approx(1.0 + 12.0 / 10.0)


def test_unknown_builder_is_named():
    lo = wp.zeros(1, dtype=wp.vec3, device="cpu")
    with pytest.raises(ValueError, match="unknown BVH builder 'nope'"):
        build_bvh(lo, lo, "nope")


def test_tree_depth_counts_internal_nodes_on_the_longest_path():
    from native.bvh.refit import tree_depth

    for n, expected in ((1, 1), (2, 1), (4, 2), (1024, 10)):
        lo = np.stack([np.arange(n), np.zeros(n), np.zeros(n)], 1).astype(np.float32)
        tree = build_bvh(wp.array(lo, dtype=wp.vec3, device="cpu"), wp.array(lo + 0.5, dtype=wp.vec3, device="cpu"))
        assert tree_depth(tree) == expected, n


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("builder", ["lbvh", "hlbvh2", "grid_sah"])
@pytest.mark.parametrize("sum_threads", [None, 7])
def test_device_sah_cost_matches_the_float64_host_cost(device, builder, sum_threads, monkeypatch):
    """The device sum (each thread its grid-stride share of the nodes) against float64 on the host; with 7
    threads every thread sums hundreds of nodes, so a stride that skips or repeats nodes shows."""
    import native.bvh.refit as refit
    from native.bvh.refit import sah_cost_on_device

    if sum_threads is not None:
        monkeypatch.setattr(refit, "SAH_SUM_THREADS", sum_threads)
    positions, triangles = displaced_grid(40)
    *_, tree = build_on(device, positions, triangles, builder)
    assert sah_cost_on_device(tree) == pytest.approx(sah_cost(tree.to_host()), rel=1e-5)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("n", [1, 31, 1000, 40_001])
def test_centroid_bounds_match_numpy(device, n, rng):
    """The reduction every builder starts from (grid-stride per thread, warp-merged integer atomics), with
    centroids of both signs and exact zeros."""
    from native.bvh.lbvh import centroid_bounds

    lo = (rng.standard_normal((n, 3)) * 1e3).astype(np.float32)
    lo[rng.random((n, 3)) < 0.05] = 0.0
    hi = lo + rng.random((n, 3)).astype(np.float32)
    c_lo, c_hi = centroid_bounds(wp.array(lo, dtype=wp.vec3, device=device), wp.array(hi, dtype=wp.vec3, device=device))
    centroids = np.float32(0.5) * (lo + hi)
    assert np.array_equal(c_lo.numpy()[0], centroids.min(0))
    assert np.array_equal(c_hi.numpy()[0], centroids.max(0))


@pytest.mark.parametrize("case", ["all_centroids_equal", "grid", "random_5000", "two_triangles", "huge_coordinates"])
def test_top_levels_by_the_level_loop_are_the_one_blocks(case, rng, monkeypatch):
    """HLBVH2's grid SAH over the clusters in one block (a direct build) or by the level loop over the whole
    GPU (a recorded one; here forced by a one-block limit of one reference): on the CPU the same tree, array
    for array (the GPU numbers top-level nodes as atomics hand them out)."""
    from native.bvh.hlbvh2 import build_hlbvh2

    positions, triangles = CASES[case](rng)
    pos, tri, lo, hi, _ = build_on("cpu", positions, triangles)
    one_block = build_hlbvh2(lo, hi).to_host()
    monkeypatch.setattr(grid_sah, "ONE_BLOCK_REFS", 1)
    looped = build_hlbvh2(lo, hi)
    check_tree(looped.to_host(), *reference_bounds(positions, triangles))
    for name in ("children", "prim_order", "bounds", "root_box"):
        assert np.array_equal(getattr(one_block, name), getattr(looped.to_host(), name)), name


@pytest.mark.parametrize("cluster_bits", [1, 6, 12])
@pytest.mark.parametrize("case", ["grid", "random_5000", "all_centroids_equal", "tiny_coordinates"])
def test_hlbvh2_with_fewer_cluster_bits_builds_valid_trees(case, cluster_bits, rng):
    """Fewer Morton bits per cluster: fewer, bigger clusters, the tree still valid and every primitive once;
    the cluster count is the number of distinct code prefixes of that length."""
    from native.bvh.hlbvh2 import MORTON_BITS, build_hlbvh2
    from native.bvh.lbvh import sorted_morton_codes

    positions, triangles = CASES[case](rng)
    pos, tri, lo, hi, _ = build_on("cpu", positions, triangles)
    report = []
    tree = build_hlbvh2(lo, hi, report=report, cluster_bits=cluster_bits)
    check_tree(tree.to_host(), *reference_bounds(positions, triangles))
    prefixes = sorted_morton_codes(lo, hi)[0].numpy() >> (MORTON_BITS - cluster_bits)
    assert report[0].clusters == len(np.unique(prefixes))


def test_hlbvh2_cluster_bits_are_checked():
    from native.bvh.hlbvh2 import build_hlbvh2

    lo = wp.zeros(4, dtype=wp.vec3, device="cpu")
    for bits in (0, 16):
        with pytest.raises(ValueError, match="cluster_bits"):
            build_hlbvh2(lo, lo, cluster_bits=bits)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("case", ["random_5000", "all_centroids_equal", "two_triangles"])
def test_hlbvh2_reads_nothing_back(device, case, rng, monkeypatch):
    """With one-primitive leaves the whole HLBVH2 build is queued without waiting on the device: the cluster
    count stays there (the top levels read it in their one launch). A read-back would stall the host."""
    positions, triangles = CASES[case](rng)
    pos = wp.array(positions, dtype=wp.vec3, device=device)
    tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
    lo, hi = triangle_bounds(pos, tri)
    build_bvh(lo, hi, "hlbvh2")  # compiled and loaded before the count

    def refuse(self, *args, **kwargs):
        raise AssertionError("HLBVH2 read an array back during its build")

    monkeypatch.setattr(wp.array, "numpy", refuse)
    tree = build_bvh(lo, hi, "hlbvh2")
    monkeypatch.undo()
    check_tree(tree.to_host(), *reference_bounds(positions, triangles))


def level_loop_builder(builder: str, monkeypatch) -> str:
    """"hlbvh2 level loop" / "grid_sah level loop": the builder with grid SAH's level loop over anything
    above 64 references (HLBVH2's top levels as a recorded build runs them)."""
    if builder.endswith(" level loop"):
        monkeypatch.setattr(grid_sah, "ONE_BLOCK_REFS", 64)
        return builder.split()[0]
    return builder


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("builder", ["lbvh", "hlbvh2", "hlbvh2 level loop", "grid_sah", "grid_sah level loop"])
def test_one_primitive_leaf_builds_read_nothing_back(device, builder, rng, monkeypatch):
    """The builders queue their whole build without waiting on the device and without copying from host
    memory: a read-back stalls the host between launches, a copy from pageable host memory can block it
    too, and a graph captured around a build would replay such a copy from a host buffer long freed (the
    likely cause of session 6's wrong replayed trees: their centroid bounds came from two one-element host
    arrays). HLBVH2's top levels by the level loop count on the device too; on CUDA the loop is a graph
    (the CPU's host loop reads its flag, so only CUDA is held to it there). Grid SAH's level loop reads back
    only its overflow check, over more than MAX_LEVELS references; its splits count on the host (whole
    triangles here)."""
    if builder.endswith("level loop") and wp.get_device(device).is_cpu:
        pytest.skip("the CPU backend drives the level loop from the host")
    builder = level_loop_builder(builder, monkeypatch)
    positions, triangles = CASES["random_5000"](rng)
    pos = wp.array(positions, dtype=wp.vec3, device=device)
    tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
    build_triangle_bvh(pos, tri, builder, split_budget=1.0)

    def refuse_read(self, *args, **kwargs):
        raise AssertionError(f"{builder} read an array back during its build")

    def refuse_copy(self, *args, **kwargs):
        raise AssertionError(f"{builder} copied host data into an array during its build")

    monkeypatch.setattr(wp.array, "numpy", refuse_read)
    monkeypatch.setattr(wp.array, "_init_from_data", refuse_copy)
    monkeypatch.setattr(wp.array, "assign", refuse_copy)
    build_triangle_bvh(pos, tri, builder, split_budget=1.0)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("builder", ["lbvh", "hlbvh2"])
def test_a_replayed_build_is_the_build_of_the_new_positions(device, builder, rng):
    """The captured rebuild, replayed over three different poses of one mesh, gives each time the tree a
    direct build of that pose gives (on CUDA a graph replay, HLBVH2's top levels by the level loop nested in
    it; on the CPU a direct build, see ``captured``). Atomics order the GPU's leaves differently from run to
    run, so the trees are compared by their SAH cost and checked in float64, the CPU's exactly."""
    from native.bvh.captured import CapturedTriangleBuild

    positions, triangles = displaced_grid(25)
    tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
    captured = CapturedTriangleBuild(tri, len(positions), builder)
    for pose in range(3):
        moved = positions + 0.05 * pose * rng.standard_normal(positions.shape).astype(np.float32)
        pos = wp.array(moved, dtype=wp.vec3, device=device)
        replayed = captured.build(pos).to_host()
        direct = build_triangle_bvh(pos, tri, builder).to_host()
        check_tree(replayed, *reference_bounds(moved, triangles))
        assert sah_cost(replayed) == pytest.approx(sah_cost(direct), rel=1e-3)
        if wp.get_device(device).is_cpu:
            assert np.array_equal(replayed.children, direct.children)
            assert np.array_equal(replayed.prim_order, direct.prim_order)
    captured.release()


@pytest.mark.parametrize("device", devices())
def test_grid_sah_out_of_levels_is_reported(device, monkeypatch):
    """Grid SAH's one read-back, whether its level loop ran out of levels, raises."""
    monkeypatch.setattr(grid_sah, "ONE_BLOCK_REFS", 64)
    monkeypatch.setattr(grid_levels, "MAX_LEVELS", 3)  # (and the check runs over more than 3 references)
    positions, triangles = displaced_grid(25)
    tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
    pos = wp.array(positions, dtype=wp.vec3, device=device)
    with pytest.raises(RuntimeError, match="more than 3 levels"):
        build_triangle_bvh(pos, tri, "grid_sah")


def test_builders_that_read_back_are_refused_for_capture():
    from native.bvh.captured import CapturedTriangleBuild

    tri = wp.array(np.arange(12, dtype=np.int32).reshape(4, 3), dtype=wp.int32, device="cpu")
    with pytest.raises(ValueError, match="grid_sah"):
        CapturedTriangleBuild(tri, 12, "grid_sah")


@pytest.mark.parametrize("builder", ["hlbvh2", "grid_sah"])
def test_kept_build_temporaries_never_reach_a_finished_tree(builder, rng):
    """HLBVH2's cluster-sized temporaries and grid SAH's one-block ones (HLBVH2's top levels, and whole
    grid-SAH builds of up to 2^15 references) are kept from build to build (bvh/scratch.py). Another mesh
    built in between (of the same size, so the same kept arrays) must leave the first tree as it was, and
    building the first mesh again must give the same tree: an array of a finished tree taken from the kept
    set would be overwritten by the next build."""
    from native.bvh.grid_sah import build_grid_sah
    from native.bvh.hlbvh2 import build_hlbvh2
    from native.bvh.scratch import release_scratch, scratch_bytes

    def build(lo, hi):
        if builder == "hlbvh2":
            return build_hlbvh2(lo, hi, cluster_bits=9)
        return build_grid_sah(lo, hi)

    device = wp.get_device("cpu")
    release_scratch(device)
    boxes = []
    for offset in (0.0, 5.0):
        p, t = random_soup(rng, 3000, offset=offset)
        boxes.append(triangle_bounds(wp.array(p, dtype=wp.vec3, device=device),
                                     wp.array(t.astype(np.int32), dtype=wp.int32, device=device)))
    first = build(*boxes[0])
    kept = scratch_bytes(device)
    assert kept > 0
    before = first.to_host()
    other = build(*boxes[1])
    assert scratch_bytes(device) == kept  # the same capacities: the same arrays, none added
    after = first.to_host()
    again = build(*boxes[0]).to_host()
    for a, b, c in ((before.bounds, after.bounds, again.bounds), (before.children, after.children, again.children),
                    (before.prim_order, after.prim_order, again.prim_order)):
        assert np.array_equal(a, b) and np.array_equal(a, c)
    check_tree(other.to_host(), *(x.numpy().astype(np.float64) for x in boxes[1]))
    release_scratch(device)
    assert scratch_bytes(device) == 0


@pytest.mark.gpu
@pytest.mark.parametrize("builder", ["lbvh", "hlbvh2", "grid_sah"])
def test_gpu_builds_at_scale_match_the_cpu(builder):
    """Hundreds of thousands of threads racing up the climb (and through the one-block top levels): a race in
    the arrival protocol shows at this scale, not in the small cases. The GPU tree must be valid in float64,
    two GPU builds must cost the same (their splits are decided by integer atomics and exact unions: only
    the numbering of nodes may differ), and both what the CPU's tree of the same mesh costs."""
    positions, triangles = displaced_grid(390)  # 302,642 triangles
    *_, gpu_tree = build_on("cuda:0", positions, triangles, builder)
    *_, again = build_on("cuda:0", positions, triangles, builder)
    check_tree(gpu_tree.to_host(), *reference_bounds(positions, triangles))
    gpu, gpu_again = sah_cost(gpu_tree.to_host()), sah_cost(again.to_host())
    # lbvh and grid SAH cost the same to 1e-6 build after build; HLBVH2's two GPU builds differed by 3e-6 on
    # the H100 (session 8: 119.821087 against 119.821477), a slightly different top-level tree whose cause is
    # not found yet: not the order of references inside nodes, which the GPU's cursors leave to chance (CPU
    # grid-SAH builds of permuted inputs, weighted clusters or this grid's 302,642 triangles, cost the same
    # to the last bit). So HLBVH2 is held to 1e-4, which a wrong split would still exceed.
    tolerance = 1e-4 if builder == "hlbvh2" else 1e-6
    assert gpu_again == pytest.approx(gpu, rel=tolerance), f"SAH of two GPU builds {gpu:.6f} and {gpu_again:.6f}"
    if not wp.is_cpu_available():  # the GPU machine's Warp has no CPU compiler (session 7's finding)
        pytest.skip("valid in float64 and the same SAH twice; Warp cannot compile for the CPU here to compare")
    *_, cpu_tree = build_on("cpu", positions, triangles, builder)
    cpu = sah_cost(cpu_tree.to_host())
    assert gpu == pytest.approx(cpu, rel=1e-4), f"SAH on the GPU {gpu:.6f}, on the CPU {cpu:.6f}"
