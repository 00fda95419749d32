"""A scene's render session: the core renderer plus the add-on's export cache, kept in the core's
registry so frame N+1 reuses frame N's BVHs and triangulations after Blender drops its engine object."""

from __future__ import annotations

from .core import registry, renderer
from .export_scene import ExportCache


class SceneSession:
    def __init__(self, device: str):
        self.device_name = device
        self.renderer = renderer.Renderer(device)
        self.export_cache = ExportCache()

    def release(self) -> None:
        self.renderer.release()
        self.export_cache = ExportCache()


def session_key(scene, purpose: str) -> str:
    import bpy

    return f"{bpy.data.filepath}::{scene.name_full}::{purpose}"


def acquire_session(scene, purpose: str, device: str) -> SceneSession:
    key = session_key(scene, purpose)
    session = registry.RENDERERS.acquire(key, lambda: SceneSession(device))
    if session.device_name != device:
        registry.RENDERERS.release(key)
        session = registry.RENDERERS.acquire(key, lambda: SceneSession(device))
    return session


def release_all_sessions() -> None:
    registry.RENDERERS.release_all()
