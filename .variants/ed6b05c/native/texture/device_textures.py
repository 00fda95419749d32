"""The scene's textures on the device, and their filtered lookup.

All MIP levels of all textures are float16 RGBA (``mip_cache`` made them, scene-linear and premultiplied where
the image has alpha; 8-bit sRGB images sRGB-encoded, decoded after filtering as Cycles does), cut into tiles
(``ooc.texture_tiles``) that live in the slots of a page cache (``ooc.texture_cache``): a texel is read through
the tile's page table entry. When every tile fits, every tile is resident and a lookup does nothing more; when
not (``streaming``), a lookup that meets an absent tile asks for it, marks its lane ``missed`` and reads zero,
and the stage that looked it up throws that work away and does it again once the tile is loaded (the wavefront
integrator's shading and shadow stages), so the image is the resident one, bit for bit.

A lookup is trilinear: bilinear in the two MIP levels around the requested level of detail, blended. The level
of detail is ``lod_base`` (log2 of the footprint's width in UV units, from the ray cone) plus log2 of the
texture's size. Closest interpolation reads level 0 without filtering, as Blender's Closest does.

Extension follows Blender: Repeat wraps, Extend clamps to the edge texel, Clip reads transparent black
outside [0, 1], Mirror reflects at each edge.
"""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from .mip_cache import MipChain

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

REPEAT = 0
EXTEND = 1
CLIP = 2
MIRROR = 3
LINEAR = 0
CLOSEST = 1
EXTENSIONS = {"repeat": REPEAT, "extend": EXTEND, "clip": CLIP, "mirror": MIRROR}
INTERPOLATIONS = {"linear": LINEAR, "closest": CLOSEST, "cubic": LINEAR, "smart": LINEAR}
NO_FILTER_LOD = -1.0e6  # lod_base for unfiltered (level 0) lookups
NOT_REQUESTED = 2147483647  # a tile's request key when no work asked for it


@wp.struct
class Textures:
    texels: wp.array(dtype=wp.vec4h)  # the cache's slots, tile_texels each
    tile_texels: int
    tile_slot: wp.array(dtype=int)  # page table: each tile's slot, -1 while absent
    level_tile_first: wp.array(dtype=int)  # per level (ooc/texture_tiles.py: where a texel is)
    level_tiles_x: wp.array(dtype=int)
    level_shift: wp.array(dtype=int)
    level_pitch: wp.array(dtype=int)
    level_base: wp.array(dtype=int)
    level_width: wp.array(dtype=int)
    level_height: wp.array(dtype=int)
    first_level: wp.array(dtype=int)  # per texture
    level_count: wp.array(dtype=int)
    interpolation: wp.array(dtype=int)
    extension: wp.array(dtype=int)
    associated: wp.array(dtype=int)  # 1: color is premultiplied by alpha: divide it out after filtering
    srgb: wp.array(dtype=int)  # level 0 sRGB-encoded (8-bit sRGB images), to decode after filtering: 1 straight,
    # 2 premultiplied
    log2_size: wp.array(dtype=float)  # 0.5 log2(width x height) of level 0
    count: int
    streaming: int  # 1: some tiles absent; lookups keep the books below
    referenced: wp.array(dtype=int)  # per slot: CLOCK's flag (ooc/cache.py)
    touched: wp.array(dtype=int)  # per slot: the lowest work key that read it in this launch
    requested: wp.array(dtype=int)  # per tile: the lowest work key that asked for it (NOT_REQUESTED: none)
    requests: wp.array(dtype=int)  # the launch's requested tiles, each once
    request_count: wp.array(dtype=int)
    missed: wp.array(dtype=int)  # per lane: 1 when its current work met an absent tile
    lane: int  # the thread doing the current work (set by the stage for each piece of work)
    key: int  # the current work's key: a round loads the tiles of the lowest keys first
    track: int  # 1: record the slots the work reads in ``touched`` (launches after a round: see texture_cache)


@wp.struct
class TextureWork:
    """What a stage launch that looks textures up keeps for work that meets absent tiles: each lane's flag, the
    queue of work to do again after the round, and whether its reads are tracked (``Textures.track``)."""

    missed: wp.array(dtype=int)
    retry: wp.array(dtype=int)
    retry_count: wp.array(dtype=int)
    track: int


class WorkQueues:
    """The device arrays a texture-reading stage's rounds use (``ooc.texture_cache.TextureCache.with_rounds``):
    each lane's miss flag, two retry queues (a launch over one fills the other) and the count of the one filled;
    ``work(rounds)`` is the launch's ``TextureWork``."""

    def __init__(self, size: int, device):
        zeros = lambda n: wp.zeros(n, dtype=int, device=device)
        self.missed, self.retry, self.retry_count = zeros(size), (zeros(size), zeros(size)), zeros(1)

    def work(self, rounds: int) -> TextureWork:
        """A launch after ``rounds`` rounds: it fills retry queue ``rounds % 2``; its reads tracked after the
        first (``Textures.track``)."""
        w = TextureWork()
        w.missed, w.retry, w.retry_count, w.track = self.missed, self.retry[rounds % 2], self.retry_count, \
            int(rounds > 0)
        return w

    @property
    def arrays(self) -> list:
        return [self.missed, *self.retry, self.retry_count]


@dataclass
class TextureBinding:
    """How one scene texture is read (Blender's Image Texture node settings)."""

    chain: MipChain
    interpolation: str = "linear"
    extension: str = "repeat"
    unassociate: bool = True


@wp.func
def for_work(t: Textures, work: TextureWork, lane: int, key: int) -> Textures:
    """``t`` for one piece of a stage's work (a shading point, a shadow ray's hop): its lane's miss flag
    cleared, read back by ``work_missed`` after the work."""
    w = t
    w.missed = work.missed
    w.lane = lane
    w.key = key
    w.track = work.track
    if t.streaming != 0:
        work.missed[lane] = 0
    return w


@wp.func
def requeue(work: TextureWork, item: int):
    """Queue ``item`` (a path, a shadow slot, a pixel) to be done again after the round."""
    work.retry[wp.atomic_add(work.retry_count, 0, 1)] = item


@wp.func
def work_missed(t: Textures) -> bool:
    if t.streaming == 0:
        return False
    return t.missed[t.lane] != 0


@wp.func
def ask_for_tile(t: Textures, tile: int):
    """Record that the current work needs ``tile`` (listed once a launch; its key the lowest asking)."""
    if wp.atomic_min(t.requested, tile, t.key) == NOT_REQUESTED:
        k = wp.atomic_add(t.request_count, 0, 1)
        if k < t.requests.shape[0]:
            t.requests[k] = tile
    t.missed[t.lane] = 1


@wp.func
def wrap_index(i: int, n: int, mode: int) -> int:
    """The texel index ``i`` lands on in a row of ``n`` (-1: outside, for Clip)."""
    if mode == REPEAT:
        r = i % n
        return wp.where(r < 0, r + n, r)
    if mode == EXTEND:
        return wp.clamp(i, 0, n - 1)
    if mode == CLIP:
        return wp.where(i < 0 or i >= n, -1, i)
    period = 2 * n
    m = i % period
    m = wp.where(m < 0, m + period, m)
    return wp.where(m >= n, period - 1 - m, m)


@wp.func
def texel(t: Textures, level: int, x: int, y: int) -> wp.vec4:
    if x < 0 or y < 0:
        return wp.vec4(0.0)
    shift = t.level_shift[level]
    tile = t.level_tile_first[level] + (y >> shift) * t.level_tiles_x[level] + (x >> shift)
    slot = t.tile_slot[tile]
    if slot < 0:
        ask_for_tile(t, tile)
        return wp.vec4(0.0)
    if t.streaming != 0:
        if t.referenced[slot] == 0:
            t.referenced[slot] = 1
        if t.track != 0:
            wp.atomic_min(t.touched, slot, t.key)
    mask = (1 << shift) - 1
    h = t.texels[slot * t.tile_texels + t.level_base[level] + (y & mask) * t.level_pitch[level] + (x & mask)]
    return wp.vec4(float(h[0]), float(h[1]), float(h[2]), float(h[3]))


@wp.func
def bilinear(t: Textures, level: int, mode: int, u: float, v: float) -> wp.vec4:
    w = t.level_width[level]
    h = t.level_height[level]
    x = u * float(w) - 0.5
    y = (1.0 - v) * float(h) - 0.5  # rows are stored top-down; v = 1 is the image's top
    fx0 = wp.floor(x)
    fy0 = wp.floor(y)
    ax = x - fx0
    ay = y - fy0
    x0 = int(fx0)
    y0 = int(fy0)
    xa = wrap_index(x0, w, mode)
    xb = wrap_index(x0 + 1, w, mode)
    ya = wrap_index(y0, h, mode)
    yb = wrap_index(y0 + 1, h, mode)
    top = texel(t, level, xa, ya) * (1.0 - ax) + texel(t, level, xb, ya) * ax
    bottom = texel(t, level, xa, yb) * (1.0 - ax) + texel(t, level, xb, yb) * ax
    return top * (1.0 - ay) + bottom * ay


@wp.func
def closest(t: Textures, level: int, mode: int, u: float, v: float) -> wp.vec4:
    w = t.level_width[level]
    h = t.level_height[level]
    x = wrap_index(int(wp.floor(u * float(w))), w, mode)
    y = wrap_index(int(wp.floor((1.0 - v) * float(h))), h, mode)
    return texel(t, level, x, y)


@wp.func
def srgb_to_linear(c: float) -> float:
    if c <= 0.04045:
        return c / 12.92
    return wp.pow((c + 0.055) / 1.055, 2.4)


@wp.func
def decoded(c: wp.vec4, premultiplied: bool) -> wp.vec4:
    """sRGB-encoded RGBA → linear, premultiplied in and out where ``premultiplied``."""
    if not premultiplied:
        return wp.vec4(srgb_to_linear(c[0]), srgb_to_linear(c[1]), srgb_to_linear(c[2]), c[3])
    if c[3] <= 0.0:
        return wp.vec4(0.0)
    inv = 1.0 / c[3]
    return wp.vec4(srgb_to_linear(c[0] * inv) * c[3], srgb_to_linear(c[1] * inv) * c[3],
                   srgb_to_linear(c[2] * inv) * c[3], c[3])


@wp.func
def texture_lookup(t: Textures, tex: int, u: float, v: float, lod_base: float) -> wp.vec4:
    """Texture ``tex`` at (u, v), filtered for a footprint of 2^lod_base UV units; RGBA, straight alpha."""
    mode = t.extension[tex]
    first = t.first_level[tex]
    if mode == CLIP and (u < 0.0 or u > 1.0 or v < 0.0 or v > 1.0):
        return wp.vec4(0.0)
    c = wp.vec4(0.0)
    if t.interpolation[tex] == CLOSEST:
        c = closest(t, first, mode, u, v)
        if t.srgb[tex] != 0:
            c = decoded(c, t.srgb[tex] == 2)
    else:
        top = float(t.level_count[tex] - 1)
        lod = wp.clamp(lod_base + t.log2_size[tex], 0.0, top)
        l0 = wp.min(int(wp.floor(lod)), t.level_count[tex] - 1)
        blend = lod - float(l0)
        c = bilinear(t, first + l0, mode, u, v)
        if l0 == 0 and t.srgb[tex] != 0:
            c = decoded(c, t.srgb[tex] == 2)
        if blend > 0.0:
            c = c * (1.0 - blend) + bilinear(t, first + l0 + 1, mode, u, v) * blend
    if c[3] > 0.0 and c[3] != 1.0 and t.associated[tex] != 0:
        inv = 1.0 / c[3]
        c = wp.vec4(c[0] * inv, c[1] * inv, c[2] * inv, c[3])
    return c
