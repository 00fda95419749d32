"""MIP chains cut into fixed-size tiles: the pages the GPU cache holds for textures.

A tile is ``side`` x ``side`` RGBA half texels (64 x 64: 32 KiB), the unit a texture set larger than its budget
is paged by. A level wider or taller than a tile is cut into a grid of whole tiles (the last row and column
padded); a level that fits in one tile (the MIP tail, and small textures) is packed row-major behind the levels
before it into shared tail tiles, so a texture's ten or so smallest levels cost one tile between them, not ten.

One formula finds any texel's place, for both kinds of level: with ``s`` the level's shift,
tile = first + (y >> s) x tiles_x + (x >> s) and, within it, base + (y & (2^s - 1)) x pitch + (x & (2^s - 1)).
A tiled level has s = log2(side), pitch = side, base 0; a packed one s = PACKED_SHIFT (every y >> s is 0 and
every mask keeps the whole index), pitch = its width and base its first texel in the tail tile.

Tiles hold the chains' float16 texels unchanged, so a paged lookup returns the resident lookup's value bit for
bit. A chain bound by several scene textures is tiled once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..texture.mip_cache import MipChain
from .page_source import PageSource

TILE_SIDE = 64  # texels along a tile's side: 64 x 64 x 8 bytes = 32 KiB a tile
PACKED_SHIFT = 30  # a packed level's shift: no level index reaches 2^30
TEXEL_WORDS = 2  # 32-bit words a texel (four float16 channels)


@dataclass
class TiledTextures(PageSource):
    """The tiles (host pages) and, per level of every chain, where its texels are; per scene texture, its
    levels (``first_level``, ``level_count``)."""

    pages: np.ndarray  # uint32 [tiles, side * side * TEXEL_WORDS]
    side: int
    level_tile_first: np.ndarray  # int32, per level
    level_tiles_x: np.ndarray
    level_shift: np.ndarray
    level_pitch: np.ndarray
    level_base: np.ndarray
    level_width: np.ndarray
    level_height: np.ndarray
    first_level: np.ndarray  # int32, per scene texture
    level_count: np.ndarray
    top_bytes: int = 0  # nothing besides the tiles stays resident (the level tables are a few bytes a level)
    verify: object = None

    @property
    def tile_bytes(self) -> int:
        return self.page_words * 4

    @property
    def nbytes(self) -> int:
        return int(self.pages.nbytes)


def tile_textures(chains: list[MipChain], side: int = TILE_SIDE) -> TiledTextures:
    """Every level of ``chains`` (one per scene texture) cut into tiles of ``side`` (a power of two)."""
    if side < 2 or side & (side - 1):
        raise ValueError(f"a texture tile's side must be a power of two, not {side}")
    tile_texels = side * side
    shift = side.bit_length() - 1
    rows = {name: [] for name in ("first", "tiles_x", "shift", "pitch", "base", "width", "height")}
    placed: list[tuple[np.ndarray, int, int, int, int]] = []  # (level, first tile, tiles_x, tiles_y, base)
    chain_first: dict[int, int] = {}
    first_level, level_count = [], []
    tiles = 0
    tail_tile, tail_used = -1, tile_texels  # the tail tile being filled, and its texels used
    for chain in chains:
        if id(chain) in chain_first:
            first_level.append(chain_first[id(chain)])
            level_count.append(len(chain.levels))
            continue
        chain_first[id(chain)] = len(rows["first"])
        first_level.append(len(rows["first"]))
        level_count.append(len(chain.levels))
        for level in chain.levels:
            h, w = int(level.shape[0]), int(level.shape[1])
            if w <= side and h <= side:
                if tail_used + w * h > tile_texels:
                    tail_tile, tail_used, tiles = tiles, 0, tiles + 1
                row = (tail_tile, 1, PACKED_SHIFT, w, tail_used)
                placed.append((level, tail_tile, 1, 1, tail_used))
                tail_used += w * h
            else:
                tx, ty = -(-w // side), -(-h // side)
                row = (tiles, tx, shift, side, 0)
                placed.append((level, tiles, tx, ty, -1))
                tiles += tx * ty
            for name, value in zip(("first", "tiles_x", "shift", "pitch", "base"), row):
                rows[name].append(value)
            rows["width"].append(w)
            rows["height"].append(h)
    pages = np.zeros((max(tiles, 1), tile_texels * TEXEL_WORDS), np.uint32)
    halves = pages.view(np.float16).reshape(len(pages), tile_texels, 4)
    for level, first, tx, ty, base in placed:
        texels = np.ascontiguousarray(level, dtype=np.float16)
        h, w = texels.shape[:2]
        if base >= 0:  # packed: row-major from its base
            halves[first, base:base + w * h] = texels.reshape(-1, 4)
            continue
        padded = np.zeros((ty * side, tx * side, 4), np.float16)
        padded[:h, :w] = texels
        halves[first:first + tx * ty] = padded.reshape(ty, side, tx, side, 4).transpose(0, 2, 1, 3, 4).reshape(
            tx * ty, tile_texels, 4)
    as_int = lambda values: np.asarray(values or [0], np.int32)
    return TiledTextures(pages, side, as_int(rows["first"]), as_int(rows["tiles_x"]), as_int(rows["shift"]),
                         as_int(rows["pitch"]), as_int(rows["base"]), as_int(rows["width"]), as_int(rows["height"]),
                         as_int(first_level), as_int(level_count))
