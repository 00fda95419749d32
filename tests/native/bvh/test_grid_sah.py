"""Grid SAH quality against a full binned-SAH sweep, and triangle splitting under its budget."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from native.bvh import grid_levels, grid_node_steps, grid_one_block, grid_sah
from native.bvh import build_bvh, build_triangle_bvh, sah_cost, triangle_bounds
from native.bvh.grid_sah import build_grid_sah, grid_sah_hierarchy
from native.bvh.triangle_split import MAX_PIECES, PIECE_AREA_SCALE, split_pieces, split_references, split_triangles
from native.scene.procedural import displaced_grid, rotated_rooms, uv_sphere
from tests.conftest import devices

from .checks import check_tree
from .test_builders import CASES
from .sah_reference import binned_sah_reference_cost


def arrays(device, positions, triangles):
    return (wp.array(positions, dtype=wp.vec3, device=device),
            wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device))


def slanted_strips(n=400, seed=3, offset=0.0):
    """Long thin diagonal triangles: their boxes are mostly empty, what splitting is for. Far from the
    origin (``offset``), rounding errors of clipped corners are large in absolute terms."""
    rng = np.random.default_rng(seed)
    a = rng.random((n, 3)) + offset
    direction = rng.standard_normal((n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    b = a + direction * 0.8
    c = a + 0.01 * rng.standard_normal((n, 3))
    p = np.stack([a, b, c], 1).reshape(-1, 3).astype(np.float32)
    return p, np.arange(3 * n, dtype=np.uint32).reshape(n, 3)


def equivalence_scene(scene: str, clump_cells: int = 6, seed: int = 4):
    """Reference boxes (lo, hi on the CPU) of the scenes the same-tree tests build twice. "clumps": many
    references per grid cell and per bin (``clump_cells`` per axis), where equal-cost planes and empty bins
    between occupied ones are the rule."""
    rng = np.random.default_rng(seed)
    positions, triangles = {
        "grid": lambda: displaced_grid(30),
        "equal_centroids": lambda: (np.tile(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32), (300, 1)),
                                    np.arange(900, dtype=np.uint32).reshape(300, 3)),
        "far_away": lambda: slanted_strips(600, offset=1.0e6),
        "clumps": lambda: (np.repeat(np.floor(rng.random((1500, 3)) * clump_cells) / clump_cells, 3,
                                     axis=0).astype(np.float32)
                           + (0.01 * rng.random((4500, 3))).astype(np.float32),
                           np.arange(4500, dtype=np.uint32).reshape(1500, 3)),
    }[scene]()
    return triangle_bounds(*arrays("cpu", positions, triangles))


def cluster_like_weights(n: int, seed: int):
    """Per-reference SAH weights as HLBVH2's clusters carry them (1 to 49 primitives)."""
    return wp.array(np.random.default_rng(seed).integers(1, 50, n).astype(np.int32), device="cpu")


def assert_same_hierarchy(a, b) -> None:
    assert a.node_count == b.node_count
    for name in ("children", "prim_order", "node_parent"):
        assert np.array_equal(getattr(a, name).numpy(), getattr(b, name).numpy()), name


@pytest.mark.parametrize("device", devices())
def test_grid_sah_is_close_to_a_full_binned_sah_sweep(device):
    positions, triangles = displaced_grid(45)
    pos, tri = arrays(device, positions, triangles)
    lo, hi = triangle_bounds(pos, tri)
    ours = sah_cost(build_grid_sah(lo, hi).to_host())
    reference = binned_sah_reference_cost(lo.numpy().astype(np.float64), hi.numpy().astype(np.float64))
    lbvh = sah_cost(build_bvh(lo, hi, "lbvh").to_host())
    assert ours <= 1.05 * reference, (ours, reference, lbvh)
    assert ours < lbvh


def hierarchy_sah(h, lo, hi) -> float:
    """The SAH cost of a grid-SAH hierarchy with its boxes refit from the references'."""
    from native.bvh import Bvh2, refit_bottom_up

    tree = Bvh2(wp.empty((3 * h.node_count, 4), dtype=float, device="cpu"), h.children, h.prim_order, h.node_parent,
                wp.empty(2, dtype=wp.vec3, device="cpu"), "grid_sah", int(lo.shape[0]))
    refit_bottom_up(tree, lo, hi)
    check_tree(tree.to_host(), lo.numpy(), hi.numpy())
    return sah_cost(tree.to_host())


def hierarchy(lo, hi, weights, small_task_refs, one_block, count=None):
    """``grid_sah_hierarchy`` by the driver named: the one block, or the level loop (the one-block limit set
    to 0 references for the call)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(grid_sah, "ONE_BLOCK_REFS", grid_one_block.ONE_BLOCK_REFS if one_block else 0)
        return grid_sah_hierarchy(lo, hi, weights, count, small_task_refs)


@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("scene", ["grid", "equal_centroids", "far_away", "clumps"])
def test_one_thread_subtrees_split_as_the_levels_do(weighted, scene):
    """The small nodes' one-thread builder (its sweep over references sorted by bin, ``sweep_sorted_node``)
    against the level loop doing every level with bins (a hand-over of 1): the same plane every time (the
    highest of equal-cost ones; empty bins between occupied ones and equal centroids are the rule in these
    scenes), and on the CPU backend the levels' partition is stable too, so the same leaf order and the same
    SAH cost (nodes are numbered otherwise: the one-thread builder reserves its ids at once)."""
    lo, hi = equivalence_scene(scene)
    weights = cluster_like_weights(lo.shape[0], 2) if weighted else None
    levels = hierarchy(lo, hi, weights, 1, one_block=False)
    for k in (2, 4, grid_node_steps.SMALL_TASK_REFS):
        tree = hierarchy(lo, hi, weights, k, one_block=False)
        assert np.array_equal(tree.prim_order.numpy(), levels.prim_order.numpy())
        assert hierarchy_sah(tree, lo, hi) == pytest.approx(hierarchy_sah(levels, lo, hi), rel=1e-6)


@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("scene", ["grid", "equal_centroids", "clumps"])
@pytest.mark.parametrize("missing", [0, 37, "all but one", "all but two"])
def test_level_loop_with_a_device_count_builds_the_one_blocks_tree(weighted, scene, missing):
    """A reference count on the device (HLBVH2's clusters) for the level loop as for the one block: over the
    first ``count`` of the arrays' references, the same tree node for node, nothing read back. The slots
    beyond the count hold NaN boxes, which neither build may read; one reference builds nothing (every node
    slot unsplit), as the one block leaves it."""
    lo, hi = equivalence_scene(scene)
    n = lo.shape[0]
    count = {"all but one": 1, "all but two": 2}[missing] if isinstance(missing, str) else n - missing
    lo_np, hi_np = lo.numpy(), hi.numpy()
    lo_np[count:] = np.nan
    hi_np[count:] = np.nan
    lo, hi = wp.array(lo_np, dtype=wp.vec3, device="cpu"), wp.array(hi_np, dtype=wp.vec3, device="cpu")
    weights = cluster_like_weights(n, 2) if weighted else None
    on_device = wp.array([count], dtype=int, device="cpu")
    one_block = hierarchy(lo, hi, weights, 8, one_block=True, count=on_device)
    looped = hierarchy(lo, hi, weights, 8, one_block=False, count=on_device)
    assert looped.node_count == one_block.node_count == n - 1
    for name in ("children", "node_parent"):
        assert np.array_equal(getattr(looped, name).numpy(), getattr(one_block, name).numpy()), name
    assert np.array_equal(looped.prim_order.numpy()[:count], one_block.prim_order.numpy()[:count])
    if count < 2:
        assert (looped.children.numpy() == -1).all() and looped.prim_order.numpy()[0] == 0


def test_small_node_hand_over_is_checked():
    lo = wp.array(np.random.default_rng(0).random((100, 3)).astype(np.float32), dtype=wp.vec3, device="cpu")
    with pytest.raises(ValueError, match="small_task_refs"):
        grid_sah_hierarchy(lo, lo, small_task_refs=grid_node_steps.SMALL_TASK_REFS + 1)


@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("small_task_refs", [8, 4, 1])
@pytest.mark.parametrize("scene", ["grid", "equal_centroids", "far_away"])
def test_one_block_build_is_the_level_loop_in_one_launch(weighted, small_task_refs, scene):
    """On the CPU backend both run their threads in the same order: the one-block build (every level behind
    barriers in one launch, two references binned a thread at a time) must give the level loop's tree
    exactly, node for node (an odd count leaves a pair half empty)."""
    lo, hi = equivalence_scene(scene)
    weights = cluster_like_weights(lo.shape[0], 2) if weighted else None
    for end in (lo.shape[0], lo.shape[0] - 1):
        w = None if weights is None else weights[:end]
        loop, block = (hierarchy(lo[:end], hi[:end], w, small_task_refs, one_block=b) for b in (False, True))
        assert_same_hierarchy(block, loop)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("budget,offset", [(1.0, 0.0), (1.2, 0.0), (1.5, 0.0), (1.5, 1000.0)])
def test_split_references_respect_the_budget_and_cover_their_triangles(device, budget, offset):
    positions, triangles = slanted_strips(offset=offset)
    pos, tri = arrays(device, positions, triangles)
    ref_lo, ref_hi, ref_triangle = split_triangles(pos, tri, budget)
    lo, hi, owner = ref_lo.numpy().astype(np.float64), ref_hi.numpy().astype(np.float64), ref_triangle.numpy()
    assert len(owner) <= int(np.floor(budget * len(triangles)))
    assert np.array_equal(np.unique(owner), np.arange(len(triangles)))
    if budget > 1.0:
        assert len(owner) > len(triangles), "slanted strips must get split"
    corners = positions.astype(np.float64)[triangles]
    tri_lo, tri_hi = corners.min(1), corners.max(1)
    assert (lo >= tri_lo[owner]).all() and (hi <= tri_hi[owner]).all()
    rng = np.random.default_rng(0)
    edge = np.linspace(0.0, 1.0, 257)[:, None]
    for t in range(0, len(triangles), 7):  # points on the triangle lie in one of its references, exactly
        u, v = rng.random(64), rng.random(64)
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        a, b, c = corners[t]
        pts = a + u[:, None] * (b - a) + v[:, None] * (c - a)
        # the edges too, densely: where they cross the slab planes, the clipped corners were rounded
        pts = np.concatenate([pts, a + edge * (b - a), b + edge * (c - b), c + edge * (a - c)])
        mine = owner == t
        inside = ((pts[:, None] >= lo[mine]) & (pts[:, None] <= hi[mine])).all(-1).any(1)
        assert inside.all(), f"triangle {t} is not covered by its references: {pts[~inside][:3]}"
    check_tree(build_grid_sah(ref_lo, ref_hi).to_host(), lo, hi)


@pytest.mark.parametrize("device", devices())
def test_split_pieces_keep_the_corners_on_the_outer_planes(device):
    """A dragon triangle whose box top, lo + (hi - lo) in float32, rounds below its two corners on it: its
    last piece once lost one of them (a 3e-4 hole that rays went through)."""
    corners = np.array([[-0.036573, 0.17929099, -0.000287496], [-0.0363799, 0.179425, -0.000987496],
                        [-0.0360573, 0.179775, -0.000287496]], np.float32)
    triangles = np.array([[0, 1, 2], [1, 2, 0], [2, 0, 1]], np.uint32)  # every corner in every role
    pos, tri = arrays(device, corners, triangles)
    pieces = wp.array([2, 2, 2], dtype=int, device=device)
    ref_lo, ref_hi, owner = (x.numpy() for x in split_references(pos, tri, pieces)[:3])
    assert np.bincount(owner).tolist() == [2, 2, 2]
    edge = np.linspace(0.0, 1.0, 1025)[:, None]
    c = corners.astype(np.float64)
    points = np.concatenate([c, c[0] + edge * (c[1] - c[0]), c[1] + edge * (c[2] - c[1]), c[2] + edge * (c[0] - c[2])])
    for t in range(3):
        mine = owner == t
        inside = ((points[:, None] >= ref_lo[mine]) & (points[:, None] <= ref_hi[mine])).all(-1).any(1)
        assert inside.all(), (t, points[~inside][:3])


@pytest.mark.parametrize("device", devices())
def test_splitting_lowers_the_sah_cost_of_slanted_triangles(device):
    positions, triangles = slanted_strips(2000)
    pos, tri = arrays(device, positions, triangles)
    plain = sah_cost(build_triangle_bvh(pos, tri, "grid_sah", split_budget=1.0).to_host())
    ref_lo, ref_hi, _ = split_triangles(pos, tri, 1.5)
    split = sah_cost(build_grid_sah(ref_lo, ref_hi).to_host())
    assert split < plain


@pytest.mark.parametrize("device", devices())
def test_splitting_lowers_the_sah_cost_of_rotated_rooms(device):
    """Big slanted walls among small boxes: the splits go to the walls (the CPU measured -6.1% SAH)."""
    positions, triangles = rotated_rooms()
    pos, tri = arrays(device, positions, triangles)
    plain = sah_cost(build_triangle_bvh(pos, tri, "grid_sah", split_budget=1.0).to_host())
    pieces = split_pieces(pos, tri, 1.3).numpy()
    split = sah_cost(build_triangle_bvh(pos, tri, "grid_sah", split_budget=1.3).to_host())
    walls = 6 * 6 * 12  # the rooms' triangles come first
    assert pieces[:walls].sum() - walls > 0.9 * (pieces.sum() - len(pieces)) > 0
    assert split < 0.97 * plain, (split, plain)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("mesh", ["sphere", "height_field"])
def test_well_shaped_small_triangles_are_not_split(device, mesh):
    """A budget is a cap: where no triangle's box is much emptier than a cell of the scene, no reference
    is added (forced splits cost scanned meshes 4-6% SAH), and the tree is grid SAH's own."""
    positions, triangles = uv_sphere(40, 80) if mesh == "sphere" else displaced_grid(60)
    pos, tri = arrays(device, positions, triangles)
    ref_lo, _, owner = split_triangles(pos, tri, 1.5)
    assert np.array_equal(owner.numpy(), np.arange(len(triangles)))
    plain = sah_cost(build_triangle_bvh(pos, tri, "grid_sah", split_budget=1.0).to_host())
    split = sah_cost(build_triangle_bvh(pos, tri, "grid_sah", split_budget=1.5).to_host())
    # The same build twice: identical on the CPU; on a GPU atomics order equal-cost partitions differently.
    assert split == plain if device == "cpu" else split == pytest.approx(plain, rel=1e-3)


@pytest.mark.parametrize("device", devices())
def test_every_wanted_piece_is_given_while_the_budget_holds_them(device):
    """Slanted strips at a budget above their wants get exactly the pieces the float64 formula of the
    module's docstring asks for (but at a few triangles whose empty area lies on a cell boundary), and at a
    budget below them exactly the budget's references."""
    positions, triangles = slanted_strips(500)
    pos, tri = arrays(device, positions, triangles)
    corners = positions.astype(np.float64)[triangles]
    d = corners.max(1) - corners.min(1)
    box_area = 2.0 * (d[:, 0] * d[:, 1] + d[:, 1] * d[:, 2] + d[:, 2] * d[:, 0])
    empty = box_area - np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    s = corners.reshape(-1, 3).max(0) - corners.reshape(-1, 3).min(0)
    cell = PIECE_AREA_SCALE * 2.0 * (s[0] * s[1] + s[1] * s[2] + s[2] * s[0]) / len(triangles) ** (2.0 / 3.0)
    wanted = np.clip(np.ceil(np.sqrt(empty / cell)), 1, MAX_PIECES)
    pieces = split_pieces(pos, tri, 16.0).numpy()
    assert np.mean(pieces == wanted) > 0.99 and np.abs(pieces - wanted).max() <= 1
    assert wanted.sum() > 1.3 * len(triangles)  # strips want many pieces: the lower budget binds
    assert split_pieces(pos, tri, 1.2).numpy().sum() == int(np.floor(1.2 * len(triangles)))


@pytest.mark.parametrize("device", devices())
def test_split_trees_refit_with_their_pieces_boxes(device):
    """A refit of a split tree cuts the moved triangles into the build's pieces again: every leaf slot's box
    holds its reference's piece (checked in float64, each piece once), the pieces still cover their
    triangles, and the tree keeps the split build's quality where whole-triangle boxes would lose it."""
    from native.bvh import refit_bottom_up
    from native.bvh.triangle_split import reference_boxes

    positions, triangles = rotated_rooms(4, 60)
    pos, tri = arrays(device, positions, triangles)
    tree = build_triangle_bvh(pos, tri, "grid_sah", split_budget=1.3)
    split = tree.split_references
    assert split is not None and split.count > 1.2 * len(triangles)
    rng = np.random.default_rng(2)
    moved = (positions * 1.05 + 0.003 * rng.standard_normal(positions.shape)).astype(np.float32)
    pos.assign(moved)
    costs = {}
    for boxes in ("whole triangles", "pieces", "rebuilt"):
        if boxes == "rebuilt":
            costs[boxes] = sah_cost(build_triangle_bvh(pos, tri, "grid_sah", split_budget=1.3).to_host())
            continue
        if boxes == "pieces":
            lo, hi = reference_boxes(pos, tri, split)
            refit_bottom_up(tree, lo, hi, leaf_order=split.leaf_references)
            host = tree.to_host()
            host.prim_order = split.leaf_references.numpy()
            check_tree(host, lo.numpy().astype(np.float64), hi.numpy().astype(np.float64))
        else:
            lo, hi = triangle_bounds(pos, tri)
            refit_bottom_up(tree, lo, hi)
        costs[boxes] = sah_cost(tree.to_host())
    assert costs["pieces"] < 0.7 * costs["whole triangles"], costs  # (CPU: 23.6 against 55.9)
    assert costs["pieces"] < 1.03 * costs["rebuilt"], costs


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("case", sorted(CASES) + ["slanted_strips"])
def test_split_builds_of_degenerate_inputs_are_valid(device, case, rng):
    """The builders' degenerate inputs (one triangle, all centroids equal, zero area, huge and tiny
    coordinates...) through the split builder: a valid tree over its references (each once, float64
    boxes), every triangle behind at least one of them, within the budget."""
    from native.bvh.triangle_split import reference_boxes

    positions, triangles = slanted_strips(300) if case == "slanted_strips" else CASES[case](rng)
    pos, tri = arrays(device, positions, triangles)
    tree = build_triangle_bvh(pos, tri, "grid_sah", split_budget=1.5)
    host = tree.to_host()
    split = tree.split_references
    owner = host.prim_order.copy()
    if split is None:
        corners = positions.astype(np.float64)[triangles]
        lo, hi = corners.min(1), corners.max(1)
    else:
        lo, hi = (b.numpy().astype(np.float64) for b in reference_boxes(pos, tri, split))
        host.prim_order = split.leaf_references.numpy()
        assert split.count <= int(np.floor(1.5 * len(triangles)))
    check_tree(host, lo, hi)
    assert np.array_equal(np.unique(owner), np.arange(len(triangles)))
    if case == "slanted_strips":
        assert split is not None


def test_meshes_beyond_the_splitting_limit_build_without_splits(monkeypatch):
    """More triangles than the wanted pieces' int32 prefix sum holds: the split builder builds grid SAH's
    tree rather than refuse the mesh (``split_pieces`` itself refuses it, by name)."""
    import native.bvh.builders as builders
    import native.bvh.triangle_split as triangle_split

    positions, triangles = slanted_strips(200)
    pos, tri = arrays("cpu", positions, triangles)
    monkeypatch.setattr(builders, "MAX_TRIANGLES", 100)
    monkeypatch.setattr(triangle_split, "MAX_TRIANGLES", 100)
    tree = build_triangle_bvh(pos, tri, "grid_sah")
    assert tree.split_references is None
    assert np.array_equal(tree.children.numpy(), build_triangle_bvh(pos, tri, "grid_sah", split_budget=1.0).children.numpy())
    with pytest.raises(ValueError, match="200 triangles, at most 100"):
        split_pieces(pos, tri, 1.3)


@pytest.mark.parametrize("device", devices())
def test_meshes_with_nothing_to_split_get_grid_sahs_own_tree(device):
    """No references to keep and no leaf order of references: the split builder hands back grid SAH's tree."""
    positions, triangles = uv_sphere(30, 60)
    pos, tri = arrays(device, positions, triangles)
    split = build_triangle_bvh(pos, tri, "grid_sah", split_budget=1.5)
    plain = build_triangle_bvh(pos, tri, "grid_sah", split_budget=1.0)
    assert split.split_references is None
    if device == "cpu":  # deterministic there; a GPU's atomics order equal-cost partitions differently
        assert np.array_equal(split.prim_order.numpy(), plain.prim_order.numpy())
        assert np.array_equal(split.children.numpy(), plain.children.numpy())
    else:
        assert sah_cost(split.to_host()) == pytest.approx(sah_cost(plain.to_host()), rel=1e-3)


@pytest.mark.parametrize("device", devices())
def test_split_tree_refits_conservatively(device):
    positions, triangles = uv_sphere(12, 24)
    pos, tri = arrays(device, positions, triangles)
    tree = build_triangle_bvh(pos, tri, "grid_sah", split_budget=1.5)
    lo, hi = triangle_bounds(pos, tri)
    from native.bvh import refit_bottom_up

    refit_bottom_up(tree, lo, hi)
    host = tree.to_host()
    seen = np.zeros(len(triangles), int)
    for *_, first, count in host.leaves():
        seen[host.prim_order[first:first + count]] += 1
    assert (seen >= 1).all()


@pytest.mark.parametrize("device", devices())
def test_a_build_deeper_than_its_level_budget_raises(device, monkeypatch):
    """The device-driven level loop stops at its level budget and says so (no silently partial tree)."""

    lo = wp.array(np.arange(300, dtype=np.float32).repeat(3).reshape(-1, 3), dtype=wp.vec3, device=device)
    monkeypatch.setattr(grid_levels, "MAX_LEVELS", 3)  # and 300 references: checked
    monkeypatch.setattr(grid_sah, "ONE_BLOCK_REFS", 0)  # the level loop, not the one-block build
    with pytest.raises(RuntimeError, match="more than 3 levels"):
        build_grid_sah(lo, lo)
    monkeypatch.undo()
    check_tree(build_grid_sah(lo, lo).to_host(), lo.numpy(), lo.numpy())


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("extra", [0, 1])
def test_builds_at_the_one_block_limit_are_valid(device, extra, rng):
    """The largest one-block build (ONE_BLOCK_REFS references: every thread of the block walks many) and the
    smallest level-loop build beyond it both give valid trees, better by the SAH than LBVH's."""
    from native.bvh.grid_one_block import ONE_BLOCK_REFS

    n = ONE_BLOCK_REFS + extra
    centers = rng.random((n, 3)).astype(np.float32)
    lo = centers - 0.002 * rng.random((n, 3)).astype(np.float32)
    hi = centers + 0.002 * rng.random((n, 3)).astype(np.float32)
    tree = build_grid_sah(wp.array(lo, dtype=wp.vec3, device=device), wp.array(hi, dtype=wp.vec3, device=device))
    host = tree.to_host()
    check_tree(host, lo.astype(np.float64), hi.astype(np.float64))
    lbvh = build_bvh(wp.array(lo, dtype=wp.vec3, device=device), wp.array(hi, dtype=wp.vec3, device=device))
    assert sah_cost(host) < sah_cost(lbvh.to_host())


@wp.kernel
def _sweep_both_ways(bins: wp.array(dtype=int), totals: wp.array(dtype=int), count: wp.array(dtype=int),
                     weight: wp.array(dtype=int), lo: wp.array(dtype=wp.vec3), hi: wp.array(dtype=wp.vec3),
                     rolled: wp.array(dtype=wp.vec4), unrolled: wp.array(dtype=wp.vec4)):
    t = wp.tid()
    base = t * grid_node_steps.MAX_BINS
    c, a, b, left = grid_node_steps.sweep_axis(base, bins[t], totals[t], count, weight, lo, hi, 1, float(1.0e30),
                                               int(-1), int(0), int(-7))
    rolled[t] = wp.vec4(c, float(a), float(b), float(left))
    c, a, b, left = grid_node_steps.sweep_axis_unrolled(base, bins[t], totals[t], count, weight, lo, hi, 1,
                                                        float(1.0e30), int(-1), int(0), int(-7))
    unrolled[t] = wp.vec4(c, float(a), float(b), float(left))


def test_unrolled_axis_sweep_is_the_rolled_one_bit_for_bit():
    """The level loop's unrolled sweep reads every bin slot of the axis: it must pick what the rolled sweep over
    ``bins`` picks (ties to the highest plane, empty bins, a single bin, one occupied bin) whatever the slots
    past ``bins`` hold (here NaN boxes and huge counts, as the small builder's uncleared local bins may)."""
    rng = np.random.default_rng(11)
    m = grid_node_steps.MAX_BINS
    tasks = 600
    bins = rng.integers(1, m + 1, tasks)
    count = rng.integers(0, 4, (tasks, m)) * (rng.random((tasks, m)) < 0.7)
    count[::7] = 0
    count[::7, rng.integers(0, m)] = 3  # one occupied bin: no plane separates
    weight = count * rng.integers(1, 3, (tasks, m))
    centre = rng.random((tasks, m, 3)).astype(np.float32)
    half = (rng.random((tasks, m, 3)) * 0.3).astype(np.float32)
    half[::5] = 0.25  # equal boxes everywhere: equal costs, ties between planes
    centre[::5] = 0.5
    lo, hi = centre - half, centre + half
    empty = count == 0
    lo[empty], hi[empty] = 1.0e30, -1.0e30
    beyond = np.arange(m)[None, :] >= bins[:, None]
    count[beyond], weight[beyond] = 1 << 20, 1 << 20
    lo[beyond], hi[beyond] = np.nan, np.nan
    totals = np.where(beyond, 0, count).sum(1)
    d = wp.get_device("cpu")
    rolled = wp.zeros(tasks, dtype=wp.vec4, device=d)
    unrolled = wp.zeros(tasks, dtype=wp.vec4, device=d)
    wp.launch(_sweep_both_ways, dim=tasks, device=d,
              inputs=[wp.array(bins.astype(np.int32), dtype=int, device=d),
                      wp.array(totals.astype(np.int32), dtype=int, device=d),
                      wp.array(count.reshape(-1).astype(np.int32), dtype=int, device=d),
                      wp.array(weight.reshape(-1).astype(np.int32), dtype=int, device=d),
                      wp.array(lo.reshape(-1, 3), dtype=wp.vec3, device=d),
                      wp.array(hi.reshape(-1, 3), dtype=wp.vec3, device=d), rolled, unrolled])
    r, u = rolled.numpy(), unrolled.numpy()
    assert (r[:, 1] == 1).sum() > tasks // 2 and (r[:, 1] == -1).sum() > 10  # splits found, and none
    np.testing.assert_array_equal(u, r)
