"""Triangle clusters, computed once per topology, and the per-frame tree over them (after Garanzha, "Fast
Ray Tracing of Animated Scenes via Clustering", Computer Graphics Forum 2009).

Why: a deforming mesh keeps its connectivity, and triangles that share edges move together. Grouping them
once into small compact clusters lets every frame build its tree over a few thousand cluster boxes instead
of a million triangle boxes, while each cluster's own small tree is kept from frame to frame (only its boxes
move). The clusters are chosen on the host once, when the topology signature changes:

1. Sort the triangles by the Morton code of their rest-pose centroids and cut that order into runs of
   ``TARGET_TRIANGLES``: spatially compact candidates.
2. Split each run into its edge-connected parts (label propagation over the edges the run's triangles share,
   shared edges found by welded vertex position, so a glTF mesh with split vertices still connects).
3. Merge parts smaller than ``MERGE_BELOW`` into their largest edge-adjacent part.
Every cluster is therefore edge-connected (a test checks it), and the clusters partition the mesh.

The cost clusters are judged by (``hit_probability``): for a ray that hits a cluster's box, the geometric
probability that it hits the cluster's triangles, min(1, sum of 2 x triangle area / box surface area) (the
Cauchy-Crofton ratio of a convex body, counting each triangle from both sides). High is good: boxes tight
around their surface. Reported per mesh in BENCHMARKS.md beside the plain Morton runs of step 1.

Per frame (``build_cluster_bvh``): triangle boxes → one climb of the radix trees inside the clusters, which
refits the per-cluster trees and yields every cluster's box in the same pass (``climb.climb_radix_tree``,
with the cluster order and keys kept from the topology) → grid SAH over the cluster boxes, each weighted by
its triangle count → the top tree grafted into the splits between clusters (HLBVH2's graft, ``hlbvh2``).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import warp as wp

from .layout import LEAF_COUNT_BITS, LEAF_COUNT_MASK, Bvh2, HostBvh2

TARGET_TRIANGLES = 16  # a sweep of 8-64 on the horse and samba (BENCHMARKS.md): 16 trades SAH against build time
MERGE_BELOW = TARGET_TRIANGLES // 4
MORTON_BITS_PER_AXIS = 10


def topology_signature(triangles: np.ndarray) -> bytes:
    """What the clusters depend on: the triangle indices (positions may move freely)."""
    return hashlib.blake2b(np.ascontiguousarray(triangles, dtype=np.int64).tobytes(), digest_size=16).digest()


def morton_codes(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """30-bit Morton codes (int64) of ``points`` inside the boxes ``lo``..``hi`` (broadcast per point)."""
    extent = np.where(hi - lo > 0, hi - lo, 1.0)
    grid = np.clip(((points - lo) / extent * (1 << MORTON_BITS_PER_AXIS)).astype(np.int64), 0,
                   (1 << MORTON_BITS_PER_AXIS) - 1)
    code = np.zeros(len(points), np.int64)
    for bit in range(MORTON_BITS_PER_AXIS):
        for axis in range(3):
            code |= ((grid[:, axis] >> bit) & 1) << (3 * bit + 2 - axis)
    return code


def shared_edges(positions: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (a, b) of triangles that share an edge, vertices welded by exact position. An edge with k > 2
    triangles (non-manifold) links them in a chain, which keeps them connected."""
    _, welded = np.unique(positions.astype(np.float64), axis=0, return_inverse=True)
    corners = welded.reshape(-1)[triangles]
    v0 = corners[:, [0, 1, 2]].reshape(-1)
    v1 = corners[:, [1, 2, 0]].reshape(-1)
    owner = np.repeat(np.arange(len(triangles)), 3)
    key = np.minimum(v0, v1) * (int(welded.max()) + 1) + np.maximum(v0, v1)
    degenerate = v0 == v1
    key, owner = key[~degenerate], owner[~degenerate]
    order = np.argsort(key, kind="stable")
    key, owner = key[order], owner[order]
    same = key[1:] == key[:-1]
    a, b = owner[:-1][same], owner[1:][same]
    keep = a != b
    return a[keep], b[keep]


def connected_labels(count: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Each element's component, as the smallest index in it, over the undirected edges (a, b): label
    propagation with pointer jumping, a few dozen vectorised passes at most."""
    label = np.arange(count)
    while True:
        low = np.minimum(label[a], label[b])
        before = label.copy()
        np.minimum.at(label, a, low)
        np.minimum.at(label, b, low)
        while True:  # pointer jumping: every element straight to its label's label
            jumped = label[label]
            if np.array_equal(jumped, label):
                break
            label = jumped
        if np.array_equal(label, before):
            return label


@dataclass
class TriangleClusters:
    """One topology's clusters, in the order the per-frame build reads them (host arrays)."""

    signature: bytes
    order: np.ndarray  # int32 [T]: triangle ids, cluster by cluster, by rest-pose Morton code inside each
    keys: np.ndarray  # int32 [T]: the Morton code (inside its cluster's box) of each triangle in ``order``
    cluster_of: np.ndarray  # int32 [T]: 1-based cluster of each position in ``order`` (HLBVH2's convention)
    first: np.ndarray  # int32 [C]: each cluster's first position in ``order``
    last: np.ndarray  # int32 [C]: and its last

    @property
    def count(self) -> int:
        return len(self.first)

    @property
    def sizes(self) -> np.ndarray:
        return self.last - self.first + 1

    def hit_probability(self, positions: np.ndarray, triangles: np.ndarray) -> float:
        """Mean over clusters, weighted by box surface area (what random rays see), of the probability that
        a ray through the box hits the cluster's triangles (module docstring)."""
        return cluster_hit_probability(positions, triangles, self.order, self.first)


def cluster_hit_probability(positions: np.ndarray, triangles: np.ndarray, order: np.ndarray,
                            first: np.ndarray) -> float:
    p = positions.astype(np.float64)[triangles[order]]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    lo = np.minimum.reduceat(p.min(axis=1), first)
    hi = np.maximum.reduceat(p.max(axis=1), first)
    d = np.maximum(hi - lo, 0.0)
    box_area = 2.0 * (d[:, 0] * d[:, 1] + d[:, 1] * d[:, 2] + d[:, 2] * d[:, 0])
    surface = 2.0 * np.add.reduceat(area, first)
    probability = np.minimum(1.0, surface / np.maximum(box_area, 1e-300))
    return float((probability * box_area).sum() / max(box_area.sum(), 1e-300))


def _merge_small_parts(part: np.ndarray, sizes: np.ndarray, a: np.ndarray, b: np.ndarray,
                       merge_below: int) -> np.ndarray:
    """Parts of fewer than ``merge_below`` triangles join their largest edge-adjacent part, when that one
    ranks higher by (size, index): every move goes up that order, so chains resolve and nothing swaps."""
    small = sizes < merge_below
    pa, pb = part[a], part[b]
    links = np.concatenate([np.stack([pa, pb], 1), np.stack([pb, pa], 1)])
    links = links[(links[:, 0] != links[:, 1]) & small[links[:, 0]]]
    rank_of = lambda p: sizes[p].astype(np.int64) * (len(sizes) + 1) + p
    links = links[rank_of(links[:, 1]) > rank_of(links[:, 0])]
    if not len(links):
        return part
    links = links[np.lexsort((-rank_of(links[:, 1]), links[:, 0]))]  # per small part, its best neighbour first
    donors, pick = np.unique(links[:, 0], return_index=True)
    target_of = np.arange(len(sizes))
    target_of[donors] = links[pick, 1]
    while True:
        resolved = target_of[target_of]
        if np.array_equal(resolved, target_of):
            return target_of[part]
        target_of = resolved


def tree_cut_runs(tree: HostBvh2, triangle_count: int, target: int) -> np.ndarray:
    """Each triangle's run: the largest subtrees of ``tree`` with at most ``target`` triangles (a leaf slot
    under no such subtree is a run of its own)."""
    levels, frontier = [], np.array([0])
    while len(frontier):
        levels.append(frontier)
        kids = tree.children[frontier].reshape(-1)
        frontier = kids[kids >= 0]
    children = tree.children
    code = ~np.minimum(children, -1)  # leaf codes where children < 0 (garbage where internal)
    leaf_size = (code & LEAF_COUNT_MASK) + 1
    size = np.zeros(len(children), np.int64)
    one_prim = triangle_count == 1
    for nodes in reversed(levels):
        c = children[nodes]
        own = np.where(c >= 0, size[np.maximum(c, 0)], leaf_size[nodes])
        if one_prim:
            own[:, 1] = 0  # a one-primitive tree repeats its leaf in the second slot
        size[nodes] = own.sum(axis=1)
    label = np.full(len(children), -1, np.int64)
    run = np.full(triangle_count, -1, np.int64)
    next_run = 0
    if size[0] <= target:
        label[0], next_run = 0, 1
    for nodes in levels:
        for side in (0, 1):
            c = children[nodes, side]
            parent_label = label[nodes]
            internal = c >= 0
            child_size = np.where(internal, size[np.maximum(c, 0)], leaf_size[nodes, side])
            fresh = (parent_label < 0) & (child_size <= target)
            assigned = np.where(parent_label >= 0, parent_label, -1)
            assigned[fresh] = next_run + np.arange(int(fresh.sum()))
            next_run += int(fresh.sum())
            label[c[internal]] = assigned[internal]
            leaves = ~internal if not (one_prim and side == 1) else np.zeros_like(internal)
            first = (code[nodes, side] >> LEAF_COUNT_BITS)[leaves]
            count = leaf_size[nodes, side][leaves]
            slots = np.repeat(first, count) + (np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count))
            run[tree.prim_order[slots]] = np.repeat(assigned[leaves], count)
    return run


def cluster_triangles(positions: np.ndarray, triangles: np.ndarray, target: int = TARGET_TRIANGLES,
                      merge_below: int | None = None, device=None) -> TriangleClusters:
    """The clusters of a mesh at its rest pose (``positions`` [V, 3], ``triangles`` [T, 3]); see the module
    docstring for the three steps (the rest-pose tree is built on ``device``, default Warp's default device)."""
    from .builders import build_triangle_bvh

    n = len(triangles)
    if n == 0:
        raise ValueError("cluster_triangles: the mesh has no triangles")
    merge_below = target // 4 if merge_below is None else merge_below
    device = wp.get_device(device)
    rest = build_triangle_bvh(wp.array(positions.astype(np.float32), dtype=wp.vec3, device=device),
                              wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device), "grid_sah",
                              split_budget=1.0)
    run = tree_cut_runs(rest.to_host(), n, target)
    rank = np.empty(n, np.int64)
    rank[rest.prim_order.numpy()] = np.arange(n)
    centroids = positions.astype(np.float64)[triangles].mean(axis=1)
    a, b = shared_edges(positions, triangles)
    inside = run[a] == run[b]
    label = connected_labels(n, a[inside], b[inside])
    _, part, sizes = np.unique(label, return_inverse=True, return_counts=True)
    part = _merge_small_parts(part, sizes, a, b, merge_below)
    # Clusters numbered by their earliest leaf in the rest-pose tree (a spatially coherent sequence),
    # triangles inside a cluster by their Morton code in the cluster's own centroid box (its radix tree's keys).
    _, part = np.unique(part, return_inverse=True)
    earliest = np.full(part.max() + 1, n, np.int64)
    np.minimum.at(earliest, part, rank)
    cluster = np.argsort(np.argsort(earliest, kind="stable"), kind="stable")[part]
    count = int(cluster.max()) + 1
    by_cluster = np.argsort(cluster, kind="stable")
    starts = np.searchsorted(cluster[by_cluster], np.arange(count))
    lo = np.minimum.reduceat(centroids[by_cluster], starts)[cluster]
    hi = np.maximum.reduceat(centroids[by_cluster], starts)[cluster]
    local = morton_codes(centroids, lo, hi)
    order = np.lexsort((np.arange(n), local, cluster))
    sorted_cluster = cluster[order]
    first = np.searchsorted(sorted_cluster, np.arange(count), side="left")
    last = np.searchsorted(sorted_cluster, np.arange(count), side="right") - 1
    return TriangleClusters(topology_signature(triangles), order.astype(np.int32), local[order].astype(np.int32),
                            (sorted_cluster + 1).astype(np.int32), first.astype(np.int32), last.astype(np.int32))


class DeviceClusters:
    """A topology's clusters on the device, with the per-frame temporaries of ``build_cluster_bvh`` (kept,
    so a frame allocates only its tree)."""

    def __init__(self, clusters: TriangleClusters, device):
        self.host = clusters
        self.signature = clusters.signature
        self.count = clusters.count
        self.triangle_count = len(clusters.order)
        array = lambda a: wp.array(a, dtype=int, device=device)
        self.order, self.keys, self.cluster_of = array(clusters.order), array(clusters.keys), array(clusters.cluster_of)
        self.first, self.last = array(clusters.first), array(clusters.last)
        self.sizes = array(clusters.sizes.astype(np.int32))
        self.count_on_device = array(np.array([clusters.count], np.int32))
        self.lo = wp.empty(clusters.count, dtype=wp.vec3, device=device)
        self.hi = wp.empty(clusters.count, dtype=wp.vec3, device=device)
        self.roots = wp.empty(clusters.count, dtype=int, device=device)

    @property
    def nbytes(self) -> int:
        return sum(a.capacity for a in (self.order, self.keys, self.cluster_of, self.first, self.last, self.sizes,
                                        self.lo, self.hi, self.roots))


def build_cluster_bvh(prim_lo: wp.array, prim_hi: wp.array, clusters: DeviceClusters) -> Bvh2:
    """This frame's Bvh2 over the triangle boxes ``prim_lo``/``prim_hi`` (vec3 [T], in triangle order):
    the per-cluster radix trees refit in one climb, grid SAH over the cluster boxes, the two grafted."""
    from .hlbvh2 import tree_over_clusters
    from .lbvh import build_lbvh

    if int(prim_lo.shape[0]) != clusters.triangle_count:
        raise ValueError(f"build_cluster_bvh: {prim_lo.shape[0]} triangle boxes for clusters of "
                         f"{clusters.triangle_count} triangles")
    if clusters.triangle_count == 1:
        return build_lbvh(prim_lo, prim_hi)
    tree, _ = tree_over_clusters(clusters.keys, clusters.cluster_of, clusters.order, prim_lo, prim_hi,
                                 clusters.first, clusters.last, clusters.count_on_device, clusters.count,
                                 clusters.lo, clusters.hi, clusters.roots, clusters.sizes)
    tree.builder = "clusters"
    return tree
