"""The renderer: per-scene state kept across frames and viewport redraws, and progressive rendering.

Use: ``update(scene)`` with each frame's SceneArrays (per-mesh ``ChangeKind`` says what changed), then
``render(on_pass, should_stop)``; ``set_camera`` restarts accumulation for a camera move without
touching geometry. Work is cut into launches of about ``LAUNCH_TARGET_SECONDS`` so ``should_stop`` (Esc)
is checked several times a second even on the CPU backend.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable

import numpy as np
import warp as wp

from ..device import pick_device
from ..integrator.lights import LightFeatures, Lights, build_lights
from ..integrator.energy_tables import energy_tables
from ..integrator.materials import material_features, pack_closures
from ..integrator.camera_rays import CameraParams, trace_background
from ..integrator.pathtracer import PathSettings, SceneFeatures, Shading
from ..integrator.wave_state import Wave, WaveBuffers, shadow_slots
from ..integrator.wavefront import run_wave, wavefront_kernels
from ..integrator.sampling import blackman_harris_filter_table
from ..integrator.texturing import any_textures, pack_closure_textures
from ..integrator.world import World, build_world
from ..ooc.pages import DEFAULT_PAGE_BYTES
from ..ooc.texture_cache import TextureStats
from ..scene import Camera, SceneArrays, screen_window
from ..texture.device_textures import WorkQueues
from ..texture.scene_textures import SceneTextures
from .budget import scene_tree_bytes, split_budget
from .film import Film
from .geometry import GeometryPool
from .mesh_slot import FrameStats
from .paged_layer import RAY_BYTES, PagedLayer, PagingStats, choose_paged, layer_signature, tree_bytes

LAUNCH_TARGET_SECONDS = 0.08
FIRST_LAUNCH_PIXELS = 1024
# Paths in flight per launch (the wavefront's state: about 0.5 KB a path): on a GPU enough to fill an H100
# twice over; on the CPU more than a launch of LAUNCH_TARGET_SECONDS takes. Allocated once per image size.
MAX_WAVE_PATHS = {"cuda": 1 << 19, "cpu": 1 << 16}
# With a page cache smaller than its pages every launch streams its own working set through the cache again, so a
# paged render launches as few waves as this allows (cancelling is still asked between page rounds): 1024x768 in
# one launch on a GPU (about 0.4 GB of path state), 512x512 on the CPU.
PAGED_WAVE_PATHS = {"cuda": 1 << 21, "cpu": 1 << 18}
# While texture tiles stream, the opposite holds: a launch's shading points wait together on the tiles the whole
# launch reads, so a launch whose pixels read more tiles than the cache holds thrashes (an H100 at 1024x768 in two
# launches, a cache of a fifth of the view's tiles: 100 rounds, 17 times the view's tiles moved a pass, where
# this CPU's launches of 80 ms took 22 rounds and 1.2 times). Such launches shrink (halve) until each waits at
# most this many rounds, and grow back (double) while they wait on none.
TEXTURE_ROUNDS_PER_LAUNCH = 2
MIN_TEXTURE_LAUNCH_PIXELS = 4096
RESERVE_SPARE_BYTES = 512 << 20  # (render_reserve_bytes: the lights, the shading arrays, the allocator's slack)
# The camera's ray cones narrow by 1 / sqrt(samples per pixel), to at most this factor (pbrt-v4's 1/8).
CONE_SCALE_FLOOR = 0.125
DEFAULT_CAMERA = Camera(to_world=np.array([[1, 0, 0, 0], [0, 0, -1, -10], [0, 1, 0, 0], [0, 0, 0, 1]], np.float64))


def render_reserve_bytes(scene: SceneArrays) -> int:
    """Device memory an automatic budget leaves free for what a render allocates after the caches: the film, the
    wave state (at most ``PAGED_WAVE_PATHS`` paths of about 0.5 KB) and a paged trace's rays (a wave's paths
    and their shadow rays, at most one a light and two more, of ``paged_layer.RAY_BYTES``: 0.6 KB each, 4.6 GB
    at 1024x768 under 8 lights), with room to spare."""
    s = scene.settings
    paths = min(PAGED_WAVE_PATHS["cuda"], s.width * s.height)
    paged_rays = paths * (1 + len(scene.lights) + 2)
    return RESERVE_SPARE_BYTES + PAGED_WAVE_PATHS["cuda"] * 512 + 2 * s.width * s.height * 16 + \
        paged_rays * RAY_BYTES


def next_texture_launch(limit: int, count: int, rounds: int) -> int:
    """The pixels a launch may take while textures stream, after one of ``count`` pixels waited ``rounds``
    rounds under ``limit`` (TEXTURE_ROUNDS_PER_LAUNCH)."""
    if rounds > TEXTURE_ROUNDS_PER_LAUNCH:
        return max(min(count, limit) // 2, MIN_TEXTURE_LAUNCH_PIXELS)
    if rounds == 0:
        return min(2 * limit, 1 << 30)
    return limit


@dataclass
class RenderReport:
    samples: int
    seconds: float
    cancelled: bool
    launches: int


def progressive_pass_sizes(total: int) -> list[int]:
    """1, 1, 2, 4, ... samples per pass (each pass a full, viewable image), capped at 64, summing to total."""
    sizes, done, step = [], 0, 1
    while done < total:
        n = min(step, total - done, 64)
        sizes.append(n)
        done += n
        if len(sizes) > 1:
            step *= 2
    return sizes


class Renderer:
    def __init__(self, device: str | wp.Device = "auto", builder: str = "hlbvh2", cpu_threads: int | None = None):
        """``builder``: the mesh trees' BVH builder (``bvh.builders``); ``cpu_threads``: the CPU backend's
        launch threads (default one a core; a machine's farm workers share its cores)."""
        self.device = device if isinstance(device, wp.Device) else pick_device(device)
        self.pool = GeometryPool(self.device, builder)
        self.scene: SceneArrays | None = None
        self.film: Film | None = None
        self._lights: Lights | None = None
        self._light_features: LightFeatures | None = None
        self._tables = None  # energy_tables.EnergyTables on this device, loaded with the first scene
        self._textures = SceneTextures(self.device)
        self._world: World | None = None
        self.warnings: list[str] = []  # what the last update found wrong but rendered anyway (e.g. missing images)
        self._shading: Shading | None = None
        self._camera: CameraParams | None = None
        self._filter_table: wp.array | None = None
        self._filter_width: float | None = None
        self._pixels_per_launch = FIRST_LAUNCH_PIXELS
        self._texture_launch_pixels = 1 << 30  # while textures stream (TEXTURE_ROUNDS_PER_LAUNCH)
        self._cpu_workers = 1 if self.device.is_cuda else max(1, cpu_threads or os.cpu_count() or 1)
        self._workers: ThreadPoolExecutor | None = None
        self._waves: list[WaveBuffers] = []  # one per CPU worker (one on a GPU)
        self._loaded_kernels: set = set()
        self.last_stats: FrameStats | None = None
        self.layer: PagedLayer | None = None  # the static meshes traced through the GPU cache, if any
        self.page_bytes = DEFAULT_PAGE_BYTES  # the layer's page size
        self.quantize_pages = True  # the layer's positions as 16-bit offsets (ooc/pages.py; False: float)
        self.last_paging: PagingStats | None = None  # what the layer did over the last render
        self.last_texture_paging: TextureStats | None = None  # what the texture cache did, when it streams

    @property
    def texture_tile_side(self) -> int:
        """Texels along a texture tile's side (``ooc.texture_tiles``; tests make them small)."""
        return self._textures.side

    @texture_tile_side.setter
    def texture_tile_side(self, side: int) -> None:
        self._textures.side = side

    # -- scene -----------------------------------------------------------------------------------
    def update(self, scene: SceneArrays, on_status=None, cancelled=None) -> FrameStats:
        """Apply one frame. Raises SceneError (before touching device state) if the scene is invalid.
        ``on_status(line)`` and ``cancelled()``: for the paged layer's build, the one step that can take minutes
        (``errors.Cancelled`` when stopped; the renderer is then released, as after any failed update)."""
        scene.validate()
        with wp.ScopedDevice(self.device):
            try:
                budget = self.cache_budget_bytes(scene)
                self._textures.load(scene)
                tree_budget, texture_budget = split_budget(budget, scene_tree_bytes(scene), self._textures.tiled_bytes,
                                                           self._textures.tiled.tile_bytes)
                built = None if self.layer is None or self.layer.signature != layer_signature(scene, self.layer.keys) \
                    else (set(self.layer.keys), self.layer.paged.top_bytes)
                paged = choose_paged(scene, tree_budget, self.page_bytes, built)
                self._update_layer(scene, paged, tree_budget, on_status, cancelled)
                if self.layer is not None:  # (its meshes in page order from here on: paged_layer.py)
                    scene = self.layer.renumbered(scene)
                self.pool.paged_keys = set(paged)
                stats = self.pool.update(scene)
                textures = self._textures.place(texture_budget, scene.settings.gpu_cache_budget_mb > 0)
                self.pool.set_spawn_offsets({} if self.layer is None else
                                            {k: self.layer.spawn_offset for k in self.layer.keys})
            except Exception:
                self.release()  # half-updated geometry must not be rendered; the next update starts clean
                raise
            self.scene = scene
            self._lights, self._light_features = build_lights(scene, self.device)
            self.warnings = list(self._textures.warnings)
            self._world = self._make_world(scene)
            self._shading = self._make_shading(scene, textures) if self.pool.geometry is not None else None
            self.set_camera(scene.camera)
        self.last_stats = stats
        return stats

    def cache_budget_bytes(self, scene: SceneArrays) -> int | None:
        """The device-memory budget of trees and texture tiles: the scene's setting, or the GPU's free memory less
        what the render needs beside them (``render_reserve_bytes``; none on the CPU)."""
        mb = scene.settings.gpu_cache_budget_mb
        if mb > 0:
            return int(mb * 2**20)
        if self.device.is_cuda:
            held = self.pool.nbytes + (self.layer.cache_nbytes if self.layer else 0) + self._textures.nbytes
            return max(int(self.device.free_memory + held - render_reserve_bytes(scene)), 0)
        return None

    def _update_layer(self, scene: SceneArrays, paged: list[str], budget: int | None, on_status=None,
                      cancelled=None) -> None:
        """Keep the paged layer while its meshes and their instances stay as they were; else rebuild it."""
        if self.layer is not None and (not paged or self.layer.signature != layer_signature(scene, paged)):
            self.layer.release()
            self.layer = None
        if not paged:
            return
        resident = sum(tree_bytes(m.triangle_count) for m in scene.meshes if m.key not in paged)
        if self.layer is None:
            self.layer = PagedLayer(scene, paged, budget - resident, self.pool.builder, self.device, self.page_bytes,
                                    self.quantize_pages, on_status, cancelled)
        else:  # a new budget set, or free memory fallen below the cache: a new cache over the same pages
            fixed = scene.settings.gpu_cache_budget_mb > 0
            if self.layer.cache_bytes > budget - resident or (fixed and self.layer.cache_bytes != budget - resident):
                self.layer.resize_cache(budget - resident)

    def _make_world(self, scene: SceneArrays) -> World:
        m = scene.world_map
        if m is None:
            return build_world(scene.world_color, self.device)
        return build_world(m.strength, self.device, self._textures.chains[m.texture], m.texture, m.to_map)

    def _make_shading(self, scene: SceneArrays, textures) -> Shading:
        sh = Shading()
        sh.instance_to_world = self.pool.instance_to_world
        sh.triangle_material = self.pool.shading["triangle_material"]
        sh.mesh_normal_base = self.pool.shading["corner_normals_base"]
        sh.corner_normals = self.pool.shading["corner_normals"]
        sh.mesh_uv_base = self.pool.shading["corner_uvs_base"]
        sh.corner_uvs = self.pool.shading["corner_uvs"]
        sh.mesh_tangent_base = self.pool.shading["corner_tangents_base"]
        sh.corner_tangents = self.pool.shading["corner_tangents"]
        sh.textures = textures
        sh.closure_textures = pack_closure_textures(scene, self.device)
        sh.world = self._world
        colors = lambda rows: wp.array(np.asarray(rows, np.float32).reshape(-1, 3), dtype=wp.vec3, device=self.device)
        sh.base_color = colors([diffuse_albedo(m) for m in scene.materials])
        sh.emission = colors([m.total_emission for m in scene.materials])
        sh.transparency = colors([m.transparency for m in scene.materials])
        sh.closures = pack_closures(scene, self.device)
        if self._tables is None:
            self._tables = energy_tables(self.device)
        sh.tables = self._tables
        return sh

    def set_camera(self, camera: Camera | None) -> None:
        """Point the camera (None: a default one) and restart accumulation."""
        s = self.scene.settings
        window = screen_window(camera or DEFAULT_CAMERA, s.width, s.height, s.pixel_aspect)
        cam = CameraParams()
        m = np.eye(4, dtype=np.float32)
        m[:3, :] = window.camera_to_world
        cam.to_world = wp.mat44(m)
        cam.half_x, cam.half_y = window.half_x, window.half_y
        cam.center_x, cam.center_y = window.center_x, window.center_y
        cam.orthographic = int(window.orthographic)
        cam.clip_start, cam.clip_end = window.clip_start, window.clip_end
        # ray cones: a pixel's angle (perspective) or width (orthographic) at the image centre, narrowed as
        # the pixel's samples grow: they supersample the pixel themselves (pbrt-v4 scales camera ray
        # differentials so), and a full-pixel texture filter on top would blur what Cycles' converge to
        pixel = 2.0 * window.half_y / max(s.height, 1) * max(CONE_SCALE_FLOOR, 1.0 / np.sqrt(max(s.samples, 1)))
        cam.pixel_spread, cam.pixel_width = (0.0, pixel) if window.orthographic else (pixel, 0.0)
        self._camera = cam
        if self.film is None or (self.film.width, self.film.height) != (s.width, s.height):
            self.film = Film(s.width, s.height, self.device)
        else:
            self.film.reset()
        if self._filter_width != s.filter_width:
            self._filter_table = wp.array(blackman_harris_filter_table(s.filter_width), dtype=float,
                                          device=self.device)
            self._filter_width = s.filter_width

    def features(self) -> SceneFeatures:
        f = self._light_features
        smooth = any(m.corner_normals is not None for m in self.scene.meshes)
        textured = any_textures(self.scene) and any(m.corner_uvs is not None for m in self.scene.meshes)
        return SceneFeatures(f.lights, f.light_hits, f.emitters, smooth, material_features(self.scene), textured,
                             self.scene.world_map is not None)

    def _path_settings(self) -> PathSettings:
        s = self.scene.settings
        p = PathSettings()
        p.max_bounces, p.diffuse_bounces, p.glossy_bounces = s.max_bounces, s.diffuse_bounces, s.glossy_bounces
        p.transmission_bounces, p.transparent_bounces = s.transmission_bounces, s.transparent_bounces
        p.clamp_direct, p.clamp_indirect = float(s.clamp_direct), float(s.clamp_indirect)
        p.film_transparent = int(s.film_transparent)
        return p

    # -- rendering -------------------------------------------------------------------------------
    def render(self, on_pass: Callable[[int], None] | None = None,
               should_stop: Callable[[], bool] | None = None, samples: int | None = None) -> RenderReport:
        """Add ``samples`` (default: the scene's) per pixel in progressive passes."""
        total = samples if samples is not None else self.scene.settings.samples
        start = time.perf_counter()
        launches = 0
        kernels_before = len(self._loaded_kernels)
        for pass_samples in progressive_pass_sizes(total):
            if self.layer is not None:
                self.layer.begin_pass()
            cancelled, n = self._render_pass(pass_samples, should_stop)
            launches += n
            if self._textures_stream:
                self._textures.cache.end_pass()
            if cancelled:
                self._end_paging()
                return RenderReport(self.film.samples, time.perf_counter() - start, True, launches)
            self.film.samples += pass_samples
            if on_pass is not None:
                on_pass(self.film.samples)
        seconds = time.perf_counter() - start
        self._end_paging()
        s = self.scene.settings
        # The update policy's trace model follows measured speed (the whole render time: an upper bound on
        # what tracing costs, so the policy errs towards better trees), unless this render loaded a kernel
        # (a first launch compiles or loads it: that time is not tracing).
        if len(self._loaded_kernels) == kernels_before:
            self.pool.observe_render(seconds, s.width * s.height * total)
        return RenderReport(self.film.samples, seconds, False, launches)

    @property
    def _textures_stream(self) -> bool:
        return self._textures.cache is not None and self._textures.cache.streaming

    @property
    def texture_cache(self):
        """The texture cache (``ooc.texture_cache.TextureCache``) when it streams, for render stats; else None."""
        return self._textures.cache if self._textures_stream else None

    def _end_paging(self) -> None:
        self.last_paging = self.layer.end_render() if self.layer is not None else None
        self.last_texture_paging = self._textures.cache.end_render() if self._textures_stream else None

    def _render_pass(self, samples: int, should_stop: Callable[[], bool] | None) -> tuple[bool, int]:
        """One pass over every pixel; False-then-count, or True when stopped (the pass is dropped)."""
        s = self.scene.settings
        pixel_count = s.width * s.height
        if self.pool.geometry is None:
            # Nothing to intersect: every pixel sees the world (or, with a transparent film, nothing).
            seen = self.film.samples + samples
            if s.film_transparent:
                self.film.transparency.fill_(float(seen))
            elif self.scene.world_map is not None:
                return not self._background(samples, should_stop), 0
            else:
                self.film.sums.assign(np.tile(np.float32(self.scene.world_color) * seen, (pixel_count, 1)))
            return False, 0
        features = self.features()
        kernel = wavefront_kernels(features)["shade"]
        lights = self._lights
        path = self._path_settings()
        backup = (wp.clone(self.film.sums), wp.clone(self.film.transparency))
        while len(self._waves) < self._cpu_workers:
            self._waves.append(WaveBuffers(self.device))
        kind = "cuda" if self.device.is_cuda else "cpu"
        streaming = self.layer is not None and self.layer.streaming
        streams = self.layer is not None or self._textures_stream  # one launch at a time: the caches serve one
        # (the pixels split over the waves that run at once: one while a cache streams, so a pass is one launch)
        running = 1 if streams else len(self._waves)
        wave_paths = min((PAGED_WAVE_PATHS if streaming else MAX_WAVE_PATHS)[kind], -(-pixel_count // running))
        for buffers in self._waves:
            buffers.ensure(wave_paths, shadow_slots(lights, features))

        def launch(start: int, count: int, worker: int = 0) -> bool:
            wave = Wave()
            wave.width, wave.height, wave.pixel_start = s.width, s.height, start
            wave.sample_start, wave.samples, wave.seed = self.film.samples, samples, s.seed
            wave.slots, wave.cone_spread = shadow_slots(lights, features), self._camera.pixel_spread
            return run_wave(features, self._waves[worker], self.pool.geometry, self._shading, lights, self._camera,
                            self._filter_table, path, wave, count, self.film.sums, self.film.transparency,
                            self.layer, should_stop, self._textures.cache)

        first, launches = 0, 0
        while first < pixel_count:
            # A first launch loads its kernels alone.
            workers = self._cpu_workers if kernel in self._loaded_kernels and not streams else 1
            per_launch = pixel_count if streaming else self._pixels_per_launch * workers
            if self._textures_stream and not streaming:
                per_launch = min(per_launch, self._texture_launch_pixels)
            count = min(per_launch, pixel_count - first, wave_paths * workers)
            t0 = time.perf_counter()
            rounds = self._textures.cache.rounds
            if workers == 1:
                finished = launch(first, count)
            else:
                finished = self._launch_in_parallel(launch, first, count, workers)
            wp.synchronize_device(self.device)
            self._adapt_launch_size(count * samples // workers, time.perf_counter() - t0, samples)
            if self._textures_stream:
                self._texture_launch_pixels = next_texture_launch(self._texture_launch_pixels, count,
                                                                  self._textures.cache.rounds - rounds)
            self._loaded_kernels.add(kernel)
            first += count
            launches += 1
            if not finished or (should_stop is not None and should_stop()):
                self.film.sums.assign(backup[0])
                self.film.transparency.assign(backup[1])
                return True, launches
        return False, launches

    def _background(self, samples: int, should_stop) -> bool:
        """The environment map seen by every pixel (no geometry), the pixels that waited on texture tiles
        again after each round; False when stopped between rounds (the film is then as it was)."""
        s, cache = self.scene.settings, self._textures.cache
        pixel_count = s.width * s.height
        queue = wp.array(np.arange(pixel_count, dtype=np.int32), dtype=int, device=self.device)
        before = wp.clone(self.film.sums) if cache.streaming else None

        def launch(pixels, count: int, work) -> None:
            wp.launch(trace_background, dim=count, device=self.device,
                      inputs=[self._world, cache.textures, self._camera, self._filter_table, s.width, s.height,
                              self.film.samples, samples, s.seed, self.film.sums, pixels, work])

        if not cache.with_rounds(launch, queue, pixel_count, WorkQueues(pixel_count, self.device), should_stop):
            self.film.sums.assign(before)
            return False
        return True

    def _launch_in_parallel(self, launch, first: int, count: int, workers: int) -> bool:
        """Warp's CPU backend runs a launch on one core but releases the GIL while it runs: disjoint pixel
        ranges launched from a thread pool use every core (the film's pixels are disjoint too)."""
        if self._workers is None:
            self._workers = ThreadPoolExecutor(self._cpu_workers, thread_name_prefix="lantern-cpu")
        bounds = np.linspace(first, first + count, workers + 1).astype(int)
        parts = [(int(a), int(b - a)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
        futures = [self._workers.submit(launch, a, n, worker) for worker, (a, n) in enumerate(parts)]
        return all([future.result() for future in futures])

    def _adapt_launch_size(self, pixel_samples: int, seconds: float, samples: int) -> None:
        rate = pixel_samples / max(seconds, 1e-6)
        target = int(rate * LAUNCH_TARGET_SECONDS / max(samples, 1))
        self._pixels_per_launch = int(np.clip(target, 64, 1 << 24))

    def image(self) -> np.ndarray:
        """Mean radiance so far, float32 RGBA [H, W, 4], row 0 at the bottom."""
        return self.film.pixels()

    @property
    def device_bytes(self) -> int:
        return self.pool.nbytes + (self.film.nbytes if self.film else 0) + self._textures.nbytes + \
            (self._tables.data.capacity if self._tables else 0) + sum(w.nbytes for w in self._waves) + \
            (self.layer.nbytes if self.layer is not None else 0)

    def release(self) -> None:
        """Free every device buffer; the renderer can be updated again afterwards."""
        self.pool.release()
        if self.layer is not None:
            self.layer.release()
            self.layer = None
        self.last_paging = None
        self.last_texture_paging = None
        if self.film is not None:
            self.film.release()
        self.film = None
        self._lights = self._light_features = self._shading = self._camera = self._filter_table = None
        self._world = None
        self._textures.release()
        for wave in self._waves:
            wave.release()
        self._waves = []
        self._tables = None
        self._filter_width = None
        self.scene = None
        self.last_stats = None
        if self._workers is not None:
            self._workers.shutdown()
            self._workers = None


def diffuse_albedo(material) -> np.ndarray:
    """The Lambertian albedo the diffuse-only kernel gives a material: its diffuse and Principled closures'
    base colors by weight (only scenes whose materials have no other lobes take that kernel)."""
    from ..scene import ClosureKind

    return sum((c.weight * np.asarray(c.base_color, np.float64) for c in material.closure_list()
                if c.kind in (ClosureKind.DIFFUSE, ClosureKind.PRINCIPLED)), np.zeros(3))
