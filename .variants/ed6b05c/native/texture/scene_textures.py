"""A scene's textures across frames: MIP chains kept in memory by what they were made from, their tiles and
texture cache rebuilt only when the set of textures (or the cache's budget) changes, and the warnings their
images raised (once each)."""

from __future__ import annotations

import os

import numpy as np

from ..scene import SceneArrays, Texture
from ..ooc.texture_cache import TextureCache
from ..ooc.texture_tiles import TILE_SIDE, TiledTextures, tile_textures
from .device_textures import TextureBinding, Textures
from .mip_cache import MipChain, load_mip_chain


def texture_identity(t: Texture) -> tuple:
    """What makes two scene textures the same MIP chain (a file's path and modification time, or the pixels)."""
    if t.path is not None:
        try:
            stamp = os.stat(t.path).st_mtime_ns
        except OSError:
            stamp = None
        source = ("path", os.path.realpath(t.path), stamp)
    else:
        pixels = np.ascontiguousarray(t.pixels) if t.pixels is not None else np.zeros(0)
        source = ("pixels", pixels.shape, hash(pixels.tobytes()))
    return source + (t.colorspace.lower(), t.alpha_mode.lower(), t.name)


class SceneTextures:
    """``load`` reads a frame's images (MIP chains, their tiles), ``place`` puts them in a texture cache of a
    budget (ooc/texture_cache.py), kept while the textures and the budget stay."""

    def __init__(self, device, side: int = TILE_SIDE):
        self.device = device
        self.side = side  # texture tiles' side (texels)
        self._chains: dict[tuple, MipChain] = {}
        self._key: tuple | None = None
        self._bindings: list[TextureBinding] = []
        self.tiled: TiledTextures | None = None
        self.cache: TextureCache | None = None
        self.chains: list[MipChain] = []
        self.warnings: list[str] = []  # new warnings of the last load

    def load(self, scene: SceneArrays) -> None:
        ids = [texture_identity(t) for t in scene.textures]
        self.warnings = []
        chains = []
        for t, identity in zip(scene.textures, ids):
            chain = self._chains.get(identity)
            if chain is None:
                chain = load_mip_chain(t.name, t.colorspace, path=t.path, pixels=t.pixels, alpha_mode=t.alpha_mode)
                self._chains[identity] = chain
                self.warnings += chain.warnings
            chains.append(chain)
        for stale in set(self._chains) - set(ids):
            del self._chains[stale]
        key = tuple(ids) + tuple((t.interpolation, t.extension, t.unassociate) for t in scene.textures)
        key += (self.side,)
        if key != self._key or self.tiled is None:
            self._bindings = [TextureBinding(c, t.interpolation, t.extension, t.unassociate)
                              for c, t in zip(chains, scene.textures)]
            self.tiled = tile_textures(chains, self.side)
            self._drop_cache()
            self._key = key
        self.chains = chains

    @property
    def tiled_bytes(self) -> int:
        """The device memory that holds every tile (what ``place`` needs for nothing to stream); 0 without
        textures."""
        return self.tiled.nbytes if self.tiled is not None and self._bindings else 0

    def place(self, budget_bytes: int | None, fixed: bool = False) -> Textures:
        """The textures in a cache of ``budget_bytes`` (None: every tile). Kept unless it is larger than the
        budget, differs from a ``fixed`` (the user's) budget, or streams where every tile would now fit."""
        want = self.tiled_bytes if budget_bytes is None else min(int(budget_bytes), self.tiled_bytes)
        if not self._bindings:
            want = self.tiled.nbytes
        c = self.cache
        if c is None or c.budget_bytes > want or (fixed and c.budget_bytes != want) or \
                (c.streaming and want >= self.tiled_bytes):
            self._drop_cache()
            self.cache = TextureCache(self._bindings, want, self.device, tiled=self.tiled)
        return self.cache.textures

    @property
    def textures(self) -> Textures | None:
        return self.cache.textures if self.cache is not None else None

    @property
    def nbytes(self) -> int:
        return self.cache.nbytes if self.cache is not None else 0

    def _drop_cache(self) -> None:
        if self.cache is not None:
            self.cache.release()
        self.cache = None

    def release(self) -> None:
        self._drop_cache()
        self._chains.clear()
        self.chains = []
        self.tiled = None
        self._key = None
