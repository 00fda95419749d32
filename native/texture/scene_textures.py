"""A scene's textures across frames: MIP chains kept in memory by what they were made from, the device
struct rebuilt only when the set of textures changes, and the warnings their images raised (once each)."""

from __future__ import annotations

import os

import numpy as np

from ..scene import SceneArrays, Texture
from .device_textures import TextureBinding, Textures, build_textures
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
    def __init__(self, device):
        self.device = device
        self._chains: dict[tuple, MipChain] = {}
        self._key: tuple | None = None
        self.textures: Textures | None = None
        self.chains: list[MipChain] = []
        self.warnings: list[str] = []  # new warnings of the last update

    def update(self, scene: SceneArrays) -> Textures:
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
        if key != self._key or self.textures is None:
            self.textures = build_textures([TextureBinding(c, t.interpolation, t.extension, t.unassociate)
                                            for c, t in zip(chains, scene.textures)], self.device)
            self._key = key
        self.chains = chains
        return self.textures

    @property
    def nbytes(self) -> int:
        return self.textures.texels.capacity if self.textures is not None else 0

    def release(self) -> None:
        self._chains.clear()
        self.chains = []
        self.textures = None
        self._key = None
