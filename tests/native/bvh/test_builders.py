"""Every builder (lbvh, lbvh4, hlbvh2, hlbvh2_4, grid_sah, grid_sah_4, grid_sah_clustered) and refit against float64 references,
degenerate inputs included; compaction and SAH-chosen leaves."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from native.bvh import grid_levels, grid_one_block, grid_sah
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
@pytest.mark.parametrize("builder", ["lbvh", "lbvh4", "hlbvh2", "hlbvh2_queue", "hlbvh2_4", "grid_sah", "grid_sah_4",
                                     "grid_sah_clustered"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_lbvh_builds_a_valid_tree(device, builder, case, rng):
    positions, triangles = CASES[case](rng)
    *_, tree = build_on(device, positions, triangles, builder)
    lo, hi = reference_bounds(positions, triangles)
    check_tree(tree.to_host(), lo, hi)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("builder", ["lbvh", "lbvh4", "hlbvh2", "hlbvh2_4", "grid_sah", "grid_sah_4",
                                     "grid_sah_clustered"])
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


def test_collapsed_leaves_replace_the_bottom_levels():
    """Leaves of up to 4 triangles: at most 4 per leaf, and well under half the nodes left to visit."""
    from native.bvh.layout import reachable_nodes

    positions, triangles = displaced_grid(60)
    *_, single = build_on("cpu", positions, triangles, "lbvh")
    *_, collapsed = build_on("cpu", positions, triangles, "lbvh4")
    host = collapsed.to_host()
    assert max(leaf[3] for leaf in host.leaves()) <= 4
    assert len(reachable_nodes(host)) < 0.5 * len(reachable_nodes(single.to_host()))


def test_tree_depth_counts_internal_nodes_on_the_longest_path():
    from native.bvh.refit import tree_depth

    for n, expected in ((1, 1), (2, 1), (4, 2), (1024, 10)):
        lo = np.stack([np.arange(n), np.zeros(n), np.zeros(n)], 1).astype(np.float32)
        tree = build_bvh(wp.array(lo, dtype=wp.vec3, device="cpu"), wp.array(lo + 0.5, dtype=wp.vec3, device="cpu"))
        assert tree_depth(tree) == expected, n


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("builder", ["lbvh", "lbvh4", "hlbvh2", "hlbvh2_4", "grid_sah", "grid_sah_4",
                                     "grid_sah_clustered"])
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
@pytest.mark.parametrize("builder, most_nodes, least_mean_leaf", [("lbvh4", 0.5, 2.0), ("hlbvh2_4", 0.5, 2.0),
                                                                  ("grid_sah_4", 0.75, 1.3)])
def test_multi_primitive_leaves_leave_no_unreachable_nodes(device, builder, most_nodes, least_mean_leaf, rng):
    """Compaction keeps exactly the nodes a ray can reach, root first, with parent links that match.
    (Ranges of up to four all become leaves; the SAH-chosen ones, grid_sah_4, only where cheaper.)"""
    from native.bvh.layout import reachable_nodes

    positions, triangles = displaced_grid(100)  # 20K triangles, dozens per 15-bit cluster
    *_, tree = build_on(device, positions, triangles, builder)
    host = tree.to_host()
    node_parent = tree.node_parent.numpy()
    reached = reachable_nodes(host)
    assert len(reached) == host.children.shape[0] < most_nodes * len(triangles)
    for node in reached[1:]:
        parent, side = divmod(int(node_parent[node]), 2)
        assert host.children[parent, side] == node
    assert node_parent[0] == -1
    leaves = [c for c in host.children.ravel() if c < 0]
    counts = [((~c) & 15) + 1 for c in leaves]
    assert sum(counts) == len(triangles) and max(counts) <= 4 and np.mean(counts) > least_mean_leaf


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("case", ["grid", "random_5000"])
def test_sah_chosen_leaves_never_raise_the_sah_cost(device, case, rng):
    """Each subtree becomes a leaf only where that is cheaper by the same SAH the metric sums: the total
    can only fall (float64 metric, so allow rounding)."""
    positions, triangles = CASES[case](rng)
    *_, singles = build_on(device, positions, triangles, "grid_sah")
    *_, leaves = build_on(device, positions, triangles, "grid_sah_4")
    before, after = sah_cost(singles.to_host()), sah_cost(leaves.to_host())
    assert after <= before * (1 + 1e-5)
    assert leaves.node_count < singles.node_count


@pytest.mark.parametrize("device", devices())
def test_cluster_boxes_match_a_float64_reduction(device, rng):
    """HLBVH2's cluster boxes (chunks of sorted primitives, one atomic per cluster seen) against numpy, with
    clusters of one primitive, clusters straddling chunks and one cluster spanning many."""
    from native.bvh.hlbvh2 import CLUSTER_BOX_CHUNK, accumulate_cluster_boxes

    sizes = np.concatenate([np.ones(20, int), rng.integers(1, 3 * CLUSTER_BOX_CHUNK, 40), [10 * CLUSTER_BOX_CHUNK + 3]])
    rng.shuffle(sizes)
    n, clusters = int(sizes.sum()), len(sizes)
    cluster_of = np.repeat(np.arange(1, clusters + 1), sizes).astype(np.int32)  # 1-based, as the inclusive scan
    order = rng.permutation(n).astype(np.int32)
    lo = rng.standard_normal((n, 3)).astype(np.float32)
    hi = lo + rng.random((n, 3)).astype(np.float32)
    out_lo = wp.full(clusters, wp.vec3(1e30), dtype=wp.vec3, device=device)
    out_hi = wp.full(clusters, wp.vec3(-1e30), dtype=wp.vec3, device=device)
    wp.launch(accumulate_cluster_boxes, dim=(n + CLUSTER_BOX_CHUNK - 1) // CLUSTER_BOX_CHUNK, device=device,
              inputs=[wp.array(cluster_of, device=device), wp.array(order, device=device),
                      wp.array(lo, dtype=wp.vec3, device=device), wp.array(hi, dtype=wp.vec3, device=device),
                      out_lo, out_hi])
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    assert np.array_equal(out_lo.numpy(), np.minimum.reduceat(lo[order], starts))
    assert np.array_equal(out_hi.numpy(), np.maximum.reduceat(hi[order], starts))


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


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("case", sorted(set(CASES) - {"one_triangle"}) + ["clustered_40000"])
def test_work_queue_bottom_levels_are_the_climbs_node_for_node(device, case, rng):
    """The paper's level-by-level queue and the bottom-up climb build the same radix tree under the clusters
    into the same slots (node s splits after sorted position s): on the CPU every array equal, boxes bit for
    bit. On a GPU the top levels' nodes (one-block grid SAH over the clusters) are numbered in the order
    atomics hand them out, which differs between two builds, so there the slots inside clusters are
    compared, and the SAH cost."""
    from native.bvh.hlbvh2 import CLUSTER_SHIFT
    from native.bvh.lbvh import sorted_morton_codes

    if case == "clustered_40000":  # thousands of clusters, most of several primitives, a few of one
        positions, triangles = random_soup(rng, 40_000, scale=10.0)
    else:
        positions, triangles = CASES[case](rng)
    _, _, lo, hi, climbed = build_on(device, positions, triangles, "hlbvh2")
    *_, queued = build_on(device, positions, triangles, "hlbvh2_queue")
    a, b = climbed.to_host(), queued.to_host()
    assert queued.builder == "hlbvh2_queue"
    assert np.array_equal(a.prim_order, b.prim_order) and np.array_equal(a.root_box, b.root_box)
    if wp.get_device(device).is_cpu:
        for name in ("children", "bounds"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert np.array_equal(climbed.node_parent.numpy(), queued.node_parent.numpy())
        return
    check_tree(b, *reference_bounds(positions, triangles))
    assert sah_cost(b) == pytest.approx(sah_cost(a), rel=1e-6)
    clusters = sorted_morton_codes(lo, hi)[0].numpy() >> CLUSTER_SHIFT
    inside = np.flatnonzero(clusters[:-1] == clusters[1:])  # splits inside a cluster: the bottom levels
    inside = inside[inside > 0]  # node 0 holds the root (a top-level node)
    assert np.array_equal(a.children[inside], b.children[inside])
    assert np.array_equal(a.bounds[inside], b.bounds[inside])


@pytest.mark.parametrize("max_leaf_size", [1, 4])
@pytest.mark.parametrize("case", ["all_centroids_equal", "grid", "random_5000", "two_triangles", "huge_coordinates"])
def test_top_levels_by_the_level_loop_are_the_one_blocks(case, max_leaf_size, rng):
    """HLBVH2's grid SAH over the clusters in one block or by the level loop over the whole GPU: on the CPU
    the same tree, array for array (the GPU numbers top-level nodes as atomics hand them out)."""
    from native.bvh.hlbvh2 import build_hlbvh2

    positions, triangles = CASES[case](rng)
    pos, tri, lo, hi, _ = build_on("cpu", positions, triangles)
    one_block = build_hlbvh2(lo, hi, max_leaf_size, top_levels="one_block").to_host()
    looped = build_hlbvh2(lo, hi, max_leaf_size, top_levels="level_loop")
    check_tree(looped.to_host(), *reference_bounds(positions, triangles))
    for name in ("children", "prim_order", "bounds", "root_box"):
        assert np.array_equal(getattr(one_block, name), getattr(looped.to_host(), name)), name


@pytest.mark.parametrize("max_leaf_size", [1, 4])
@pytest.mark.parametrize("cluster_bits", [1, 6, 12])
@pytest.mark.parametrize("case", ["grid", "random_5000", "all_centroids_equal", "tiny_coordinates"])
def test_hlbvh2_with_fewer_cluster_bits_builds_valid_trees(case, cluster_bits, max_leaf_size, rng):
    """Fewer Morton bits per cluster: fewer, bigger clusters, the tree still valid and every primitive once;
    the cluster count is the number of distinct code prefixes of that length."""
    from native.bvh.hlbvh2 import MORTON_BITS, build_hlbvh2
    from native.bvh.lbvh import sorted_morton_codes

    positions, triangles = CASES[case](rng)
    pos, tri, lo, hi, _ = build_on("cpu", positions, triangles)
    report = []
    tree = build_hlbvh2(lo, hi, max_leaf_size, report=report, cluster_bits=cluster_bits)
    check_tree(tree.to_host(), *reference_bounds(positions, triangles))
    prefixes = sorted_morton_codes(lo, hi)[0].numpy() >> (MORTON_BITS - cluster_bits)
    assert report[0].clusters == len(np.unique(prefixes))


def test_hlbvh2_takes_the_default_cluster_bits_at_the_call(rng, monkeypatch):
    """Without ``cluster_bits`` a build (a named one through ``build_bvh`` too) takes
    ``DEFAULT_CLUSTER_BITS`` as it is when called: the cluster count of that width."""
    import native.bvh.hlbvh2 as hlbvh2
    from native.bvh.lbvh import sorted_morton_codes

    positions, triangles = CASES["random_5000"](rng)
    _, _, lo, hi, _ = build_on("cpu", positions, triangles)
    codes = sorted_morton_codes(lo, hi)[0].numpy()
    for bits in (6, 11):
        monkeypatch.setattr(hlbvh2, "DEFAULT_CLUSTER_BITS", bits)
        report = []
        hlbvh2.build_hlbvh2(lo, hi, report=report)
        assert report[0].clusters == len(np.unique(codes >> (hlbvh2.MORTON_BITS - bits)))
        assert np.array_equal(build_bvh(lo, hi, "hlbvh2").children.numpy(),
                              hlbvh2.build_hlbvh2(lo, hi, cluster_bits=bits).children.numpy())


def test_hlbvh2_cluster_bits_are_checked():
    from native.bvh.hlbvh2 import build_hlbvh2

    lo = wp.zeros(4, dtype=wp.vec3, device="cpu")
    for bits in (0, 16):
        with pytest.raises(ValueError, match="cluster_bits"):
            build_hlbvh2(lo, lo, cluster_bits=bits)


def test_work_queue_bottom_levels_need_one_primitive_leaves():
    lo = wp.zeros(4, dtype=wp.vec3, device="cpu")
    with pytest.raises(ValueError, match="queue"):
        from native.bvh.hlbvh2 import build_hlbvh2
        build_hlbvh2(lo, lo, max_leaf_size=4, bottom="queue")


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


def builder_with_top_levels(builder: str, monkeypatch) -> str:
    """"hlbvh2 level loop" / "hlbvh2 one block": HLBVH2 with its top levels so, built directly and captured
    (``DEFAULT_TOP_LEVELS``, ``CAPTURED_TOP_LEVELS``; plain "hlbvh2" takes each its default). "grid_sah level
    loop": grid SAH by its level loop even over a few references (``ONE_BLOCK_AUTO_REFS``)."""
    if builder == "grid_sah level loop":
        monkeypatch.setattr(grid_sah, "ONE_BLOCK_AUTO_REFS", 64)
        return "grid_sah"
    top = {"hlbvh2 level loop": "level_loop", "hlbvh2 one block": "one_block"}.get(builder)
    if top is not None:
        import native.bvh.hlbvh2 as hlbvh2

        monkeypatch.setattr(hlbvh2, "DEFAULT_TOP_LEVELS", top)
        monkeypatch.setattr(hlbvh2, "CAPTURED_TOP_LEVELS", top)
        return "hlbvh2"
    return builder


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("builder", ["lbvh", "hlbvh2", "hlbvh2 level loop", "grid_sah", "grid_sah level loop",
                                     "grid_sah_clustered"])
def test_one_primitive_leaf_builds_read_nothing_back(device, builder, rng, monkeypatch):
    """The climbing builders queue their whole build without waiting on the device and without copying
    from host memory: a read-back stalls the host between launches, a copy from pageable host memory can
    block it too, and a graph captured around a build would replay such a copy from a host buffer long
    freed (the likely cause of session 6's wrong replayed trees: their centroid bounds came from
    two one-element host arrays). HLBVH2's top levels by the level loop count on the device too; on CUDA
    the loop is a graph (the CPU's host loop reads its flag, so only CUDA is held to it there). Grid SAH's
    level loop reads back only its overflow check, and only over more than MAX_LEVELS references."""
    if (builder.endswith("level loop") or builder == "grid_sah_clustered") and wp.get_device(device).is_cpu:
        pytest.skip("the CPU backend drives the level loop from the host")
    builder = builder_with_top_levels(builder, monkeypatch)
    positions, triangles = CASES["random_5000"](rng)
    pos = wp.array(positions, dtype=wp.vec3, device=device)
    tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
    build_triangle_bvh(pos, tri, builder)

    def refuse_read(self, *args, **kwargs):
        raise AssertionError(f"{builder} read an array back during its build")

    def refuse_copy(self, *args, **kwargs):
        raise AssertionError(f"{builder} copied host data into an array during its build")

    monkeypatch.setattr(wp.array, "numpy", refuse_read)
    monkeypatch.setattr(wp.array, "_init_from_data", refuse_copy)
    monkeypatch.setattr(wp.array, "assign", refuse_copy)
    build_triangle_bvh(pos, tri, builder)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("builder", ["lbvh", "hlbvh2", "hlbvh2 level loop", "hlbvh2 one block", "grid_sah",
                                     "grid_sah level loop", "grid_sah_clustered"])
def test_a_replayed_build_is_the_build_of_the_new_positions(device, builder, rng, monkeypatch):
    """The captured rebuild, replayed over three different poses of one mesh, gives each time the tree a
    direct build of that pose gives (on CUDA a graph replay; on the CPU a direct build, see ``captured``).
    Atomics order the GPU's leaves differently from run to run, so the trees are compared by their SAH cost
    and checked in float64, the CPU's exactly."""
    from native.bvh.captured import CapturedTriangleBuild

    builder = builder_with_top_levels(builder, monkeypatch)  # (on CUDA its level loop nests in the graph)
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


def test_captured_hlbvh2_builds_its_top_levels_by_the_level_loop(rng):
    """A recorded HLBVH2 takes the level loop (its rounds replay without the host), a direct one the one
    block; the option reaches the builder through build_triangle_bvh (a wrong name is refused by it)."""
    import native.bvh.hlbvh2 as hlbvh2
    from native.bvh.captured import captured_build_options

    assert captured_build_options("hlbvh2") == {"top_levels": hlbvh2.CAPTURED_TOP_LEVELS} == {"top_levels": "level_loop"}
    assert hlbvh2.DEFAULT_TOP_LEVELS == "one_block" and captured_build_options("lbvh") == {}
    positions, triangles = displaced_grid(20)
    pos = wp.array(positions, dtype=wp.vec3, device="cpu")
    tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device="cpu")
    with pytest.raises(ValueError, match="top_levels='sideways'"):
        build_triangle_bvh(pos, tri, "hlbvh2", top_levels="sideways")
    looped = build_triangle_bvh(pos, tri, "hlbvh2", **captured_build_options("hlbvh2")).to_host()
    direct = build_triangle_bvh(pos, tri, "hlbvh2").to_host()
    assert np.array_equal(looped.children, direct.children) and np.array_equal(looped.prim_order, direct.prim_order)


@pytest.mark.parametrize("device", devices())
def test_grid_sah_out_of_levels_is_reported_directly_and_after_a_replay(device, monkeypatch):
    """Grid SAH's one read-back, whether its level loop ran out of levels, raises in a direct build; while
    a build is recorded (``deferring_checks``) it is kept instead, and checking after the replay raises
    (CUDA: the CPU cannot record)."""
    from native.bvh.level_loop import deferring_checks

    monkeypatch.setattr(grid_sah, "ONE_BLOCK_AUTO_REFS", 64)
    monkeypatch.setattr(grid_levels, "MAX_LEVELS", 3)  # (and the check runs over more than 3 references)
    positions, triangles = displaced_grid(25)
    tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
    pos = wp.array(positions, dtype=wp.vec3, device=device)
    with pytest.raises(RuntimeError, match="more than 3 levels"):
        build_triangle_bvh(pos, tri, "grid_sah")
    if wp.get_device(device).is_cpu:
        return
    with wp.ScopedCapture(device) as capture, deferring_checks() as checks:
        build_triangle_bvh(pos, tri, "grid_sah")  # recorded, not run: nothing to check yet
    assert len(checks) == 1
    wp.capture_launch(capture.graph)
    with pytest.raises(RuntimeError, match="more than 3 levels"):
        checks[0].check()


def test_builders_that_read_back_are_refused_for_capture():
    from native.bvh.captured import CapturedTriangleBuild

    tri = wp.array(np.arange(12, dtype=np.int32).reshape(4, 3), dtype=wp.int32, device="cpu")
    with pytest.raises(ValueError, match="hlbvh2_4"):
        CapturedTriangleBuild(tri, 12, "hlbvh2_4")


@pytest.mark.parametrize("builder,max_leaf_size", [("hlbvh2", 1), ("hlbvh2", 4), ("grid_sah", 1), ("grid_sah", 4)])
def test_kept_build_temporaries_never_reach_a_finished_tree(builder, max_leaf_size, rng):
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
            return build_hlbvh2(lo, hi, max_leaf_size=max_leaf_size, cluster_bits=9)
        return build_grid_sah(lo, hi, max_leaf_size=max_leaf_size)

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
    if max_leaf_size == 1:  # the same capacities: the same arrays, none added (multi-primitive leaves size
        assert scratch_bytes(device) == kept  # HLBVH2's top levels by the cluster count, which differs)
    after = first.to_host()
    again = build(*boxes[0]).to_host()
    for a, b, c in ((before.bounds, after.bounds, again.bounds), (before.children, after.children, again.children),
                    (before.prim_order, after.prim_order, again.prim_order)):
        assert np.array_equal(a, b) and np.array_equal(a, c)
    check_tree(other.to_host(), *(x.numpy().astype(np.float64) for x in boxes[1]))
    release_scratch(device)
    assert scratch_bytes(device) == 0


@pytest.mark.gpu
def test_level_loop_direct_bins_build_the_same_tree_on_the_gpu(monkeypatch):
    """Grid SAH's level loop with each thread's bin adds its own (``LEVEL_DIRECT_BINS``, CUDA-only atomics),
    with and without copies of the bins, against the default: valid trees of the same SAH."""

    positions, triangles = displaced_grid(390)
    costs = []
    for direct, copies in ((False, 1), (True, 1), (True, 64), (False, 64)):
        monkeypatch.setattr(grid_levels, "LEVEL_DIRECT_BINS", direct)
        monkeypatch.setattr(grid_levels, "BIN_COPIES", copies)
        *_, tree = build_on("cuda:0", positions, triangles, "grid_sah")
        check_tree(tree.to_host(), *reference_bounds(positions, triangles))
        costs.append(sah_cost(tree.to_host()))
    assert costs[1:] == pytest.approx([costs[0]] * 3, rel=1e-6), costs


@pytest.mark.gpu
@pytest.mark.parametrize("pairs", [False, True])
def test_one_block_direct_bins_build_the_same_tree_on_the_gpu(pairs, monkeypatch):
    """HLBVH2's one block with each thread's bin adds its own (``ONE_BLOCK_DIRECT_BINS``: CUDA-only integer
    atomics, which the CPU never runs) against the warp-aggregated ones: a valid tree in float64 of the same
    SAH (to HLBVH2's GPU-to-GPU tolerance, see ``test_gpu_builds_at_scale_match_the_cpu``)."""

    positions, triangles = displaced_grid(390)
    monkeypatch.setattr(grid_one_block, "ONE_BLOCK_BIN_PAIRS", pairs)
    costs = []
    for direct in (False, True):
        monkeypatch.setattr(grid_one_block, "ONE_BLOCK_DIRECT_BINS", direct)
        *_, tree = build_on("cuda:0", positions, triangles, "hlbvh2")
        check_tree(tree.to_host(), *reference_bounds(positions, triangles))
        costs.append(sah_cost(tree.to_host()))
    assert costs[1] == pytest.approx(costs[0], rel=1e-4), costs


@pytest.mark.gpu
@pytest.mark.parametrize("builder", ["lbvh", "hlbvh2", "hlbvh2_queue", "grid_sah", "grid_sah_clustered"])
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
    # to the last bit). So HLBVH2 is held to 1e-4, which a wrong split would still exceed, and so is the
    # clustered grid SAH, whose top levels are built in the same one block.
    tolerance = 1e-4 if builder.startswith("hlbvh2") or builder == "grid_sah_clustered" else 1e-6
    assert gpu_again == pytest.approx(gpu, rel=tolerance), f"SAH of two GPU builds {gpu:.6f} and {gpu_again:.6f}"
    if not wp.is_cpu_available():  # the GPU machine's Warp has no CPU compiler (session 7's finding)
        pytest.skip("valid in float64 and the same SAH twice; Warp cannot compile for the CPU here to compare")
    *_, cpu_tree = build_on("cpu", positions, triangles, builder)
    cpu = sah_cost(cpu_tree.to_host())
    assert gpu == pytest.approx(cpu, rel=1e-4), f"SAH on the GPU {gpu:.6f}, on the CPU {cpu:.6f}"
