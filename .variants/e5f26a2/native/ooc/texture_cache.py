"""The scene's textures through the GPU page cache: tiles (``texture_tiles``) in the slots of a ``PageCache``, the
device struct that reads them (``texture.device_textures.Textures``) and the rounds that load what a stage's
work asked for.

Why rounds differ from geometry's: a ray waits on one page at a time, so any page loaded lets it take a step; a
shading point needs all its texels at once (several textures, two MIP levels, up to four tiles a bilinear
footprint), and its work is thrown away and done again while any is absent. So a round loads the tiles of the
lowest-keyed waiting work first, and evicts none of the slots that work read in the launch (``touched``): the
lowest-keyed work finishes as soon as its tiles fit in the cache together, then the next. Reads are tracked
only in the launches after a round (``Textures.track``), which run waiting work alone: tracking every read of a
first launch (eight atomics a trilinear lookup) cost an H100 a third of a pass that waited on nothing, and its
first round then protects nothing, which only delays the guarantee by a round.
``MIN_TEXTURE_SLOTS`` is far above what one shading point reads (eight tiles a trilinear lookup, a handful of
lookups), so a cache that small still makes progress.

When every tile fits the budget, all are loaded once and ``streaming`` is off: lookups keep no books and the
stages never wait.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import warp as wp

from ..errors import BudgetError
from ..kernel_options import KERNEL_OPTIONS
from ..texture.device_textures import EXTENSIONS, INTERPOLATIONS, LINEAR, NOT_REQUESTED, REPEAT, TextureBinding, \
    Textures, WorkQueues
from .cache import PageCache
from .texture_tiles import TILE_SIDE, TiledTextures, tile_textures

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

MIN_TEXTURE_SLOTS = 256  # tiles a texture cache holds at least (8 MiB of 64 x 64 tiles)


@wp.kernel
def request_keys(requests: wp.array(dtype=int), requested: wp.array(dtype=int), keys: wp.array(dtype=int)):
    keys[wp.tid()] = requested[requests[wp.tid()]]


@wp.kernel
def clear_tile_requests(requests: wp.array(dtype=int), requested: wp.array(dtype=int)):
    requested[requests[wp.tid()]] = NOT_REQUESTED


@dataclass
class TextureStats:
    """What the texture cache did over one render, for render stats and benchmarks."""

    tiles: int = 0
    resident_tiles: int = 0
    tiles_uploaded: int = 0
    bytes_uploaded: int = 0
    rounds: int = 0  # stage launches run again for work that waited on tiles
    passes: int = 0

    @property
    def resident_fraction(self) -> float:
        return self.resident_tiles / max(self.tiles, 1)

    def line(self) -> str:
        return (f"textures {100 * self.resident_fraction:.0f}% of {self.tiles} tiles resident, "
                f"{self.tiles_uploaded / max(self.passes, 1):.0f} uploaded a pass, {self.rounds} rounds")


class TextureCache:
    """``bindings``' textures in ``budget_bytes`` of device memory (None: all of them resident)."""

    def __init__(self, bindings: list[TextureBinding], budget_bytes: int | None, device, side: int = TILE_SIDE,
                 tiled: TiledTextures | None = None):
        self.device = wp.get_device(device)
        self.tiled = tiled if tiled is not None else tile_textures([b.chain for b in bindings], side)
        tile_bytes, tiles = self.tiled.tile_bytes, self.tiled.page_count
        budget = self.tiled.nbytes if budget_bytes is None or not bindings else min(int(budget_bytes),
                                                                                     self.tiled.nbytes)
        self.budget_bytes = budget  # (no textures: the one blank tile the struct needs, outside any budget)
        if budget // tile_bytes < min(MIN_TEXTURE_SLOTS, tiles):
            raise BudgetError(f"a texture cache of {budget / 2**20:.1f} MiB holds fewer than {MIN_TEXTURE_SLOTS} "
                              f"tiles of {tile_bytes // 1024} KiB: raise the GPU cache budget by at least "
                              f"{(MIN_TEXTURE_SLOTS * tile_bytes - budget) / 2**20:.1f} MiB")
        self.cache = PageCache(self.tiled, budget, self.device, storage_dtype=wp.vec4h)
        self.streaming = self.cache.slot_count < tiles
        self.textures = self._struct(bindings)
        self._stats = TextureStats(tiles)
        if not self.streaming:
            self.cache.upload(np.arange(tiles))
        self._marks = (self.cache.stats.pages_uploaded, self.cache.stats.bytes_uploaded)

    def _struct(self, bindings: list[TextureBinding]) -> Textures:
        d, tiled, cache = self.device, self.tiled, self.cache
        ints = lambda values: wp.array(np.asarray(values, np.int32).reshape(-1) if len(values) else
                                       np.zeros(1, np.int32), dtype=int, device=d)
        t = Textures()
        t.texels, t.tile_texels, t.tile_slot = cache.storage, tiled.side * tiled.side, cache.page_table
        t.level_tile_first, t.level_tiles_x = ints(tiled.level_tile_first), ints(tiled.level_tiles_x)
        t.level_shift, t.level_pitch, t.level_base = ints(tiled.level_shift), ints(tiled.level_pitch), \
            ints(tiled.level_base)
        t.level_width, t.level_height = ints(tiled.level_width), ints(tiled.level_height)
        t.first_level, t.level_count = ints(tiled.first_level), ints(tiled.level_count)
        t.interpolation = ints([INTERPOLATIONS.get(b.interpolation.lower(), LINEAR) for b in bindings])
        t.extension = ints([EXTENSIONS.get(b.extension.lower(), REPEAT) for b in bindings])
        t.associated = ints([int(b.chain.associated and b.unassociate) for b in bindings])
        t.srgb = ints([(2 if b.chain.associated else 1) if b.chain.srgb_encoded else 0 for b in bindings])
        sizes = [0.5 * np.log2(b.chain.width * b.chain.height) for b in bindings] or [0.0]
        t.log2_size = wp.array(np.asarray(sizes, np.float32), dtype=float, device=d)
        t.count = len(bindings)
        t.streaming = int(self.streaming)
        t.referenced = cache.referenced
        t.touched = wp.full(cache.slot_count, NOT_REQUESTED, dtype=int, device=d)
        t.requested = wp.full(tiled.page_count, NOT_REQUESTED, dtype=int, device=d)
        t.requests = wp.zeros(tiled.page_count, dtype=int, device=d)
        t.request_count = wp.zeros(1, dtype=int, device=d)
        t.missed = wp.zeros(1, dtype=int, device=d)  # (each stage gives its own lanes' flags: for_work)
        return t

    def with_rounds(self, launch, queue, count: int, queues: WorkQueues, cancelled=None) -> bool:
        """``launch(queue, count, work)`` (a stage over ``count`` entries of ``queue``, its ``TextureWork``), and
        while any of its work waited on tiles, a round (``serve``) and a launch over that work alone. False
        when ``cancelled()`` said so between rounds (the requests are then forgotten)."""
        rounds = 0
        while True:
            queues.retry_count.zero_()
            launch(queue, count, queues.work(rounds))
            if not self.streaming:
                return True
            count = int(queues.retry_count.numpy()[0])
            if count == 0:
                return True
            if cancelled is not None and cancelled():
                self.clear_requests()
                return False
            self.serve()
            queue, rounds = queues.retry[rounds % 2], rounds + 1

    def serve(self) -> int:
        """One round after a launch whose work waited: load the tiles it asked for, those of the lowest work
        keys first (module docstring), and clear the requests; how many tiles were loaded."""
        t, cache = self.textures, self.cache
        asked = min(int(t.request_count.numpy()[0]), self.tiled.page_count)
        if asked == 0:
            return 0
        keys = wp.empty(asked, dtype=int, device=self.device)
        wp.launch(request_keys, dim=asked, inputs=[t.requests, t.requested, keys], device=self.device)
        tiles, keys = t.requests[:asked].numpy(), keys.numpy()
        order = np.lexsort((tiles, keys))
        touched, lowest = t.touched.numpy(), keys[order[0]]
        protect = touched <= lowest
        if protect.all():  # (a first launch: work keyed below the lowest waiting one finished, reading slots too)
            protect = touched == lowest
        loaded = cache.upload(tiles[order], protect)
        wp.launch(clear_tile_requests, dim=asked, inputs=[t.requests, t.requested], device=self.device)
        t.request_count.zero_()
        t.touched.fill_(NOT_REQUESTED)  # (the next launch's reads are the next round's to protect)
        self._stats.rounds += 1
        if loaded == 0:
            raise BudgetError(f"one shading point needs more texture tiles than the cache's {cache.slot_count} "
                              f"slots hold ({int(protect.sum())} read, {asked} more asked): raise the GPU cache "
                              f"budget")
        return loaded

    def clear_requests(self) -> None:
        """Forget a launch's requests (its work was abandoned: a cancelled render)."""
        t = self.textures
        asked = min(int(t.request_count.numpy()[0]), self.tiled.page_count)
        if asked:
            wp.launch(clear_tile_requests, dim=asked, inputs=[t.requests, t.requested], device=self.device)
        t.request_count.zero_()
        t.touched.fill_(NOT_REQUESTED)

    @property
    def rounds(self) -> int:
        """Rounds served since the render began."""
        return self._stats.rounds

    def end_pass(self) -> None:
        self._stats.passes += 1

    def snapshot(self) -> TextureStats:
        """What the cache did since the render began (tiles uploaded, rounds, passes), and what is resident now
        (render stats while it runs)."""
        s = dataclasses.replace(self._stats)
        s.tiles_uploaded = self.cache.stats.pages_uploaded - self._marks[0]
        s.bytes_uploaded = self.cache.stats.bytes_uploaded - self._marks[1]
        s.resident_tiles = self.cache.resident
        return s

    def end_render(self) -> TextureStats:
        """``snapshot``, and the next render counts from here."""
        s = self.snapshot()
        self._marks = (self.cache.stats.pages_uploaded, self.cache.stats.bytes_uploaded)
        self._stats = TextureStats(self.tiled.page_count)
        return s

    @property
    def nbytes(self) -> int:
        t = self.textures
        return self.cache.nbytes + sum(a.capacity for a in (t.touched, t.requested, t.requests))

    def release(self) -> None:
        self.cache.release()
        self.textures = None


def build_textures(bindings: list[TextureBinding], device, side: int = TILE_SIDE,
                   budget_bytes: int | None = None) -> Textures:
    """``bindings``' textures, every tile resident unless ``budget_bytes`` says less (tests, tools): the struct
    a kernel reads them through (it holds every array it needs)."""
    return TextureCache(bindings, budget_bytes, device, side).textures

