"""The scene's paged layer: the static meshes whose trees the GPU cache budget cannot hold beside the others,
their instances baked into world space under one tree that is cut into pages (``ooc.page_builder``) and traced
through a fixed-size page cache (``ooc.cache``, ``ooc.trace``).

Why baked and static: the layer's tree is built once, on the host side of the cache, and its pages only move
between host and device afterwards; a mesh that deforms or moves would need its pages rebuilt every frame, so
such meshes stay in the resident part of the budget, where the per-frame update policy serves them. A paged
mesh keeps its vertices, triangles and shading attributes resident (the shading stage reads them by instance
and triangle, as for any mesh); only its tree and leaf triangles, most of a mesh's bytes, are paged.

A mesh with one instance is renumbered in page order (``build_pages``' ``renumber``): its pages then store
no triangle ids (2.35 of the 1M boulder field's 16.92 bytes a triangle, 3.25 of the terrain's 20.19), and the
rest of the renderer reads the mesh with its triangles in that order (``renumbered``), so a hit's triangle is
the same one everywhere. The layer holds that copy of the mesh's per-triangle arrays (host memory: its
triangles, materials and corner attributes once more). A mesh with several instances keeps its order: one
order cannot be every instance's page order.

Which meshes (``choose_paged``): none while every tree fits the budget (the loop then never runs); else the
largest static meshes, as few as leave room beside the resident trees for a cache of ``MIN_CACHE_PAGES``
pages; the cache takes all the budget the resident trees leave.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import warp as wp

from ..bvh import build_triangle_bvh
from ..errors import BudgetError, Cancelled
from ..ooc.cache import PageCache
from ..ooc.page_builder import build_pages
from ..ooc.pages import DEFAULT_PAGE_BYTES
from ..ooc.trace import TRACER_RAY_BYTES, DevicePagedMesh, PagedTracer, PagedTraceStats
from ..scene import ChangeKind, MeshArrays, SceneArrays

# Resident tree bytes a triangle costs (four-wide nodes, leaf corners, binary tree kept for refits): the
# pool's nbytes over its triangles, measured on the dragon and the Cornell box (HLBVH2): 150 and 170.
TREE_BYTES_PER_TRIANGLE = 170
PAGED_BYTES_PER_TRIANGLE = 64  # at most (16 KiB pages: about 40 float, 11-13 quantized on terrains and boulders)
MIN_CACHE_PAGES = 16  # page slots a cache keeps at least: a scene that leaves fewer pages more meshes
RAY_BYTES = TRACER_RAY_BYTES + 2 * 12 + 2 * 4  # a paged trace's ray: the tracer's and the batch's (``rays``)


def tree_bytes(triangles: int) -> int:
    return TREE_BYTES_PER_TRIANGLE * max(int(triangles), 1)


def minimum_cache_bytes(paged_triangles: int, page_bytes: int, top_bytes: int | None = None) -> int:
    """What the cache needs at least: its top tree and ``MIN_CACHE_PAGES`` slots. ``top_bytes``: the top tree's
    size where its pages exist (a layer kept from an earlier frame); before, it is estimated as two 56-byte
    nodes for each page the mesh would take at ``PAGED_BYTES_PER_TRIANGLE``: 0.44 bytes a triangle at 16 KiB
    pages, above the 0.14-0.24 measured (1M and 10M field and terrain). The estimate alone would keep 2.6% of
    the 100M field's pages as the least cache, not 0.5%."""
    if top_bytes is not None:
        return int(top_bytes) + MIN_CACHE_PAGES * page_bytes
    pages = PAGED_BYTES_PER_TRIANGLE * max(int(paged_triangles), 1) // page_bytes + 1
    return 2 * 56 * pages + MIN_CACHE_PAGES * page_bytes


def choose_paged(scene: SceneArrays, budget_bytes: int | None, page_bytes: int = DEFAULT_PAGE_BYTES,
                 built: tuple[set[str], int] | None = None) -> list[str]:
    """The meshes to page (module docstring). ``budget_bytes`` None: no budget, nothing paged. ``built``: the
    meshes of a layer that is still valid and its top tree's bytes (that set's cache floor is then known, not
    estimated). Raises BudgetError when even with every static mesh paged the resident trees leave no room for
    the cache."""
    if budget_bytes is None:
        return []
    used = set(int(i) for i in np.asarray(scene.instance_mesh))
    meshes = [m for i, m in enumerate(scene.meshes) if i in used]
    total = sum(tree_bytes(m.triangle_count) for m in meshes)
    if total <= budget_bytes:
        return []
    static = sorted((m for m in meshes if m.change in (ChangeKind.ADDED, ChangeKind.UNCHANGED)),
                    key=lambda m: -m.triangle_count)
    paged, resident, paged_triangles = [], total, 0
    floor = lambda: minimum_cache_bytes(paged_triangles, page_bytes,
                                        built[1] if built is not None and set(paged) == built[0] else None)
    for m in static:
        if resident + floor() <= budget_bytes:
            break
        paged.append(m.key)
        resident -= tree_bytes(m.triangle_count)
        paged_triangles += m.triangle_count
    if resident + floor() > budget_bytes:
        staying = [m for m in meshes if m.key not in paged]
        largest = max(staying, key=lambda m: m.triangle_count).key if staying else None
        beside = f" beside the trees of the meshes that deform or move ({resident / 2**20:.1f} MiB, the largest " \
                 f"'{largest}')" if largest else ""
        raise BudgetError(f"the GPU cache budget of {budget_bytes / 2**20:.1f} MiB cannot hold a page cache of "
                          f"{MIN_CACHE_PAGES} pages of {page_bytes // 1024} KiB{beside}: raise it to at least "
                          f"{(resident + floor()) / 2**20:.1f} MiB")
    return [m.key for m in scene.meshes if m.key in paged]


@dataclass
class PagingStats:
    """What the paged layer did over one render, for render stats: the part of its pages resident at the
    end, pages uploaded per pass, and the share of page visits that found the page resident."""

    pages: int = 0
    resident_pages: int = 0
    pages_uploaded: int = 0
    bytes_uploaded: int = 0
    passes: int = 0
    rounds: int = 0
    page_visits: int = 0
    page_faults: int = 0

    @property
    def resident_fraction(self) -> float:
        return self.resident_pages / max(self.pages, 1)

    @property
    def hit_rate(self) -> float:
        return self.page_visits / max(self.page_visits + self.page_faults, 1)

    @property
    def pages_per_pass(self) -> float:
        return self.pages_uploaded / max(self.passes, 1)

    def add(self, trace: PagedTraceStats) -> None:
        self.rounds += trace.rounds
        self.page_visits += trace.page_visits
        self.page_faults += trace.page_faults

    def line(self) -> str:
        return (f"GPU cache {100 * self.resident_fraction:.0f}% of {self.pages} pages resident, "
                f"{self.pages_per_pass:.0f} pages uploaded a pass, hit rate {100 * self.hit_rate:.1f}%")


class PagedLayer:
    """The paged meshes' instances, baked, paged and cached on ``device``; ``signature`` says what they were
    built from, so a frame that leaves them unchanged keeps the layer and its resident pages."""

    def __init__(self, scene: SceneArrays, keys: list[str], cache_bytes: int, builder: str, device,
                 page_bytes: int = DEFAULT_PAGE_BYTES, quantize: bool = True, on_status=None, cancelled=None):
        """``on_status(line)`` hears each stage of the build (minutes at 100M triangles); ``cancelled()`` is
        asked between them, and when it says so the build stops with ``errors.Cancelled``."""
        triangles_paged = sum(m.triangle_count for m in scene.meshes if m.key in set(keys))

        def step(what: str) -> None:
            if cancelled is not None and cancelled():
                raise Cancelled(f"paging {', '.join(keys)} cancelled while {what}")
            if on_status is not None:
                on_status(f"Lantern | GPU cache: paging {triangles_paged:,} triangles: {what}")

        self.device = wp.get_device(device)
        self.keys = list(keys)
        self.signature = layer_signature(scene, self.keys)
        index = {m.key: i for i, m in enumerate(scene.meshes)}
        chosen = {index[k] for k in self.keys}
        step("baking the instances")
        positions, triangles, first, instances = [], [], [0], []
        instance_count = np.bincount(np.asarray(scene.instance_mesh, np.int64), minlength=len(scene.meshes))
        vertex_base = 0
        for i, mesh_index in enumerate(np.asarray(scene.instance_mesh)):
            if int(mesh_index) not in chosen:
                continue
            mesh = scene.meshes[int(mesh_index)]
            xf = np.asarray(scene.instance_to_world[i], np.float64)
            world = np.asarray(mesh.positions, np.float64) @ xf[:, :3].T + xf[:, 3]
            positions.append(world.astype(np.float32))
            triangles.append(np.asarray(mesh.triangles, np.int64) + vertex_base)
            vertex_base += len(mesh.positions)
            first.append(first[-1] + mesh.triangle_count)
            instances.append(i)
        positions = np.concatenate(positions)
        triangles = np.concatenate(triangles).astype(np.int32)
        step("building the tree")
        tree = build_triangle_bvh(wp.array(positions, dtype=wp.vec3, device=self.device),
                                  wp.array(triangles, dtype=wp.int32, device=self.device),
                                  "hlbvh2" if builder == "grid_sah" else builder).to_host()
        single = [j for j, i in enumerate(instances) if instance_count[int(scene.instance_mesh[i])] == 1]
        self.paged = build_pages(tree, positions, triangles, page_bytes, quantize=quantize, on_step=step,
                                 renumber=[(first[j], first[j + 1]) for j in single])
        del tree, positions, triangles
        step("renumbering the meshes' triangles")
        # each renumbered mesh in its new order; the first frame's copies say ADDED, so the geometry pool uploads
        # them in place of a slot it holds in another order (a layer rebuilt for moved instances)
        self._orders: dict[str, np.ndarray] = {}
        self._renumbered: dict[str, MeshArrays] = {}
        for j in single:
            mesh = scene.meshes[int(scene.instance_mesh[instances[j]])]
            self._orders[mesh.key] = self.paged.triangle_order[first[j]:first[j + 1]] - first[j]
            self._renumbered[mesh.key] = mesh.with_triangle_order(self._orders[mesh.key], ChangeKind.ADDED)
        self.paged.triangle_order = None  # (host memory: the orders hold what is needed of it)
        self.mesh = DevicePagedMesh(self.paged, self.device)
        self.cache_bytes = 0
        self.resize_cache(cache_bytes)
        self.instance_first = wp.array(np.asarray(first, np.int32), dtype=int, device=self.device)
        self.instance_id = wp.array(np.asarray(instances, np.int32), dtype=int, device=self.device)
        self.instance_count = len(instances)
        self.triangle_count = int(first[-1])
        self._capacity = 0
        self.stats = PagingStats(pages=self.paged.page_count)

    def renumbered(self, scene: SceneArrays) -> SceneArrays:
        """``scene`` with this layer's renumbered meshes in their page order: what the geometry pool, the lights
        and shading read. Called once a frame: the first call's copies are the layer's new ones (ADDED), later
        ones keep them while their mesh is unchanged."""
        if not self._orders:
            return scene
        meshes = []
        for mesh in scene.meshes:
            order = self._orders.get(mesh.key)
            if order is not None:
                copy = self._renumbered[mesh.key]
                if copy.change != ChangeKind.ADDED:  # (not the layer's first frame)
                    copy = copy if mesh.change == ChangeKind.UNCHANGED else mesh.with_triangle_order(order)
                self._renumbered[mesh.key] = dataclasses.replace(copy, change=ChangeKind.UNCHANGED)
                mesh = copy
            meshes.append(mesh)
        return dataclasses.replace(scene, meshes=meshes)

    @property
    def spawn_offset(self) -> float:
        """How far rays leaving a paged surface start off it (world units): on quantized pages the snapped copy
        they are traced against lies within half a grid step a coordinate of the true surface (step * sqrt(3)
        / 2 in all), so twice that keeps them clear of it; float pages hold the true surface (0)."""
        return float(self.paged.grid_step) * 3.0 ** 0.5 if self.paged.quantized else 0.0

    @property
    def streaming(self) -> bool:
        """Whether its cache has fewer slots than it has pages: a pass then streams pages through it."""
        return self.cache.slot_count < self.paged.page_count

    def resize_cache(self, cache_bytes: int) -> None:
        """A cache of ``cache_bytes`` (top tree and slots) in place of the current one, the pages kept."""
        if cache_bytes < self.paged.top_bytes + self.paged.page_words * 4:
            raise BudgetError(f"the GPU cache budget leaves {cache_bytes / 2**20:.2f} MiB for the paged meshes "
                              f"({', '.join(self.keys)}), less than their top tree and one page "
                              f"({(self.paged.top_bytes + self.paged.page_words * 4) / 2**20:.2f} MiB): raise it")
        if getattr(self, "cache", None) is not None:
            self.cache.release()
        self.cache = PageCache(self.paged, cache_bytes, self.device)
        self.tracer = PagedTracer(self.mesh, self.cache)
        self.cache_bytes = cache_bytes
        self._uploaded_before = self._bytes_before = 0  # the cache's upload counts when this render began

    def rays(self, count: int):
        """The layer's ray batch arrays (origins, directions, t_min, t_max), at least ``count`` long."""
        if count > self._capacity:
            n, d = count, self.device  # (grown to the batch: a render's batches grow over its first pass only)
            self._rays = (wp.zeros(n, dtype=wp.vec3, device=d), wp.zeros(n, dtype=wp.vec3, device=d),
                          wp.zeros(n, dtype=float, device=d), wp.zeros(n, dtype=float, device=d))
            self._capacity = n
        return self._rays

    def trace(self, count: int, cancelled=None, any_hit_rays: int = 0) -> PagedTraceStats:
        """The first ``count`` of its ray batch (``rays``); the first ``any_hit_rays`` of them end at any hit."""
        origins, directions, t_min, t_max = self._rays
        trace = self.tracer.trace(origins, directions, t_min, t_max, count, cancelled=cancelled,
                                  any_hit_rays=any_hit_rays)
        self.stats.add(trace)
        return trace

    def begin_pass(self) -> None:
        self.stats.passes += 1

    def snapshot(self) -> PagingStats:
        """This render's stats so far (render stats while it runs)."""
        now = dataclasses.replace(self.stats)
        now.resident_pages = self.cache.resident
        now.pages_uploaded = self.cache.stats.pages_uploaded - self._uploaded_before
        now.bytes_uploaded = self.cache.stats.bytes_uploaded - self._bytes_before
        return now

    def end_render(self) -> PagingStats:
        """This render's stats, and a fresh count for the next."""
        done = self.snapshot()
        self.stats = PagingStats(pages=self.paged.page_count)
        self._uploaded_before, self._bytes_before = self.cache.stats.pages_uploaded, self.cache.stats.bytes_uploaded
        return done

    @property
    def cache_nbytes(self) -> int:
        """What the GPU cache budget holds of it: the cache, the top tree and the instances' arrays."""
        held = [self.mesh.top_children, self.mesh.top_lo, self.mesh.top_hi, self.instance_first, self.instance_id]
        return sum(a.capacity for a in held) + self.cache.nbytes

    @property
    def nbytes(self) -> int:
        """All its device memory: ``cache_nbytes`` and the ray batch's working memory (``RAY_BYTES`` a ray), which
        the budget leaves beside it (``renderer.render_reserve_bytes``)."""
        rays = list(self._rays) if self._capacity else []
        return self.cache_nbytes + sum(a.capacity for a in rays) + self.tracer.nbytes

    def release(self) -> None:
        self.cache.release()
        self.mesh = self.tracer = None
        self._rays, self._capacity = None, 0


def layer_signature(scene: SceneArrays, keys: list[str]) -> tuple:
    """What a layer is built from: its meshes (unchanged since) and their instances' transforms."""
    index = {m.key: i for i, m in enumerate(scene.meshes)}
    chosen = np.isin(np.asarray(scene.instance_mesh), [index[k] for k in keys])
    return tuple(keys), np.asarray(scene.instance_to_world)[chosen].tobytes()
