"""Grid SAH with its top levels over coarse grid cells (bvh/grid_clusters.py): the coarse cells' shape, the
trees' validity and quality against the plain grid SAH and a full binned-SAH sweep, degenerate inputs."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from native.bvh import build_bvh, sah_cost, triangle_bounds
from native.bvh.grid_clusters import build_clustered_grid_sah, cluster_bits_for, coarse_cell_bits
import native.bvh.grid_sah as grid_sah
from native.bvh.grid_sah import build_grid_sah
from native.scene.procedural import displaced_grid
from tests.conftest import devices

from .checks import check_tree
from .sah_reference import binned_sah_reference_cost
from .test_builders import CASES, reference_bounds
from .test_grid_sah import arrays, equivalence_scene


def bits_for(extent, cluster_bits):
    lo = wp.array([wp.vec3(0.0, 0.0, 0.0)], dtype=wp.vec3, device="cpu")
    hi = wp.array([wp.vec3(*extent)], dtype=wp.vec3, device="cpu")
    bits = wp.empty(3, dtype=int, device="cpu")
    wp.launch(coarse_cell_bits, dim=1, inputs=[lo, hi, cluster_bits, bits], device="cpu")
    return tuple(int(b) for b in bits.numpy())


def test_coarse_cells_are_near_cubes_in_space():
    """Bits go to the axis whose coarse cells are longest: a cube splits evenly, a displaced plane (14
    times flatter than wide) mostly across, a flat one never through its thickness, and no axis takes more
    than the fine grid's 10 bits."""
    assert bits_for((1.0, 1.0, 1.0), 15) == (5, 5, 5)
    assert bits_for((2.0, 2.0, 0.14), 15) == (6, 6, 3)
    assert bits_for((2.0, 2.0, 0.0), 15) == (8, 7, 0)
    assert bits_for((1.0, 0.0, 0.0), 15) == (10, 0, 0)
    assert bits_for((3.0, 1.0, 1.0), 1) == (1, 0, 0)


def test_coarse_bits_grow_with_the_reference_count():
    """ceil(log2 R) - 3 within [15, 21]: the paper's 15 up to 2^18 references, 21 from 2^23 on (12.7M)."""
    assert [cluster_bits_for(n) for n in (2, 7_200, 202_520, 1 << 18, (1 << 18) + 1, 871_414, 999_698)] == \
        [15, 15, 15, 15, 16, 17, 17]
    assert [cluster_bits_for(n) for n in (1 << 23, 12_690_722, 1 << 30)] == [20, 21, 21]


def built(device, positions, triangles, **options):
    pos, tri = arrays(device, positions, triangles)
    lo, hi = triangle_bounds(pos, tri)
    return lo, hi, build_clustered_grid_sah(lo, hi, **options)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("cluster_bits, top_leaf_clusters", [(15, 16), (9, 4), (6, 1), (1, 16), (12, 2)])
def test_clustered_trees_are_valid_and_as_good_as_the_plain_grid_sah(device, cluster_bits, top_leaf_clusters):
    """Valid in float64 at every cluster width and top-leaf size (one cluster a top leaf included: each
    cluster then a subtree of its own), and within 3% of the plain build by the SAH (the CPU measured
    +0.3% on a 179K-triangle displaced plane, -0.9% on the 871K dragon at the defaults)."""
    positions, triangles = displaced_grid(60)
    lo, hi, tree = built(device, positions, triangles, cluster_bits=cluster_bits,
                         top_leaf_clusters=top_leaf_clusters)
    host = tree.to_host()
    check_tree(host, *reference_bounds(positions, triangles))
    plain = sah_cost(build_grid_sah(lo, hi).to_host())
    limit = 1.03 if top_leaf_clusters > 1 else 1.12  # one-cluster top leaves force every coarse boundary
    assert sah_cost(host) <= limit * plain, (sah_cost(host), plain)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("cluster_bits, top_leaf_clusters", [(18, 16), (27, 4), (16, 1)])
def test_top_trees_over_more_clusters_than_one_block_takes(device, cluster_bits, top_leaf_clusters, monkeypatch):
    """Past 15 bits the top tree is built by its own level loop over a cluster count only the device knows
    (no read-back); with the one block's threshold lowered, 7,200 triangles in up to 2^27 coarse cells take
    that path here: valid in float64, within 3% of the plain build (12% with one-cluster top leaves)."""
    monkeypatch.setattr(grid_sah, "ONE_BLOCK_AUTO_REFS", 64)
    positions, triangles = displaced_grid(60)
    lo, hi, tree = built(device, positions, triangles, cluster_bits=cluster_bits,
                         top_leaf_clusters=top_leaf_clusters)
    host = tree.to_host()
    check_tree(host, *reference_bounds(positions, triangles))
    limit = 1.03 if top_leaf_clusters > 1 else 1.12
    assert sah_cost(host) <= limit * sah_cost(build_grid_sah(lo, hi).to_host())


@pytest.mark.parametrize("device", devices())
def test_clustered_grid_sah_is_close_to_a_full_binned_sah_sweep(device):
    positions, triangles = displaced_grid(45)
    lo, hi, tree = built(device, positions, triangles, cluster_bits=9)
    ours = sah_cost(tree.to_host())
    reference = binned_sah_reference_cost(lo.numpy().astype(np.float64), hi.numpy().astype(np.float64))
    assert ours <= 1.05 * reference, (ours, reference)
    assert ours < sah_cost(build_bvh(lo, hi, "lbvh").to_host())


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("case", ["all_centroids_equal", "two_triangles", "zero_area", "huge_coordinates"])
@pytest.mark.parametrize("max_leaf_size", [1, 4])
@pytest.mark.parametrize("top_tree", ["one_block", "level_loop"])
def test_degenerate_inputs_build_valid_clustered_trees(device, case, max_leaf_size, top_tree, rng, monkeypatch):
    """One cluster (every centroid equal: no top tree, the root over everything), two references, zero-area
    triangles, coordinates near 1e6; leaves of up to four (the node count read back then); the top tree in
    one block (9 bits) or by the level loop (21 bits, the one block's threshold lowered below any count)."""
    if top_tree == "level_loop":
        monkeypatch.setattr(grid_sah, "ONE_BLOCK_AUTO_REFS", 1)
    positions, triangles = CASES[case](rng)
    pos, tri = arrays(device, positions, triangles)
    lo, hi = triangle_bounds(pos, tri)
    tree = build_clustered_grid_sah(lo, hi, max_leaf_size=max_leaf_size,
                                    cluster_bits=9 if top_tree == "one_block" else 21, top_leaf_clusters=4)
    check_tree(tree.to_host(), *reference_bounds(positions, triangles))


@pytest.mark.parametrize("scene", ["clumps", "far_away"])
def test_many_references_a_cell_and_far_from_the_origin(scene):
    """Coarse cells full of references of equal centroids (clumps) and boxes near 1e6: valid, and no worse
    than 3% over the plain build."""
    lo, hi = equivalence_scene(scene)
    tree = build_clustered_grid_sah(lo, hi, cluster_bits=6, top_leaf_clusters=4).to_host()
    check_tree(tree, lo.numpy().astype(np.float64), hi.numpy().astype(np.float64))
    assert sah_cost(tree) <= 1.03 * sah_cost(build_grid_sah(lo, hi).to_host())


def test_bad_options_are_refused():
    positions, triangles = displaced_grid(5)
    pos, tri = arrays("cpu", positions, triangles)
    lo, hi = triangle_bounds(pos, tri)
    with pytest.raises(ValueError, match="cluster_bits=28"):
        build_clustered_grid_sah(lo, hi, cluster_bits=28)
    with pytest.raises(ValueError, match="cluster_bits=0"):
        build_clustered_grid_sah(lo, hi, cluster_bits=0)
    with pytest.raises(ValueError, match="top_leaf_clusters=17"):
        build_clustered_grid_sah(lo, hi, top_leaf_clusters=17)
