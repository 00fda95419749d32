"""Out-of-core tracing (native/ooc): pages partition the mesh, a cache of a handful of pages traces bit for bit
what a fully resident one does, the fully resident one agrees with Embree, eviction never drops a page a parked
ray waits on, and a budget without room for one page is a clear error."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from native.bvh import build_triangle_bvh
from native.errors import BudgetError
from native.ooc.cache import PageCache
from native.ooc.page_source import PageSource
from native.ooc.page_builder import build_pages
from native.ooc.pages import (HEADER_WORDS, ID_DELTAS, ID_IMPLICIT, ID_WORDS, NO_CHILD, triangle_ids, triangle_words,
                              unpack_page_ref)
from native.ooc.trace import DevicePagedMesh, PagedTracer, trace_paged
from native.scene.procedural import displaced_grid, uv_sphere
from tests.conftest import devices
from tests.embree_reference import compare_with_embree

PAGE_BYTES = 4096  # small pages: many of them on a test mesh


def paged_mesh(device, positions, triangles, builder="hlbvh2", page_bytes=PAGE_BYTES, quantize=False, renumber=()):
    tree = build_triangle_bvh(wp.array(positions, dtype=wp.vec3, device=device),
                              wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device), builder)
    return build_pages(tree.to_host(), positions, triangles, page_bytes, quantize=quantize, renumber=renumber)


def rays(positions, count, seed=0):
    from tests.native.trace.test_traverse import random_rays

    o, d = random_rays(np.random.default_rng(seed), positions, count)
    return o, d


def cast(paged, budget, device, o, d, **kw):
    mesh = DevicePagedMesh(paged, device)
    cache = PageCache(paged, budget, device)
    t, tri, stats = trace_paged(mesh, cache, wp.array(o, dtype=wp.vec3, device=device),
                                wp.array(d, dtype=wp.vec3, device=device), **kw)
    return t.numpy(), tri.numpy(), stats, cache


@pytest.mark.parametrize("builder", ["hlbvh2", "grid_sah"])
def test_pages_partition_the_mesh_and_fit(builder):
    positions, triangles = displaced_grid(56)
    paged = paged_mesh("cpu", positions, triangles, builder)
    seen = np.zeros(len(triangles), np.int64)
    for words in paged.pages:
        nodes, tris, verts, at_nodes, at_tris, at_verts = (int(x) for x in words[:6])
        assert at_nodes == HEADER_WORDS and at_tris == at_nodes + 14 * nodes  # (float pages: 7 words a child)
        coding = int(words[7])
        assert at_verts == at_tris + triangle_words(tris, coding) and at_verts + 3 * verts <= paged.page_words
        ids = triangle_ids(words)
        assert coding != ID_DELTAS or ids.max() - ids.min() <= 65535
        np.add.at(seen, ids, 1)
        corners = words[at_tris:at_tris + tris]
        assert ((corners & 1023) < verts).all() and (((corners >> 20) & 1023) < verts).all()
        refs = words[at_nodes:at_tris].reshape(-1, 14)[:, [6, 13]].view(np.int32)
        inner = refs[(refs >= 0) & (refs != NO_CHILD)]
        assert (inner < nodes).all()
    assert (seen == 1).all(), f"{int((seen == 0).sum())} triangles in no page, {int((seen > 1).sum())} in two"
    refs = paged.top_children.reshape(-1)
    for ref in refs[refs != NO_CHILD]:
        if ref < 0:
            page, node = unpack_page_ref(int(ref))
            assert page < paged.page_count and node < int(paged.pages[page, 0])
        else:
            assert 0 < ref < len(paged.top_children)
    inner = refs[(refs >= 0) & (refs != NO_CHILD)]
    assert len(np.unique(inner)) == len(inner) == len(paged.top_children) - 1  # a tree: each node once, the root none
    treelets = refs[refs < 0]
    assert len(np.unique(treelets)) == len(treelets)  # each treelet hangs from one top slot
    assert paged.page_count > 20 and paged.bytes_per_triangle() < 80
    header = paged.pages[:, :8].astype(np.int64)  # nodes, triangles, vertices, ..., id coding
    assert (header[:, 7] == ID_DELTAS).mean() > 0.9  # a grid's treelets span few ids: nearly all 16-bit offsets
    used = HEADER_WORDS + 14 * header[:, 0] + triangle_words(header[:, 1], header[:, 7]) + 3 * header[:, 2]
    assert used[:-1].mean() > 0.8 * paged.page_words  # the packer splits treelets to fill pages (70% without)


@pytest.mark.parametrize("device", devices())
def test_a_fully_resident_cache_agrees_with_embree(device):
    positions, triangles = uv_sphere(48, 96)
    paged = paged_mesh(device, positions, triangles)
    o, d = rays(positions, 20_000)
    t, tri, stats, _ = cast(paged, 1 << 30, device, o, d)
    assert stats.rounds == 2  # every page asked for in the first round, all resident for the second
    report = compare_with_embree(positions, triangles, o, d, t, tri)
    assert report["hits"] > 5000 and report["mismatches"] == 0, report


@pytest.mark.parametrize("device", devices())
def test_a_batch_traces_any_hit_rays_beside_closest_hit_ones(device):
    """The first ``any_hit_rays`` of a batch (shadow rays, traced beside the paths' next rays) end at a hit
    wherever the closest-hit trace finds one and nowhere else; the rest are the closest-hit trace's, bit for bit,
    through a cache of three slots as through every page."""
    from native.ooc.trace import PagedTracer

    positions, triangles = displaced_grid(64)
    paged = paged_mesh(device, positions, triangles, quantize=True)
    o, d = rays(positions, 4000, seed=7)
    t_full, tri_full, _, _ = cast(paged, 1 << 30, device, o, d)
    for budget in (1 << 30, paged.top_bytes + 3 * PAGE_BYTES):
        tracer = PagedTracer(DevicePagedMesh(paged, device), PageCache(paged, budget, device))
        n = len(o)
        stats = tracer.trace(wp.array(o, dtype=wp.vec3, device=device), wp.array(d, dtype=wp.vec3, device=device),
                             wp.zeros(n, dtype=float, device=device), wp.full(n, 1.0e30, dtype=float, device=device),
                             n, any_hit_rays=1500)
        t, tri = tracer.best_t.numpy()[:n], tracer.best_triangle.numpy()[:n]
        assert np.array_equal(tri[:1500] >= 0, tri_full[:1500] >= 0) and (tri_full[:1500] >= 0).sum() > 300
        assert (t[:1500][tri[:1500] >= 0] >= t_full[:1500][tri[:1500] >= 0]).all()
        assert (t[:1500] > t_full[:1500]).sum() > 100  # (they stopped at the first hit found, not the closest)
        assert np.array_equal(t[1500:], t_full[1500:]) and np.array_equal(tri[1500:], tri_full[1500:])
        assert budget == 1 << 30 or stats.rounds > 5


@pytest.mark.parametrize("device", devices())
def test_scrambled_triangle_ids_take_a_word_each_and_hit_as_embree(device):
    """A mesh whose triangle order has nothing to do with space (ids shuffled over 80K triangles): its
    treelets' ids span more than 16-bit offsets hold, so pages store them whole, and the hits name the same
    triangles as Embree's."""
    positions, triangles = displaced_grid(201)
    shuffled = triangles[np.random.default_rng(4).permutation(len(triangles))]
    paged = paged_mesh(device, positions, shuffled)
    coded = paged.pages[:, 7] != ID_WORDS
    assert coded.mean() < 0.1  # nearly every page's ids are whole words
    seen = np.zeros(len(shuffled), np.int64)
    for words in paged.pages:
        np.add.at(seen, triangle_ids(words), 1)
    assert (seen == 1).all()
    o, d = rays(positions, 10_000, seed=5)
    t, tri, _, _ = cast(paged, 1 << 30, device, o, d)
    report = compare_with_embree(positions, shuffled, o, d, t, tri)
    assert report["hits"] > 3000 and report["mismatches"] == 0, report


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("quantize", [False, True])
def test_renumbered_ranges_store_no_ids_and_hit_as_embree(device, quantize):
    """Two "instances" (ranges of the ids) renumbered in page order and a shuffled rest left alone: the
    renumbered ranges' pages store no ids (their triangles count up from the page's lowest), every id stays in
    its range, ``triangle_order`` names each id's triangle, and through it the hits are Embree's."""
    parts, triangles, vertices = [], [], 0
    for offset, (p, t) in zip(([-3.0, 0, 0], [3.0, 0, 0], [0, 0, -2.0]), (uv_sphere(40, 50), uv_sphere(30, 80),
                                                                       displaced_grid(50))):
        parts.append(np.asarray(p, np.float32) + np.float32(offset))
        triangles.append(np.asarray(t, np.int64) + vertices)
        vertices += len(p)
    positions = np.concatenate(parts)
    a, b = len(triangles[0]), len(triangles[0]) + len(triangles[1])
    triangles = np.concatenate(triangles)
    triangles[b:] = triangles[b:][np.random.default_rng(2).permutation(len(triangles) - b)]  # (whole words)
    ranges = [(0, a), (a, b)]
    plain = paged_mesh(device, positions, triangles, quantize=quantize)
    paged = paged_mesh(device, positions, triangles, quantize=quantize, renumber=ranges)
    order = paged.triangle_order
    assert plain.triangle_order is None and np.array_equal(np.sort(order), np.arange(len(triangles)))
    assert np.array_equal(order[b:], np.arange(b, len(triangles)))  # outside the ranges: their own ids
    for start, end in ranges:
        assert np.array_equal(np.sort(order[start:end]), np.arange(start, end))
    coding = paged.pages[:, 7]
    ids = [triangle_ids(words) for words in paged.pages]
    inside = np.array([i.max() < b for i in ids])
    assert (coding[inside] == ID_IMPLICIT).mean() > 0.9 and (coding[~inside] != ID_IMPLICIT).all()
    for c, i in zip(coding, ids):
        assert c != ID_IMPLICIT or np.array_equal(i, i[0] + np.arange(len(i)))
    assert paged.paged_bytes < plain.paged_bytes
    o, d = rays(positions, 10_000, seed=6)
    t, tri, _, _ = cast(paged, 1 << 30, device, o, d)
    t_plain, tri_plain, _, _ = cast(plain, 1 << 30, device, o, d)
    hit = tri >= 0
    assert np.array_equal(t, t_plain) and np.array_equal(order[tri[hit]], tri_plain[hit])
    if not quantize:
        report = compare_with_embree(positions, triangles, o, d, t, np.where(hit, order[np.maximum(tri, 0)], -1))
        assert report["hits"] > 3000 and report["mismatches"] == 0, report


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("slots", [1, 3])
@pytest.mark.parametrize("quantize", [False, True])
def test_a_cache_of_a_handful_of_pages_is_bit_exact(device, slots, quantize):
    """Parked rays resume from their own stacks, so the hits (distance and triangle) are the fully resident
    cache's bit for bit, even with one slot: a ray whose walk needs every page still finishes."""
    positions, triangles = displaced_grid(80)  # (pages enough for many rounds through 3 slots)
    paged = paged_mesh(device, positions, triangles, quantize=quantize)
    o, d = rays(positions, 4000, seed=3)
    t_full, tri_full, _, _ = cast(paged, 1 << 30, device, o, d)
    t, tri, stats, cache = cast(paged, paged.top_bytes + slots * PAGE_BYTES, device, o, d)
    assert cache.slot_count == slots and cache.stats.evictions > 0 and stats.rounds > 10
    assert np.array_equal(t, t_full) and np.array_equal(tri, tri_full)


@pytest.mark.parametrize("device", devices())
def test_eviction_never_drops_a_page_a_parked_ray_waits_for(device):
    """After every upload each page it loaded is resident (none loaded in a round is evicted in it): the rays
    parked on it find it when they resume."""
    positions, triangles = displaced_grid(56)
    paged = paged_mesh(device, positions, triangles)
    o, d = rays(positions, 3000, seed=5)
    cache_box = {}

    def check(pages, waiting):
        table = cache_box["cache"].page_table.numpy()
        assert (table[pages] >= 0).all(), "a page loaded this round is not resident"
        slots = table[table >= 0]
        assert len(np.unique(slots)) == len(slots), "two pages in one slot"
        assert len(np.intersect1d(pages, waiting)) > 0  # the parked rays wait on what was just loaded

    mesh = DevicePagedMesh(paged, device)
    cache = PageCache(paged, paged.top_bytes + 4 * PAGE_BYTES, device)
    cache_box["cache"] = cache
    trace_paged(mesh, cache, wp.array(o, dtype=wp.vec3, device=device), wp.array(d, dtype=wp.vec3, device=device),
                on_upload=check)
    assert cache.stats.uploads > 5


def test_a_budget_without_room_for_one_page_is_named():
    positions, triangles = displaced_grid(32)
    paged = paged_mesh("cpu", positions, triangles)
    with pytest.raises(BudgetError, match="not one 4 KiB page"):
        PageCache(paged, paged.top_bytes + PAGE_BYTES - 1, "cpu")


def test_a_page_too_small_for_one_leaf_is_named():
    positions, triangles = displaced_grid(8)
    tree = build_triangle_bvh(wp.array(positions, dtype=wp.vec3), wp.array(triangles.astype(np.int32),
                                                                            dtype=wp.int32), "lbvh")
    with pytest.raises(ValueError, match="cannot hold one leaf"):
        build_pages(tree.to_host(), positions, triangles, page_bytes=128)


def closed_sphere(rings=24, segments=48):
    """A uv sphere whose poles and seam share vertices (every edge has two triangles)."""
    positions, triangles = uv_sphere(rings, segments)
    key = np.round(positions.astype(np.float64), 6)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    triangles = inverse.reshape(-1)[triangles]
    keep = (triangles[:, 0] != triangles[:, 1]) & (triangles[:, 1] != triangles[:, 2]) & \
        (triangles[:, 0] != triangles[:, 2])
    return positions[first].astype(np.float32), triangles[keep]


@pytest.mark.parametrize("device", devices())
def test_quantized_pages_are_watertight_at_shared_edges_and_vertices(device):
    """Rays from inside a closed sphere, aimed at every snapped vertex and every edge's midpoint (the points
    where neighbouring triangles meet, each held by different pages): none leaks out. Shared vertices
    dequantize to the same float in every page."""
    positions, triangles = closed_sphere()
    paged = paged_mesh(device, positions, triangles, page_bytes=2048, quantize=True)
    assert paged.page_count > 10
    snapped = paged.positions.astype(np.float64)
    edges = np.unique(np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]),
                              axis=1), axis=0)
    targets = np.concatenate([snapped, 0.5 * (snapped[edges[:, 0]] + snapped[edges[:, 1]])])
    centre = snapped.mean(axis=0)
    directions = (targets - centre).astype(np.float32)
    origins = np.repeat(centre[None].astype(np.float32), len(targets), axis=0)
    t, tri, _, _ = cast(paged, 1 << 30, device, origins, directions)
    assert (tri >= 0).all(), f"{int((tri < 0).sum())} of {len(tri)} rays leaked through shared edges or vertices"


@pytest.mark.parametrize("device", devices())
def test_quantized_pages_find_every_hit_of_the_unquantized_mesh(device):
    """Snapping moves a vertex by at most half a grid step a coordinate: every ray that hits the float pages
    hits the quantized ones, at a point within a few steps (grazing rays aside), for fewer bytes a triangle."""
    positions, triangles = closed_sphere(48, 96)
    exact = paged_mesh(device, positions, triangles)
    quantized = paged_mesh(device, positions, triangles, quantize=True)
    assert quantized.bytes_per_triangle() < 0.85 * exact.bytes_per_triangle()
    step = quantized.grid_step
    assert np.abs(quantized.positions - positions).max() <= 0.5 * step * (1 + 1e-3) + 1e-7
    rng = np.random.default_rng(2)
    o = (rng.standard_normal((20_000, 3)) * 3.0).astype(np.float32)
    aim = positions[rng.integers(0, len(positions), len(o))] + 0.05 * rng.standard_normal((len(o), 3))
    d = (aim - o).astype(np.float32)
    t_ref, tri_ref, _, _ = cast(exact, 1 << 30, device, o, d)
    t_q, tri_q, _, _ = cast(quantized, 1 << 30, device, o, d)
    hit = tri_ref >= 0
    assert hit.sum() > 10_000 and (tri_q[hit] >= 0).all(), f"{int((tri_q[hit] < 0).sum())} hits lost"
    gap = np.linalg.norm((t_q[hit] - t_ref[hit])[:, None] * d[hit], axis=1)
    assert np.quantile(gap, 0.99) < 8.0 * step, (np.quantile(gap, 0.99), step)


def detail_on_a_huge_ground():
    """A fine height field (2 x 2, 6,962 triangles) whose border fans out to a square 200 wide: the fan's 236
    triangles share the field's border vertices and are far wider than 16 bits hold on the field's grid (the
    one grid's indices below 2^24 still bound it: 200 / 2^24, about the field's own step)."""
    n = 60
    positions, triangles = displaced_grid(n)
    border = np.r_[np.arange(n - 1), (n - 1) + n * np.arange(n - 1), n * n - 1 - np.arange(n - 1),
                   n * (n - 1) - n * np.arange(n - 1)]  # counter-clockwise, each edge's first vertex
    far = np.array([[100.0, 100.0, 0.0], [-100.0, 100.0, 0.0], [-100.0, -100.0, 0.0], [100.0, -100.0, 0.0]],
                   np.float32)
    corner = np.array([2, 3, 0, 1])[np.repeat(np.arange(4), n - 1)]  # (the far corner behind each side)
    fan = np.stack([border, np.roll(border, -1), len(positions) + corner], axis=1)
    return np.concatenate([positions, far]), np.concatenate([triangles, fan]).astype(np.uint32)


@pytest.mark.parametrize("device", devices())
def test_leaves_too_wide_for_16_bits_go_to_float_pages_and_stay_watertight(device):
    """A huge ground does not coarsen the grid of the detail beside it: its leaves go to float pages on the
    detail's grid (their vertices the snapped points, so the pages meet watertight at the shared border), the
    grid step stays the detail's own, every hit of the unquantized mesh is found, and one slot traces what all
    slots do, bit for bit."""
    positions, triangles = detail_on_a_huge_ground()
    quantized = paged_mesh(device, positions, triangles, page_bytes=2048, quantize=True)
    detail = paged_mesh(device, *displaced_grid(60), page_bytes=2048, quantize=True)
    assert quantized.grid_step <= 2 * detail.grid_step  # (the fan's pages would need 200 / 65,533)
    float_pages = quantized.pages[:, 6] == 0
    assert 0 < float_pages.sum() < quantized.page_count / 4
    ground = set(range(len(triangles) - 4 * 59, len(triangles)))
    assert set(np.concatenate([triangle_ids(w) for w in quantized.pages[float_pages]]).tolist()) <= ground
    snapped = quantized.positions.astype(np.float64)
    border = triangles[len(triangles) - 4 * 59:, 0]  # (in order around the field)
    targets = np.concatenate([snapped[border], 0.5 * (snapped[border] + snapped[np.roll(border, 1)])])
    o = (targets + np.array([0.013, -0.007, 2.0])).astype(np.float32)
    d = (targets - o).astype(np.float32)
    t, tri, _, _ = cast(quantized, 1 << 30, device, o, d)
    assert (tri >= 0).all(), f"{int((tri < 0).sum())} of {len(tri)} rays leaked where float and quantized pages meet"
    exact = paged_mesh(device, positions, triangles, page_bytes=2048)
    rng = np.random.default_rng(3)
    o = np.concatenate([rng.uniform(-1.5, 1.5, (6000, 2)), np.full((6000, 1), 1.0)], axis=1).astype(np.float32)
    d = np.concatenate([0.2 * rng.standard_normal((6000, 2)), -np.ones((6000, 1))], axis=1).astype(np.float32)
    t_ref, tri_ref, _, _ = cast(exact, 1 << 30, device, o, d)
    t_q, tri_q, _, _ = cast(quantized, 1 << 30, device, o, d)
    hit = tri_ref >= 0  # (the fan leaves gaps at the square's corners)
    assert hit.mean() > 0.8 and (tri_q[hit] >= 0).all()
    gap = np.abs(t_q[hit] - t_ref[hit]) * np.linalg.norm(d[hit], axis=1)
    assert np.quantile(gap, 0.99) < 8.0 * quantized.grid_step
    t_one, tri_one, stats, _ = cast(quantized, quantized.top_bytes + 2048, device, o, d)
    assert stats.rounds > 5 and np.array_equal(t_one, t_q) and np.array_equal(tri_one, tri_q)


@pytest.mark.parametrize("device", devices())
def test_a_cancelled_trace_leaves_the_cache_usable_and_no_state_behind(device):
    """Cancelled between rounds: the call ends with its parked rays (their state is the call's own), the cache
    keeps valid pages, and the next trace through it is bit for bit the resident one; on CUDA the device
    memory is back where it was before the cancelled call."""
    import gc

    positions, triangles = displaced_grid(40)
    paged = paged_mesh(device, positions, triangles)
    o, d = rays(positions, 2000, seed=9)
    t_full, tri_full, _, _ = cast(paged, 1 << 30, device, o, d)
    mesh = DevicePagedMesh(paged, device)
    cache = PageCache(paged, paged.top_bytes + 3 * PAGE_BYTES, device)
    wo, wd = wp.array(o, dtype=wp.vec3, device=device), wp.array(d, dtype=wp.vec3, device=device)
    dev = wp.get_device(device)
    gc.collect()
    before = wp.get_mempool_used_mem_current(dev) if dev.is_cuda else 0
    rounds = iter(range(1000))
    _, _, stats = trace_paged(mesh, cache, wo, wd, cancelled=lambda: next(rounds) >= 3)
    assert stats.cancelled and stats.rounds == 4
    gc.collect()
    if dev.is_cuda:
        wp.synchronize_device(dev)
        assert wp.get_mempool_used_mem_current(dev) <= before
    t, tri, stats = trace_paged(mesh, cache, wo, wd)
    assert not stats.cancelled and np.array_equal(t.numpy(), t_full) and np.array_equal(tri.numpy(), tri_full)


def test_a_page_file_round_trips_and_a_corrupt_one_is_named(tmp_path):
    """Saved and reopened memory-mapped, a paged mesh traces as before; a flipped byte in one page is caught
    when that page is uploaded, naming the file and the page; a truncated file and a foreign one fail on open.
    A renumbered mesh's file keeps its triangle order."""
    from native.errors import SceneError
    from native.ooc.page_file import PageFile, save_pages

    positions, triangles = displaced_grid(32)
    paged = paged_mesh("cpu", positions, triangles, quantize=True)
    path = tmp_path / "mesh.pages"
    save_pages(paged, path)
    opened = PageFile(path).paged
    o, d = rays(positions, 1500, seed=4)
    t_ref, tri_ref, _, _ = cast(paged, 1 << 30, "cpu", o, d)
    t, tri, _, _ = cast(opened, opened.top_bytes + 2 * PAGE_BYTES, "cpu", o, d)
    assert np.array_equal(t, t_ref) and np.array_equal(tri, tri_ref)
    assert opened.triangle_order is None
    renumbered = paged_mesh("cpu", positions, triangles, quantize=True, renumber=[(0, len(triangles))])
    save_pages(renumbered, tmp_path / "renumbered.pages")
    reopened = PageFile(tmp_path / "renumbered.pages").paged  # (its pages store no ids: the order says whose)
    assert np.array_equal(reopened.triangle_order, renumbered.triangle_order)
    t, tri, _, _ = cast(reopened, 1 << 30, "cpu", o, d)
    assert np.array_equal(t, t_ref) and np.array_equal(reopened.triangle_order[tri[tri >= 0]], tri_ref[tri >= 0])

    raw = bytearray(path.read_bytes())
    offset = len(raw) - paged.pages.nbytes // 2 - paged.top_bytes - paged.positions.nbytes  # inside the pages
    raw[offset] ^= 0xFF
    bad = tmp_path / "bad.pages"
    bad.write_bytes(bytes(raw))
    with pytest.raises(SceneError, match=r"bad.pages: corrupt: page \d+ does not match its checksum"):
        cast(PageFile(bad).paged, 1 << 30, "cpu", o, d)
    (tmp_path / "short.pages").write_bytes(path.read_bytes()[: len(raw) // 2])
    with pytest.raises(SceneError, match="truncated"):
        PageFile(tmp_path / "short.pages")
    (tmp_path / "other.pages").write_bytes(b"not a page file at all")
    with pytest.raises(SceneError, match="not a Lantern page file"):
        PageFile(tmp_path / "other.pages")


def test_most_wanted_pages_are_a_stable_sorts_first():
    """The round's pick of the pages most rays wait on (argpartition, not a full sort) equals a stable sort's
    first pages, ties to the page asked first."""
    from native.ooc.trace import most_wanted

    rng = np.random.default_rng(3)
    for _ in range(100):
        demand = rng.integers(0, 5, int(rng.integers(1, 300)))
        count = int(rng.integers(1, 320))
        np.testing.assert_array_equal(most_wanted(demand, count), np.argsort(-demand, kind="stable")[:count])


class _Pages(PageSource):
    def __init__(self, count: int, words: int = 8):
        self.pages = np.arange(count * words, dtype=np.uint32).reshape(count, words)
        self.top_bytes = 0
        self.verify = None


@pytest.mark.parametrize("given", [False, True])
def test_clock_evicts_unreferenced_slots_from_its_hand_and_clears_what_it_passes(given):
    """CLOCK: a full cache's upload takes the unreferenced slots from the hand on, clearing the flags it passes;
    when every slot is referenced it laps once, clearing all, and takes from where it began. The flags a round
    read back already (``flags``, ``flag_window``) give the same picks as the cache's own read."""
    source = _Pages(20)
    cache = PageCache(source, 6 * 8 * 4, "cpu")
    assert cache.upload(np.arange(6)) == 6 and cache.hand == 0
    np.testing.assert_array_equal(cache.arena.numpy().reshape(6, 8), source.pages[:6])

    def upload(pages, referenced):
        cache.referenced.assign(np.asarray(referenced, np.int32))
        start, length = cache.flag_window
        flags = cache.referenced.numpy()[(start + np.arange(length)) % cache.slot_count] if given else None
        return cache.upload(np.asarray(pages), flags=flags)

    upload([10, 11], [1, 0, 1, 0, 1, 1])  # slots 1 and 3 are free of use: they go, 0 and 2 are passed and cleared
    np.testing.assert_array_equal(cache.slot_page, [0, 10, 2, 11, 4, 5])
    np.testing.assert_array_equal(cache.referenced.numpy(), [0, 1, 0, 1, 1, 1])  # (loaded slots are marked used)
    assert cache.hand == 4
    upload([12, 13, 14], [1, 1, 1, 1, 1, 1])  # all used: a whole lap clears every flag, then 4, 5, 0 go
    np.testing.assert_array_equal(cache.slot_page, [14, 10, 2, 11, 12, 13])
    assert cache.hand == 1
    table = cache.page_table.numpy()
    np.testing.assert_array_equal(np.flatnonzero(table >= 0), sorted([14, 10, 2, 11, 12, 13]))
    np.testing.assert_array_equal(table[[14, 10, 2, 11, 12, 13]], np.arange(6))
    np.testing.assert_array_equal(cache.arena.numpy().reshape(6, 8), source.pages[cache.slot_page])


@pytest.mark.parametrize("device", devices())
def test_pages_read_where_the_host_holds_them_and_gathered_from_a_file_land_alike(device):
    """Pages held in host memory are read by the device itself (page-locked on CUDA, where the source then
    views that memory); pages with a checksum test (a file's) are gathered, checked and copied. Over the same
    uploads and evictions both leave the same slots, table and flags; each gathered page was checked once."""
    checked = []
    held, read = _Pages(40, words=64), _Pages(40, words=64)
    read.verify = lambda ids, words: checked.extend((int(i), w.copy()) for i, w in zip(ids, words))
    caches = [PageCache(source, 9 * 64 * 4, device) for source in (held, read)]
    assert caches[0]._device_staging is None and caches[1]._device_staging is not None
    assert caches[0].nbytes < caches[1].nbytes
    if wp.get_device(device).is_cuda:
        assert held.pinned is not None and held.pages.ctypes.data == held.pinned.ptr and read.pinned is None
    rng = np.random.default_rng(5)
    for _ in range(6):
        pages = rng.choice(40, 7, replace=False)
        for cache in caches:
            absent = pages[cache.page_table.numpy()[pages] < 0]
            cache.upload(absent)
    first, second = caches
    np.testing.assert_array_equal(first.slot_page, second.slot_page)
    np.testing.assert_array_equal(first.page_table.numpy(), second.page_table.numpy())
    np.testing.assert_array_equal(first.referenced.numpy(), second.referenced.numpy())
    expected = np.arange(40 * 64, dtype=np.uint32).reshape(40, 64)[first.slot_page]
    np.testing.assert_array_equal(first.arena.numpy().reshape(9, 64), expected)
    np.testing.assert_array_equal(second.arena.numpy().reshape(9, 64), expected)
    assert len(checked) == second.stats.pages_uploaded
    assert all(np.array_equal(w, 64 * i + np.arange(64, dtype=np.uint32)) for i, w in checked)


def test_rounds_past_the_report_and_profiled_are_bit_exact():
    """A round that asks for more pages than its one read-back carries reads them all in a second one, and a
    profiled trace (the device synchronized after each part) only adds timings: the hits are the fully
    resident cache's either way, and the profile names the round's parts."""
    positions, triangles = displaced_grid(80)  # (pages enough for many rounds through 3 slots)
    paged = paged_mesh("cpu", positions, triangles, quantize=True)
    o, d = rays(positions, 4000, seed=3)
    t_full, tri_full, _, _ = cast(paged, 1 << 30, "cpu", o, d)
    mesh = DevicePagedMesh(paged, "cpu")
    cache = PageCache(paged, paged.top_bytes + 3 * PAGE_BYTES, "cpu")
    tracer = PagedTracer(mesh, cache)
    tracer.report_pages, tracer.profile = 2, {}  # (a report of two pages: most rounds ask for more)
    n = len(o)
    stats = tracer.trace(wp.array(o, dtype=wp.vec3, device="cpu"), wp.array(d, dtype=wp.vec3, device="cpu"),
                         wp.zeros(n, dtype=float, device="cpu"), wp.full(n, 1.0e30, dtype=float, device="cpu"), n)
    assert stats.rounds > 10 and stats.pages_requested > 2 * stats.rounds
    assert np.array_equal(tracer.best_t.numpy()[:n], t_full)
    assert np.array_equal(tracer.best_triangle.numpy()[:n], tri_full)
    assert set(tracer.profile) == {"trace", "upload", "clear"} and min(tracer.profile.values()) > 0.0


def test_the_four_wide_top_tree_holds_the_binary_ones_slots_two_levels_a_node():
    """``widen_top``: every page slot of the binary top tree hangs from the wide tree once, with its box; a wide
    node holds its binary node's children, a top node among them replaced by its two; the depth halves."""
    from native.ooc.top_tree import widen_top
    from native.ooc.pages import TOP_WIDTH

    rng = np.random.default_rng(5)
    count = 300  # a random binary tree: node i > 0 hangs from an earlier node's free slot
    children = np.full((count, 2), 0, np.int64)
    free = [(0, 0), (0, 1)]
    for node in range(1, count):
        parent, side = free.pop(int(rng.integers(len(free))))
        children[parent, side] = node
        free += [(node, 0), (node, 1)]
    for k, (parent, side) in enumerate(free):
        children[parent, side] = -(k + 1)  # the page slots
    lo = rng.normal(size=(count, 2, 3)).astype(np.float32)
    hi = lo + 1.0
    wide, wide_lo, wide_hi = widen_top(children.astype(np.int32), lo, hi)
    assert wide.shape[1] == TOP_WIDTH
    slots = wide < 0
    assert sorted(wide[slots]) == sorted(children[children < 0])
    leaf_box = {int(children[p, s]): lo[p, s] for p, s in free}
    for (n, c) in zip(*np.nonzero(slots)):
        np.testing.assert_array_equal(wide_lo[n, c], leaf_box[int(wide[n, c])])
        np.testing.assert_array_equal(wide_hi[n, c], leaf_box[int(wide[n, c])] + 1.0)

    def depth(kids, node, wide_tree):
        inner = [int(c) for c in kids[node] if c >= 0 and (not wide_tree or c != NO_CHILD)]
        return 1 + max((depth(kids, c, wide_tree) for c in inner), default=0)

    assert depth(wide, 0, True) == (depth(children, 0, False) + 1) // 2


def test_the_wide_top_tree_keeps_a_walk_within_the_stack_it_has():
    """Where widening would let a walk stack more than ``room`` entries the top tree stays binary; a binary tree
    already too deep is named (``SceneError``), not left to overflow mid-render."""
    from native.errors import SceneError
    from native.ooc.top_tree import widen_top

    levels = 12  # a complete binary tree: node i's children 2i + 1 and 2i + 2, page slots below the last level
    count = 2 ** levels - 1
    kids = 2 * np.arange(count)[:, None] + np.array([1, 2])
    children = np.where(kids < count, kids, -(kids - count + 1))
    lo = np.zeros((count, 2, 3), np.float32)
    hi = np.ones((count, 2, 3), np.float32)

    def deepest(wide):
        worst, stack = 0, [(0, 1)]
        while stack:
            node, held = stack.pop()
            kids = [int(c) for c in wide[node] if c != NO_CHILD]
            worst = max(worst, held + len(kids) - 1)
            stack += [(c, held + len(kids) - 1) for c in kids if c >= 0]
        return worst

    full = widen_top(children, lo, hi, room=200)[0]
    assert deepest(full) == 1 + 3 * levels // 2  # (widened everywhere: three entries a wide level)
    bounded = widen_top(children, lo, hi, room=16)[0]
    assert deepest(bounded) <= 16 and len(full) < len(bounded) < count  # widened where it had room, binary below
    assert sorted(bounded[bounded < 0]) == sorted(children[children < 0])
    assert deepest(widen_top(children, lo, hi, room=levels + 1)[0]) == levels + 1  # (binary: one a level)
    with pytest.raises(SceneError, match="traversal stack"):
        widen_top(children, lo, hi, room=levels)
