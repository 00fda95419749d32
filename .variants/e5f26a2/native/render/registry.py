"""The one registry of per-scene renderers that must outlive Blender's short-lived RenderEngine objects
(Blender makes a new engine per frame of an animation unless persistent data is on).

Acquire by scene key; release when the scene is closed, the add-on unregistered or memory is needed.
"""

from __future__ import annotations

import threading
from typing import Callable, Protocol


class Releasable(Protocol):
    def release(self) -> None: ...


class RendererRegistry:
    """Per-scene sessions (a Renderer, or the add-on's session that holds one) by key."""

    def __init__(self):
        self._renderers: dict[str, Releasable] = {}
        self._lock = threading.Lock()

    def acquire(self, key: str, create: Callable[[], Releasable]) -> Releasable:
        with self._lock:
            renderer = self._renderers.get(key)
            if renderer is None:
                renderer = self._renderers[key] = create()
            return renderer

    def release(self, key: str) -> None:
        with self._lock:
            renderer = self._renderers.pop(key, None)
        if renderer is not None:
            renderer.release()

    def release_all(self) -> None:
        for key in self.keys():
            self.release(key)

    def keys(self) -> list[str]:
        with self._lock:
            return list(self._renderers)


RENDERERS = RendererRegistry()
