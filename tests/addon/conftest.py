"""Headless Blender (bpy) fixtures: the add-on registered once, an empty file per test."""

from __future__ import annotations

import pytest

bpy = pytest.importorskip("bpy")


@pytest.fixture(scope="session")
def lantern_addon():
    import addon

    addon.register()
    yield addon
    addon.unregister()


@pytest.fixture
def empty_file(lantern_addon):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield bpy.context.scene
    lantern_addon.session.release_all_sessions()


def use_lantern(scene, width=16, height=16, samples=1):
    scene.render.engine = "LANTERN"
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.lantern.samples = samples
    scene.lantern.device = "AUTO"
    return scene


def final_session(scene):
    from addon.session import session_key
    from native.render.registry import RENDERERS

    key = session_key(scene, "final")
    assert key in RENDERERS.keys(), f"no final-render session for {key}"
    return RENDERERS.acquire(key, lambda: None)


def render_frame(scene, frame: int | None = None):
    if frame is not None:
        scene.frame_set(frame)
    bpy.ops.render.render()
    return final_session(scene)


def add_camera(scene, location=(0.0, -6.0, 2.0), target=(0.0, 0.0, 0.5)):
    import numpy as np
    from mathutils import Matrix

    from native.scene.procedural import look_at

    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(cam)
    cam.matrix_world = Matrix(np.asarray(look_at(location, target)).tolist())
    scene.camera = cam
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    scene.collection.objects.link(sun)
    return cam
