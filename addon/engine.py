"""Lantern's RenderEngine: thin, delegating to export (depsgraph → arrays), the core's renderer and the
viewport module. Errors from the core are caught here, once, and reported to the user."""

from __future__ import annotations

import time

import bpy

from .core import device as core_device
from .core import errors
from . import kernels
from .export_scene import ExportMessages, export_depsgraph, render_settings
from .properties import BVH_BUILDER_NAMES, BVH_UPDATE_MODES, DEVICE_NAMES
from .session import acquire_session, release_all_sessions
from .viewport import ViewportSession


class LanternRenderEngine(bpy.types.RenderEngine):
    bl_idname = "LANTERN"
    bl_label = "Lantern"
    bl_use_preview = False  # material previews would need a render per thumbnail
    bl_use_shading_nodes_custom = False  # keep Blender's material node editor
    bl_use_postprocess = True  # compositor and sequencer run after a Lantern render

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._viewport: ViewportSession | None = None

    def __del__(self):
        viewport = getattr(self, "_viewport", None)
        if viewport is not None:
            viewport.stop()

    # -- final renders (F12, animations, headless) ---------------------------------------------------
    def render(self, depsgraph):
        scene = depsgraph.scene
        # No background module starts while this render runs; what it needs and the preparation has not loaded
        # yet it loads itself as it goes (waiting for its scene's stages if the preparation is loading them).
        kernels.hold()
        try:
            self._render_frame(depsgraph, scene)
        except errors.SceneError as e:
            self.report({"ERROR"}, f"Lantern: {e}")
            self.error_set(f"Lantern: {e}")
        except errors.BudgetError as e:  # the scene against the GPU Cache Budget the user set: say what to raise
            release_all_sessions()
            self.report({"ERROR"}, f"Lantern: {e}")
            self.error_set(f"Lantern: {e}")
        except MemoryError as e:
            release_all_sessions()
            self.report({"ERROR"}, f"Lantern: out of memory ({e}); cached scene data was released, render again")
        except Exception as e:  # the one boundary to Blender: report, never a traceback in its console
            message = f"Lantern: {type(e).__name__}: {e}"
            self.report({"ERROR"}, message)
            self.error_set(message)
        finally:
            kernels.release()  # the preparation goes on between renders

    def _render_frame(self, depsgraph, scene):
        lantern = scene.lantern
        session = acquire_session(scene, "final", DEVICE_NAMES[lantern.device], BVH_BUILDER_NAMES[lantern.bvh_builder])
        messages = ExportMessages()
        t0 = time.perf_counter()
        arrays = export_depsgraph(depsgraph, session.export_cache, render_settings(scene, lantern), messages,
                                  self.test_break)
        if arrays is None:
            return
        for text in messages.warnings:
            self.report({"WARNING"}, text)
        for text in messages.infos:
            self.report({"INFO"}, text)
        export_seconds = time.perf_counter() - t0
        renderer = session.renderer
        renderer.pool.forced_mode = BVH_UPDATE_MODES[lantern.bvh_update]
        try:
            stats = renderer.update(arrays, lambda line: self.update_stats("", line), self.test_break)
        except errors.Cancelled:  # Esc while a huge scene's pages were built: nothing half-built is kept
            return
        if not kernels.prepare(renderer, lambda line: self.update_stats("", line), self.test_break):
            return
        for text in renderer.warnings:  # images that could not be read (rendered magenta), NaN texels
            self.report({"WARNING"}, text)
        s = arrays.settings
        result = self.begin_result(0, 0, s.width, s.height)
        combined = result.layers[0].passes["Combined"]
        started = time.perf_counter()

        def on_pass(samples: int):
            combined.rect.foreach_set(renderer.image().reshape(-1))
            self.update_result(result)
            self.update_progress(samples / s.samples)
            self.update_stats("", f"Lantern | Sample {samples}/{s.samples} | {time.perf_counter() - started:.1f} s"
                                  f" | BVH {stats.modes()} | Device memory {renderer.device_bytes / 2**20:.1f} MiB"
                                  + (f" | {renderer.layer.snapshot().line()}" if renderer.layer is not None else "")
                                  + (f" | {renderer.texture_cache.snapshot().line()}"
                                     if renderer.texture_cache is not None else ""))

        report = renderer.render(on_pass, self.test_break)
        self.end_result(result, cancel=report.cancelled)
        for decision in stats.decisions:
            print(f"Lantern BVH policy, frame {scene.frame_current}: {decision.line()}", flush=True)
        print(f"Lantern frame {scene.frame_current}: {stats.triangles} triangles, {stats.modes()} meshes, "
              f"BVH {stats.bvh_seconds * 1e3:.1f} ms, export {export_seconds * 1e3:.1f} ms, "
              f"{report.samples} samples, render {report.seconds:.2f} s, device "
              f"{core_device.describe(renderer.device)}{' (cancelled)' if report.cancelled else ''}"
              + (f", {renderer.last_paging.line()}" if renderer.last_paging is not None else "")
              + (f", {renderer.last_texture_paging.line()}" if renderer.last_texture_paging is not None else ""),
              flush=True)

    # -- rendered viewport ------------------------------------------------------------------------
    def view_update(self, context, depsgraph):
        if self._viewport is None:
            self._viewport = ViewportSession(self, context.scene)
        try:
            self._viewport.update_scene(context, depsgraph)
        except Exception as e:  # boundary to Blender's UI: report, keep the viewport alive
            self.report({"ERROR"}, f"Lantern: {type(e).__name__}: {e}")

    def view_draw(self, context, depsgraph):
        if self._viewport is not None:
            self._viewport.draw(context, depsgraph)
