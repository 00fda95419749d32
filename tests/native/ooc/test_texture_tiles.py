"""Texture tiles (ooc/texture_tiles.py) against the MIP chains they cut: every texel of every level found where
the one addressing formula says, for tiled levels (padded at the right and bottom) and packed tail levels;
tails share tiles; a chain bound twice is tiled once. And the texture cache's rounds: the lowest-keyed waiting
work's tiles are loaded first and the slots it read are never evicted for them."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from native.errors import BudgetError
from native.ooc.texture_cache import MIN_TEXTURE_SLOTS, TextureCache
from native.ooc.texture_tiles import PACKED_SHIFT, tile_textures
from native.texture.device_textures import NOT_REQUESTED, TextureBinding
from native.texture.mip_cache import MipChain


def chain(name: str, h: int, w: int, seed: int) -> MipChain:
    """A chain of random float16 levels, halving down to 1 x 1 (what maketx makes; the values need not be
    averages here)."""
    rng = np.random.default_rng(seed)
    levels = []
    while True:
        levels.append(rng.uniform(-2, 2, (h, w, 4)).astype(np.float16))
        if h == 1 and w == 1:
            return MipChain(name, levels)
        h, w = max(h // 2, 1), max(w // 2, 1)


def texel_at(tiled, level: int, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    shift = int(tiled.level_shift[level])
    mask = (1 << shift) - 1
    tile = tiled.level_tile_first[level] + (y >> shift) * tiled.level_tiles_x[level] + (x >> shift)
    index = tiled.level_base[level] + (y & mask) * tiled.level_pitch[level] + (x & mask)
    halves = tiled.pages.view(np.float16).reshape(tiled.page_count, -1, 4)
    return halves[tile, index]


@pytest.mark.parametrize("side", [4, 16])
def test_every_texel_is_where_the_formula_says(side):
    chains = [chain("wide", 37, 70, 1), chain("square", 16, 16, 2), chain("tiny", 2, 3, 3)]
    tiled = tile_textures(chains + [chains[0]], side)
    assert list(tiled.first_level) == [0, len(chains[0].levels), len(chains[0].levels) + len(chains[1].levels), 0]
    level = 0
    for c in chains:
        for texels in c.levels:
            h, w = texels.shape[:2]
            y, x = np.mgrid[0:h, 0:w]
            assert np.array_equal(texel_at(tiled, level, x.ravel(), y.ravel()), texels.reshape(-1, 4))
            packed = w <= side and h <= side
            assert (tiled.level_shift[level] == PACKED_SHIFT) == packed
            level += 1
    # the packed levels share tail tiles: fewer tail tiles than packed levels
    packed_tiles = set(tiled.level_tile_first[tiled.level_shift == PACKED_SHIFT])
    assert len(packed_tiles) < int((tiled.level_shift == PACKED_SHIFT).sum())
    grid_tiles = sum(-(-int(w) // side) * -(-int(h) // side) for w, h, s in
                     zip(tiled.level_width, tiled.level_height, tiled.level_shift) if s != PACKED_SHIFT)
    assert tiled.page_count == grid_tiles + len(packed_tiles)


def test_a_round_loads_the_lowest_key_first_and_keeps_what_it_read():
    chains = [chain("big", 256, 256, 4)]
    side = 4
    tiles_l0 = (256 // side) ** 2
    cache = TextureCache([TextureBinding(c) for c in chains], MIN_TEXTURE_SLOTS * side * side * 8, "cpu", side)
    assert cache.streaming and cache.cache.slot_count == MIN_TEXTURE_SLOTS
    cache.cache.upload(np.arange(MIN_TEXTURE_SLOTS))  # the cache full: tiles 0..255 in slots 0..255
    t = cache.textures
    # work of key 3 read slots 0..9 and asks for tiles 300..309; work of key 7 read slots 10..19 and asks for
    # tiles 400..655, listed first
    touched = np.full(MIN_TEXTURE_SLOTS, NOT_REQUESTED, np.int32)
    touched[:10], touched[10:20] = 3, 7
    t.touched.assign(touched)
    wanted = {7: np.arange(400, 400 + MIN_TEXTURE_SLOTS), 3: np.arange(300, 310)}
    requested = np.full(cache.tiled.page_count, NOT_REQUESTED, np.int32)
    order = []
    for key, tiles in wanted.items():
        requested[tiles] = key
        order += list(tiles)
    t.requested.assign(requested)
    t.requests.assign(np.concatenate([order, np.zeros(cache.tiled.page_count - len(order), int)]).astype(np.int32))
    t.request_count.assign(np.array([len(order)], np.int32))
    assert tiles_l0 > 660
    loaded = cache.serve()
    table = t.tile_slot.numpy()
    # key 3's tiles first, then key 7's in the slots key 3 did not read (key 7's reads are not kept: only the
    # lowest waiting work's are, which is what makes each round finish it or bring it closer)
    assert loaded == MIN_TEXTURE_SLOTS - 10
    assert (table[:10] == np.arange(10)).all()
    assert (table[300:310] >= 10).all() and (table[400:400 + loaded - 10] >= 10).all()
    assert (table[400 + loaded - 10:656] == -1).all()
    assert int(t.request_count.numpy()[0]) == 0 and (t.requested.numpy() == NOT_REQUESTED).all()


def test_a_texture_cache_below_its_minimum_is_refused():
    with pytest.raises(BudgetError, match="fewer than 256 tiles"):
        TextureCache([TextureBinding(chain("big", 256, 256, 5))], 100 * 4 * 4 * 8, "cpu", 4)


def test_small_texture_sets_are_whole_whatever_the_minimum():
    c = TextureCache([TextureBinding(chain("small", 8, 8, 6))], None, wp.get_device("cpu"), 4)
    assert not c.streaming and c.cache.slot_count == c.tiled.page_count == c.cache.resident
