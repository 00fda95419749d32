"""Grid SAH at scale: the top levels over the grid's coarse cells, the levels below over references.

Why: ``grid_sah``'s level loop bins every reference at every level, and at the top levels all of them into
the same few hundred bins (grid12m, 12.7M triangles: binning was 46.7 of 82.8 kernel ms over 32 levels on
an H100, session 8). Garanzha et al. (CGI 2011) build the upper levels from the grid's cells instead of its
primitives. Here the cells of the top ``cluster_bits`` bits of the references' Morton codes (at 15 bits, 5 an
axis for a cube: 32^3 coarse cells of 32^3 fine cells each, the fine cells being ``grid_sah``'s; by default
15 to 21 bits by the reference count, ``cluster_bits_for``) are the clusters, found as HLBVH2 finds its own
(one radix sort, a head flag and a prefix sum); the occupied ones, weighted by their reference counts, get a
grid-SAH tree of their own (one block as HLBVH2's top levels up to 15 bits, the level loop above), and the
level loop starts with every cluster as a level-0 node at once, so its first level already has thousands of
nodes to bin into, and the references pass through ten to fifteen levels fewer.

Split planes above the clusters are the clusters' (the top tree's own grid over their boxes); inside a
cluster they are the fine grid's planes, as in ``build_grid_sah``. Nothing is read back with one-reference
leaves, so the build can be recorded as a CUDA graph.

Node ids: the top tree's count - 1 nodes keep their ids [0, count - 1) (root 0); each cluster of two
references or more takes the next id as its root, and the level loop and one-thread builder number the rest
after them.
"""

from __future__ import annotations

import warp as wp

from . import grid_sah
from .grid_cells import CELL_BITS, GRID_CELLS, NO_TASK, centroid_cell, pack_cell, unpack_cell
from .grid_levels import level_loop_hierarchy
from .grid_node_steps import SMALL_TASK_REFS, GridSahHierarchy, SmallTasks, TaskLevel, queue_node
from .grid_sah import grid_sah_hierarchy
from .hlbvh2 import accumulate_cluster_boxes, cluster_sizes, mark_cluster_heads, record_clusters, CLUSTER_BOX_CHUNK
from .layout import MAX_LEAF_PRIMS, Bvh2, check_build_inputs, encode_leaf, leaf_count, leaf_first
from .lbvh import build_lbvh, centroid_bounds
from .level_loop import LevelLoop
from .refit import refit_bottom_up
from ..intrinsics import aggregated_increment

wp.set_module_options({"enable_backward": False})  # forward kernels only: no adjoints to compile

KEY_BITS = 3 * CELL_BITS
# Coarse bits: up to 27 (3 fine bits left to split inside a cluster); past 15 (the one block's 2^15) the top
# tree is built by its own level loop. None: by the reference count (``cluster_bits_for``).
DEFAULT_CLUSTER_BITS = None
MAX_CLUSTER_BITS = KEY_BITS - 3
MIN_AUTO_CLUSTER_BITS = 15  # HLBVH2's (the paper's) cluster width
MAX_AUTO_CLUSTER_BITS = 21
AUTO_CLUSTER_SHIFT = 3  # ceil(log2 R) minus this: some 8 to 16 references a coarse cell
# Clusters a leaf of the top tree holds at most: the level loop starts at each leaf, and splits inside it on
# the fine grid's planes wherever the SAH says, so no cluster boundary is forced on the tree below.
DEFAULT_TOP_LEAF_CLUSTERS = 16


def cluster_bits_for(n: int) -> int:
    """Coarse bits for R references: ceil(log2 R) - 3, within [15, 21]. Each level of the references' loop
    passes over all R of them and each of the top tree's over the clusters only, so wider cells pay as R
    grows; on the CPU backend (session 12, one process) 12.7M triangles built in 18.3 / 15.2 / 14.5 s at 15 /
    18 / 21 bits, SAH 368.7 / 366.4 / 365.3 (plain grid SAH 23.8 s, 376.8), the 871K dragon in 1096 / 997 /
    1090 ms (SAH within 0.7%), 202K triangles alike at 15 and 18. Untimed on a GPU so far."""
    return min(max((max(n, 2) - 1).bit_length() - AUTO_CLUSTER_SHIFT, MIN_AUTO_CLUSTER_BITS), MAX_AUTO_CLUSTER_BITS)


@wp.kernel
def coarse_cell_bits(centroid_lo: wp.array(dtype=wp.vec3), centroid_hi: wp.array(dtype=wp.vec3),
                     cluster_bits: int, bits: wp.array(dtype=int)):
    """How many of the ``cluster_bits`` coarse bits each axis gets: one at a time to the axis whose coarse
    cells are longest (at most CELL_BITS an axis, none where the centroids have no extent), so coarse cells
    are near cubes in space. Bounds 14 times
    flatter than wide (a displaced plane) cut into 32 slabs along every axis made clusters of thin ragged
    strips whose boxes overlap: SAH 81.4 against the plain build's 54.7 (CPU, 179K triangles)."""
    extent = centroid_hi[0] - centroid_lo[0]
    b = wp.vec3i(0, 0, 0)
    for _ in range(cluster_bits):
        best = int(-1)
        longest = float(0.0)  # an axis without extent has one cell: no bits
        for k in range(3):
            size = extent[k] / float(1 << b[k])
            if b[k] < CELL_BITS and size > longest:
                longest = size
                best = k
        if best >= 0:
            b[best] = b[best] + 1
    for k in range(3):
        bits[k] = b[k]


@wp.func
def interleave(c: wp.vec3i, b: wp.vec3i) -> int:
    """c's low b[k] bits of each axis interleaved from the highest bit down (x first at each bit level)."""
    key = int(0)
    for level_from_top in range(CELL_BITS):
        level = CELL_BITS - 1 - level_from_top
        for k in range(3):
            if level < b[k]:
                key = (key << 1) | ((c[k] >> level) & 1)
    return key


@wp.kernel
def coarse_cell_keys(prim_lo: wp.array(dtype=wp.vec3), prim_hi: wp.array(dtype=wp.vec3),
                     centroid_lo: wp.array(dtype=wp.vec3), centroid_hi: wp.array(dtype=wp.vec3),
                     bits: wp.array(dtype=int), keys: wp.array(dtype=int), values: wp.array(dtype=int),
                     cells: wp.array(dtype=int)):
    """Each reference's fine cell (``grid_cells.centroid_cell``, packed) and sort key: its coarse cell's
    interleaved bits above its fine cell's inside the coarse one (CELL_BITS - bits an axis), 30 bits in all."""
    i = wp.tid()
    fine = centroid_cell(0.5 * (prim_lo[i] + prim_hi[i]), centroid_lo[0], centroid_hi[0])
    coarse_bits = wp.vec3i(bits[0], bits[1], bits[2])
    shift = wp.vec3i(CELL_BITS - bits[0], CELL_BITS - bits[1], CELL_BITS - bits[2])
    coarse = wp.vec3i(fine[0] >> shift[0], fine[1] >> shift[1], fine[2] >> shift[2])
    inside = wp.vec3i(fine[0] - (coarse[0] << shift[0]), fine[1] - (coarse[1] << shift[1]),
                      fine[2] - (coarse[2] << shift[2]))
    total = coarse_bits[0] + coarse_bits[1] + coarse_bits[2]
    keys[i] = (interleave(coarse, coarse_bits) << (3 * CELL_BITS - total)) | interleave(inside, shift)
    values[i] = i
    cells[i] = pack_cell(fine)


@wp.kernel
def sizes_in_top_order(top_order: wp.array(dtype=int), cluster_count: wp.array(dtype=int),
                       cluster_first: wp.array(dtype=int), cluster_last: wp.array(dtype=int),
                       sizes: wp.array(dtype=int)):
    """The references of the cluster at each place of the top tree's leaf order (none past the count)."""
    j = wp.tid()
    size = int(0)
    if j < cluster_count[0]:
        c = top_order[j]
        size = cluster_last[c] - cluster_first[c] + 1
    sizes[j] = size


@wp.kernel
def start_node_ids(cluster_count: wp.array(dtype=int), top_nodes: wp.array(dtype=int),
                   node_counter: wp.array(dtype=int)):
    """Ids after the top tree's nodes for the nodes below it (one cluster: no top tree, its root is node 0)."""
    node_counter[0] = wp.where(cluster_count[0] >= 2, top_nodes[0], 0)


@wp.func
def seed_subtree(first: int, last: int, cl: wp.vec3i, ch: wp.vec3i, max_leaf_size: int, small_task_refs: int,
                 node_counter: wp.array(dtype=int), level_counts: wp.array(dtype=int),
                 task_node: wp.array(dtype=int), task_first: wp.array(dtype=int), task_last: wp.array(dtype=int),
                 task_cell_lo: wp.array(dtype=wp.vec3i), task_cell_hi: wp.array(dtype=wp.vec3i),
                 small: SmallTasks):
    """The subtree over references [first, last] (sorted places) of cells [cl, ch]: a leaf when small enough,
    else a new node built by the level loop (a level-0 task) or by one thread (a small node), as
    ``grid_node_steps.choose_split`` hands over children. Returns (its child code, its task or NO_TASK)."""
    size = last - first + 1
    if size <= max_leaf_size:
        return encode_leaf(first, size), int(NO_TASK)
    node = aggregated_increment(node_counter, 0)
    return node, queue_node(node, first, last, cl, ch, small_task_refs, level_counts, 0, task_node, task_first,
                            task_last, task_cell_lo, task_cell_hi, small)


@wp.func
def coarse_cell_range(cell: int, bits: wp.array(dtype=int)):
    """The fine cells of the coarse cell holding packed fine cell ``cell``."""
    fine = unpack_cell(cell)
    lo = wp.vec3i(0, 0, 0)
    hi = wp.vec3i(0, 0, 0)
    for k in range(3):
        shift = CELL_BITS - bits[k]
        lo[k] = (fine[k] >> shift) << shift
        hi[k] = lo[k] + (1 << shift) - 1
    return lo, hi


@wp.kernel
def seed_top_leaves(top_children: wp.array2d(dtype=int), top_order: wp.array(dtype=int),
                    top_nodes: wp.array(dtype=int), cluster_count: wp.array(dtype=int),
                    cluster_first: wp.array(dtype=int), offsets: wp.array(dtype=int), sizes: wp.array(dtype=int),
                    values: wp.array(dtype=int), cells: wp.array(dtype=int), bits: wp.array(dtype=int),
                    max_leaf_size: int, small_task_refs: int, node_counter: wp.array(dtype=int),
                    level_counts: wp.array(dtype=int), task_node: wp.array(dtype=int),
                    task_first: wp.array(dtype=int), task_last: wp.array(dtype=int),
                    task_cell_lo: wp.array(dtype=wp.vec3i), task_cell_hi: wp.array(dtype=wp.vec3i),
                    small: SmallTasks, children: wp.array2d(dtype=int), node_parent: wp.array(dtype=int),
                    cluster_task: wp.array(dtype=int), cluster_dest: wp.array(dtype=int)):
    """Top-tree node t becomes node t of the whole tree; each of its leaves (a few clusters, consecutive in
    the top order, their references laid out consecutively in that order: ``offsets``) becomes a subtree
    over those references, seeded by ``seed_subtree`` over the cells of its clusters' coarse cells."""
    t = wp.tid()
    if cluster_count[0] < 2 or t >= top_nodes[0]:
        return
    for side in range(2):
        code = top_children[t, side]
        child = code
        if code < 0:
            f = leaf_first(code)
            k = leaf_count(code)
            first = offsets[f]
            last = offsets[f + k - 1] + sizes[f + k - 1] - 1
            cl = wp.vec3i(GRID_CELLS, GRID_CELLS, GRID_CELLS)
            ch = wp.vec3i(-1, -1, -1)
            for j in range(f, f + k):
                lo, hi = coarse_cell_range(cells[values[cluster_first[top_order[j]]]], bits)
                cl = wp.vec3i(wp.min(cl[0], lo[0]), wp.min(cl[1], lo[1]), wp.min(cl[2], lo[2]))
                ch = wp.vec3i(wp.max(ch[0], hi[0]), wp.max(ch[1], hi[1]), wp.max(ch[2], hi[2]))
            child, task = seed_subtree(first, last, cl, ch, max_leaf_size, small_task_refs, node_counter,
                                       level_counts, task_node, task_first, task_last, task_cell_lo,
                                       task_cell_hi, small)
            for j in range(f, f + k):
                cluster_task[top_order[j]] = task
                cluster_dest[top_order[j]] = offsets[j]
        children[t, side] = child
        if child >= 0:
            node_parent[child] = 2 * t + side


@wp.kernel
def seed_one_cluster(cluster_count: wp.array(dtype=int), n: int, max_leaf_size: int, small_task_refs: int,
                     node_counter: wp.array(dtype=int), level_counts: wp.array(dtype=int),
                     task_node: wp.array(dtype=int), task_first: wp.array(dtype=int), task_last: wp.array(dtype=int),
                     task_cell_lo: wp.array(dtype=wp.vec3i), task_cell_hi: wp.array(dtype=wp.vec3i),
                     small: SmallTasks, cluster_task: wp.array(dtype=int), cluster_dest: wp.array(dtype=int)):
    """All references in one coarse cell (no top tree): the root over them all, node 0, as ``grid_sah``'s."""
    if cluster_count[0] != 1:
        return
    full = wp.vec3i(GRID_CELLS - 1, GRID_CELLS - 1, GRID_CELLS - 1)
    child, task = seed_subtree(0, n - 1, wp.vec3i(0, 0, 0), full, max_leaf_size, small_task_refs, node_counter,
                               level_counts, task_node, task_first, task_last, task_cell_lo, task_cell_hi, small)
    cluster_task[0] = task
    cluster_dest[0] = 0


@wp.kernel
def clustered_references(values: wp.array(dtype=int), cells: wp.array(dtype=int), cluster_of: wp.array(dtype=int),
                         cluster_first: wp.array(dtype=int), cluster_task: wp.array(dtype=int),
                         cluster_dest: wp.array(dtype=int), cell_at: wp.array(dtype=int),
                         order: wp.array(dtype=int), task: wp.array(dtype=int)):
    """The sorted references laid out in the top tree's leaf order, as the level loop's start: each one's id,
    fine cell and task, its cluster's references together."""
    p = wp.tid()
    c = cluster_of[p] - 1  # inclusive scan of heads: 1-based cluster ids
    dest = cluster_dest[c] + p - cluster_first[c]
    r = values[p]
    order[dest] = r
    cell_at[dest] = cells[r]
    task[dest] = cluster_task[c]


def clustered_grid_sah_hierarchy(prim_lo: wp.array, prim_hi: wp.array, max_leaf_size: int = 1,
                                 cluster_bits: int | None = None,
                                 small_task_refs: int = grid_sah.GRID_SMALL_TASK_REFS,
                                 top_leaf_clusters: int | None = None) -> GridSahHierarchy:
    """The grid-SAH topology over R >= 2 reference boxes, its top levels over coarse grid cells.
    ``cluster_bits`` and ``top_leaf_clusters``: DEFAULT_CLUSTER_BITS (None: ``cluster_bits_for(R)``) and
    DEFAULT_TOP_LEAF_CLUSTERS unless given (read at the call, so a benchmark can set them for builds it does
    not call itself)."""
    n = int(prim_lo.shape[0])
    if cluster_bits is None:
        cluster_bits = cluster_bits_for(n) if DEFAULT_CLUSTER_BITS is None else DEFAULT_CLUSTER_BITS
    top_leaf_clusters = DEFAULT_TOP_LEAF_CLUSTERS if top_leaf_clusters is None else top_leaf_clusters
    device = prim_lo.device
    check_build_inputs("clustered_grid_sah_hierarchy", n, max_leaf_size)
    if n < 2:
        raise ValueError(f"clustered_grid_sah_hierarchy: needs at least two references, got {n}")
    if not 1 <= cluster_bits <= MAX_CLUSTER_BITS:
        raise ValueError(f"clustered grid SAH: cluster_bits={cluster_bits}; 1 to {MAX_CLUSTER_BITS}")
    if not 1 <= top_leaf_clusters <= MAX_LEAF_PRIMS:
        raise ValueError(f"clustered grid SAH: top_leaf_clusters={top_leaf_clusters}; 1 to {MAX_LEAF_PRIMS} "
                         "(a leaf code's count)")
    if not 1 <= small_task_refs <= SMALL_TASK_REFS:
        raise ValueError(f"grid SAH: small_task_refs {small_task_refs} must be in 1..{SMALL_TASK_REFS}")
    cluster_capacity = min(n, 1 << cluster_bits)

    def seed(level: TaskLevel, loop: LevelLoop, small: SmallTasks, node_counter: wp.array, children: wp.array,
             node_parent: wp.array) -> list:
        # 1. The references' fine cells, sorted by coarse cell (then by fine cell inside it): clusters are
        # runs of one coarse cell.
        centroid_lo, centroid_hi = centroid_bounds(prim_lo, prim_hi)
        bits = wp.empty(3, dtype=int, device=device)
        wp.launch(coarse_cell_bits, dim=1, inputs=[centroid_lo, centroid_hi, cluster_bits, bits], device=device)
        sort_keys = wp.empty(2 * n, dtype=int, device=device)  # (the radix sort's scratch half)
        sort_values = wp.empty(2 * n, dtype=int, device=device)
        cells = wp.empty(n, dtype=int, device=device)
        wp.launch(coarse_cell_keys, dim=n, device=device,
                  inputs=[prim_lo, prim_hi, centroid_lo, centroid_hi, bits, sort_keys, sort_values, cells])
        wp.utils.radix_sort_pairs(sort_keys, sort_values, n)
        keys, values = sort_keys[:n], sort_values[:n]
        heads = wp.empty(n, dtype=int, device=device)
        cluster_of = wp.empty(n, dtype=int, device=device)
        wp.launch(mark_cluster_heads, dim=n, inputs=[keys, KEY_BITS - cluster_bits, heads], device=device)
        wp.utils.array_scan(heads, cluster_of, inclusive=True)
        cluster_count = wp.clone(cluster_of[n - 1:n])
        ints = lambda: wp.empty(cluster_capacity, dtype=int, device=device)
        cluster_first, cluster_last, cluster_task, cluster_dest, weights = ints(), ints(), ints(), ints(), ints()
        cluster_lo = wp.empty(cluster_capacity, dtype=wp.vec3, device=device)
        cluster_hi = wp.empty(cluster_capacity, dtype=wp.vec3, device=device)
        wp.launch(record_clusters, dim=n, inputs=[heads, cluster_of, n, cluster_first, cluster_last, cluster_lo,
                                                  cluster_hi], device=device)
        wp.launch(accumulate_cluster_boxes, dim=(n + CLUSTER_BOX_CHUNK - 1) // CLUSTER_BOX_CHUNK,
                  inputs=[cluster_of, values, prim_lo, prim_hi, cluster_lo, cluster_hi], device=device)
        # 2. The top levels: grid SAH over the clusters' boxes, each weighted by its references.
        wp.launch(cluster_sizes, dim=cluster_capacity, inputs=[cluster_count, cluster_first, cluster_last, weights],
                  device=device)
        top = grid_sah_hierarchy(cluster_lo, cluster_hi, max_leaf_size=top_leaf_clusters, weights=weights,
                                 small_task_refs=grid_sah.CLUSTER_SMALL_TASK_REFS, count=cluster_count)
        # 3. The top tree's nodes are the whole tree's first; each of its leaves a subtree over its clusters'
        # references, laid out in the top order, most of them level 0's tasks.
        sizes, offsets = ints(), ints()
        wp.launch(sizes_in_top_order, dim=cluster_capacity, device=device,
                  inputs=[top.prim_order, cluster_count, cluster_first, cluster_last, sizes])
        wp.utils.array_scan(sizes, offsets, inclusive=False)
        wp.launch(start_node_ids, dim=1, inputs=[cluster_count, top.node_counter, node_counter], device=device)
        wp.launch(seed_top_leaves, dim=max(cluster_capacity - 1, 1), device=device,
                  inputs=[top.children, top.prim_order, top.node_counter, cluster_count, cluster_first, offsets,
                          sizes, values, cells, bits, max_leaf_size, small_task_refs, node_counter,
                          loop.level_counts, level.node, level.first, level.last, level.cell_lo, level.cell_hi,
                          small, children, node_parent, cluster_task, cluster_dest])
        wp.launch(seed_one_cluster, dim=1, device=device,
                  inputs=[cluster_count, n, max_leaf_size, small_task_refs, node_counter, loop.level_counts,
                          level.node, level.first, level.last, level.cell_lo, level.cell_hi, small, cluster_task,
                          cluster_dest])
        wp.launch(clustered_references, dim=n, device=device,
                  inputs=[values, cells, cluster_of, cluster_first, cluster_task, cluster_dest, level.cell,
                          level.order, level.task])
        return [centroid_lo, centroid_hi, bits, sort_keys, sort_values, cells, heads, cluster_of, cluster_count,
                cluster_first, cluster_last, cluster_task, cluster_dest, weights, sizes, offsets, cluster_lo,
                cluster_hi, top.children, top.prim_order, top.node_parent]

    return level_loop_hierarchy(prim_lo, prim_hi, max_leaf_size, wp.empty(0, dtype=int, device=device),
                                small_task_refs, seed, root_tasks=0)


def build_clustered_grid_sah(prim_lo: wp.array, prim_hi: wp.array, max_leaf_size: int = 1,
                             ref_triangle: wp.array | None = None, cluster_bits: int | None = None,
                             small_task_refs: int = grid_sah.GRID_SMALL_TASK_REFS,
                             top_leaf_clusters: int | None = None) -> Bvh2:
    """A Bvh2 over reference boxes (vec3 [R]) by grid SAH whose top levels are built over coarse cells;
    ``ref_triangle`` as ``grid_sah.build_grid_sah``'s (references of split triangles)."""
    device = prim_lo.device
    n = int(prim_lo.shape[0])
    check_build_inputs("build_clustered_grid_sah", n, max_leaf_size)
    if n < 2:
        return grid_sah.as_triangles(build_lbvh(prim_lo, prim_hi), ref_triangle)
    h = clustered_grid_sah_hierarchy(prim_lo, prim_hi, max_leaf_size, cluster_bits, small_task_refs,
                                     top_leaf_clusters)
    tree = Bvh2(wp.empty((3 * h.node_count, 4), dtype=float, device=device), h.children, h.prim_order,
                h.node_parent, wp.empty(2, dtype=wp.vec3, device=device), "grid_sah_clustered", n)
    refit_bottom_up(tree, prim_lo, prim_hi)
    return grid_sah.as_triangles(tree, ref_triangle)
