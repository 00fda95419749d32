"""The scene's paged layer: the static meshes whose trees the GPU cache budget cannot hold beside the others,
their instances baked into world space under one tree that is cut into pages (``ooc.pages``) and traced
through a fixed-size page cache (``ooc.cache``, ``ooc.trace``).

Why baked and static: the layer's tree is built once, on the host side of the cache, and its pages only move
between host and device afterwards; a mesh that deforms or moves would need its pages rebuilt every frame, so
such meshes stay in the resident part of the budget, where the per-frame update policy serves them. A paged
mesh keeps its vertices, triangles and shading attributes resident (the shading stage reads them by instance
and triangle, as for any mesh); only its tree and leaf triangles, most of a mesh's bytes, are paged.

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
from ..ooc.pages import DEFAULT_PAGE_BYTES, build_pages
from ..ooc.trace import DevicePagedMesh, PagedTracer, PagedTraceStats
from ..scene import ChangeKind, SceneArrays

# Resident tree bytes a triangle costs (four-wide nodes, leaf corners, binary tree kept for refits): the
# pool's nbytes over its triangles, measured on the dragon and the Cornell box (HLBVH2): 150 and 170.
TREE_BYTES_PER_TRIANGLE = 170
PAGED_BYTES_PER_TRIANGLE = 64  # at most, pages of 16 to 64 KiB: 40 float, 20-30 quantized (terrains, boulders)
MIN_CACHE_PAGES = 16  # page slots a cache keeps at least: a scene that leaves fewer pages more meshes


def tree_bytes(triangles: int) -> int:
    return TREE_BYTES_PER_TRIANGLE * max(int(triangles), 1)


def minimum_cache_bytes(paged_triangles: int, page_bytes: int) -> int:
    """What the cache needs at least: its top tree and ``MIN_CACHE_PAGES`` slots. The top tree is estimated as two
    56-byte nodes for each page the mesh would take at ``PAGED_BYTES_PER_TRIANGLE``: 0.44 bytes a triangle at
    16 KiB pages, above the 0.25 measured (1M-triangle grid: 4,514 top nodes over 1,210 quantized pages, about
    3.7 a page since the packer splits treelets to fill pages)."""
    pages = PAGED_BYTES_PER_TRIANGLE * max(int(paged_triangles), 1) // page_bytes + 1
    return 2 * 56 * pages + MIN_CACHE_PAGES * page_bytes


def choose_paged(scene: SceneArrays, budget_bytes: int | None, page_bytes: int = DEFAULT_PAGE_BYTES) -> list[str]:
    """The meshes to page (module docstring). ``budget_bytes`` None: no budget, nothing paged. Raises
    BudgetError when even with every static mesh paged the resident trees leave no room for the cache."""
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
    for m in static:
        if resident + minimum_cache_bytes(paged_triangles, page_bytes) <= budget_bytes:
            break
        paged.append(m.key)
        resident -= tree_bytes(m.triangle_count)
        paged_triangles += m.triangle_count
    if resident + minimum_cache_bytes(paged_triangles, page_bytes) > budget_bytes:
        staying = [m for m in meshes if m.key not in paged]
        largest = max(staying, key=lambda m: m.triangle_count).key if staying else None
        beside = f" beside the trees of the meshes that deform or move ({resident / 2**20:.1f} MiB, the largest " \
                 f"'{largest}')" if largest else ""
        raise BudgetError(f"the GPU cache budget of {budget_bytes / 2**20:.1f} MiB cannot hold a page cache of "
                          f"{MIN_CACHE_PAGES} pages of {page_bytes // 1024} KiB{beside}: raise it to at least "
                          f"{(resident + minimum_cache_bytes(paged_triangles, page_bytes)) / 2**20:.1f} MiB")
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
        self.paged = build_pages(tree, positions, triangles, page_bytes, quantize=quantize, on_step=step)
        self.mesh = DevicePagedMesh(self.paged, self.device)
        self.cache_bytes = 0
        self.resize_cache(cache_bytes)
        self.instance_first = wp.array(np.asarray(first, np.int32), dtype=int, device=self.device)
        self.instance_id = wp.array(np.asarray(instances, np.int32), dtype=int, device=self.device)
        self.instance_count = len(instances)
        self.triangle_count = int(first[-1])
        self._capacity = 0
        self.stats = PagingStats(pages=self.paged.page_count)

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
            n = max(count, 2 * self._capacity)
            d = self.device
            self._rays = (wp.zeros(n, dtype=wp.vec3, device=d), wp.zeros(n, dtype=wp.vec3, device=d),
                          wp.zeros(n, dtype=float, device=d), wp.zeros(n, dtype=float, device=d))
            self._capacity = n
        return self._rays

    def trace(self, count: int, cancelled=None, any_hit: bool = False) -> PagedTraceStats:
        origins, directions, t_min, t_max = self._rays
        trace = self.tracer.trace(origins, directions, t_min, t_max, count, cancelled=cancelled, any_hit=any_hit)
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
    def nbytes(self) -> int:
        held = [self.mesh.top_children, self.mesh.top_lo, self.mesh.top_hi, self.instance_first, self.instance_id]
        rays = list(self._rays) if self._capacity else []
        return sum(a.capacity for a in held + rays) + self.cache.nbytes + self.tracer.nbytes

    def release(self) -> None:
        self.cache.release()
        self.mesh = self.tracer = None
        self._rays, self._capacity = None, 0


def layer_signature(scene: SceneArrays, keys: list[str]) -> tuple:
    """What a layer is built from: its meshes (unchanged since) and their instances' transforms."""
    index = {m.key: i for i, m in enumerate(scene.meshes)}
    chosen = np.isin(np.asarray(scene.instance_mesh), [index[k] for k in keys])
    return tuple(keys), np.asarray(scene.instance_to_world)[chosen].tobytes()
