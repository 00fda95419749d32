"""Rendered viewport shading: progressive passes on a worker thread, drawn with the ``gpu`` module
through Blender's display-space shader. A camera or scene change stops the worker (it checks between
launches of ~0.1 s), restarts accumulation and starts it again, so Blender's UI never waits on a frame."""

from __future__ import annotations

import threading
import weakref

import numpy as np

from . import kernels
from .core import scene as S
from .export_scene import ExportMessages, changed_mesh_keys, export_depsgraph, render_settings
from .properties import BVH_BUILDER_NAMES, DEVICE_NAMES
from .session import acquire_session

UNLIMITED_VIEWPORT_SAMPLES = 1 << 20


def viewport_camera(region_data, space) -> "S.Camera":
    """A Camera reproducing the viewport's projection (perspective or orthographic, with its offset)."""
    view_to_world = np.array(region_data.view_matrix.inverted(), np.float64)
    p = np.array(region_data.window_matrix, np.float64)
    half_x, half_y = 1.0 / p[0, 0], 1.0 / p[1, 1]
    common = dict(to_world=view_to_world, sensor_fit=S.SensorFit.HORIZONTAL, clip_start=float(space.clip_start),
                  clip_end=float(space.clip_end))
    if region_data.is_perspective:
        return S.Camera(type=S.CameraType.PERSPECTIVE, lens_mm=50.0, sensor_width_mm=100.0 * half_x,
                        shift_x=0.5 * p[0, 2], shift_y=0.5 * p[1, 2] * half_y / half_x, **common)
    return S.Camera(type=S.CameraType.ORTHOGRAPHIC, ortho_scale=2.0 * half_x, shift_x=-0.5 * p[0, 3],
                    shift_y=-0.5 * p[1, 3] * half_y / half_x, **common)


class ViewportSession:
    def __init__(self, engine, scene):
        self._engine = weakref.ref(engine)
        self.session = acquire_session(scene, "viewport", DEVICE_NAMES[scene.lantern.device],
                                       BVH_BUILDER_NAMES[scene.lantern.viewport_bvh_builder])
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pixels: np.ndarray | None = None
        self._view_key = None
        self._texture = None
        self._texture_size = None
        self._scene_ready = False

    def update_scene(self, context, depsgraph) -> None:
        self.stop()
        kernels.hold()  # (its BVH updates may load kernel modules: none of the preparation's beside them)
        try:
            self._update_scene(context, depsgraph)
        finally:
            kernels.release()

    def _update_scene(self, context, depsgraph) -> None:
        region = context.region
        scene = depsgraph.scene
        settings = render_settings(scene, scene.lantern, viewport=True)
        settings.width, settings.height = max(1, region.width), max(1, region.height)
        settings.samples = scene.lantern.preview_samples or UNLIMITED_VIEWPORT_SAMPLES
        messages = ExportMessages()
        # After the first export, only the meshes depsgraph.updates names are read again: moving an object
        # re-reads no mesh, editing one reads that one.
        changed = changed_mesh_keys(depsgraph) if self._scene_ready else None
        arrays = export_depsgraph(depsgraph, self.session.export_cache, settings, messages, geometry_changed=changed)
        engine = self._engine()
        for text in messages.warnings:
            if engine is not None:
                engine.report({"WARNING"}, text)
        arrays.camera = viewport_camera(context.region_data, context.space_data)
        self.session.renderer.update(arrays)
        if engine is not None:
            for text in self.session.renderer.warnings:
                engine.report({"WARNING"}, text)
        self._view_key = self._key(context)
        self._scene_ready = True
        self.start()

    @staticmethod
    def _key(context):
        rv3d = context.region_data
        return (tuple(map(tuple, rv3d.view_matrix)), tuple(map(tuple, rv3d.window_matrix)), context.region.width,
                context.region.height)

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._work, name="Lantern viewport", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self._thread = None

    def _work(self) -> None:
        renderer = self.session.renderer

        def on_pass(samples: int):
            pixels = renderer.image()
            with self._lock:
                self._pixels = pixels
            engine = self._engine()
            if engine is not None:
                engine.tag_redraw()

        kernels.hold()  # (before preparing: no background module starts in between)
        try:
            if kernels.prepare(renderer, cancelled=self._stop.is_set):  # this scene's stages, compiled first
                renderer.render(on_pass, self._stop.is_set)
        finally:
            kernels.release()

    def draw(self, context, depsgraph) -> None:
        if not self._scene_ready:
            return
        key = self._key(context)
        if key != self._view_key:
            region = context.region
            self.stop()
            r = self.session.renderer
            if (r.scene.settings.width, r.scene.settings.height) != (region.width, region.height):
                r.scene.settings.width, r.scene.settings.height = max(1, region.width), max(1, region.height)
            r.set_camera(viewport_camera(context.region_data, context.space_data))
            self._view_key = key
            with self._lock:
                self._pixels = None
            self.start()
        with self._lock:
            pixels = self._pixels
        if pixels is not None:
            self._draw_pixels(depsgraph.scene, pixels)

    def _draw_pixels(self, scene, pixels: np.ndarray) -> None:
        import gpu
        from gpu_extras.batch import batch_for_shader

        height, width = pixels.shape[:2]
        buffer = gpu.types.Buffer("FLOAT", width * height * 4, pixels.reshape(-1))
        texture = gpu.types.GPUTexture((width, height), format="RGBA16F", data=buffer)
        engine = self._engine()
        if engine is None:
            return
        gpu.state.blend_set("ALPHA_PREMULT")
        engine.bind_display_space_shader(scene)
        shader = gpu.shader.from_builtin("IMAGE")
        shader.uniform_sampler("image", texture)
        batch = batch_for_shader(shader, "TRI_FAN", {"pos": ((0, 0), (width, 0), (width, height), (0, height)),
                                                     "texCoord": ((0, 0), (1, 0), (1, 1), (0, 1))})
        batch.draw(shader)
        engine.unbind_display_space_shader()
        gpu.state.blend_set("NONE")
