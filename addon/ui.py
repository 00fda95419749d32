"""Panels in the Render properties, shown while Lantern is the engine."""

from __future__ import annotations

import bpy

from . import kernels

ENGINE_ID = "LANTERN"


class LANTERN_PT_sampling(bpy.types.Panel):
    bl_label = "Sampling"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"
    COMPAT_ENGINES = {ENGINE_ID}

    @classmethod
    def poll(cls, context):
        return context.engine in cls.COMPAT_ENGINES

    def draw(self, context):
        settings = context.scene.lantern
        layout = self.layout
        layout.use_property_split = True
        layout.prop(settings, "device")
        preparing = kernels.status_line()
        if preparing:
            layout.label(text=preparing, icon="TIME")
        layout.prop(settings, "samples")
        layout.prop(settings, "preview_samples")
        layout.prop(settings, "max_bounces")
        column = layout.column(align=True)
        for name in ("diffuse_bounces", "glossy_bounces", "transmission_bounces", "transparent_bounces"):
            column.prop(settings, name)
        column = layout.column(align=True)
        column.prop(settings, "clamp_direct")
        column.prop(settings, "clamp_indirect")
        layout.prop(context.scene.render, "film_transparent")
        layout.prop(settings, "bvh_builder")
        layout.prop(settings, "viewport_bvh_builder")
        layout.prop(settings, "bvh_update")
        layout.prop(settings, "gpu_cache_budget")
        layout.prop(settings, "seed")
        layout.prop(settings, "filter_width")


def _compatible_builtin_panels():
    """Blender's own panels (dimensions, output, color management, materials, lights) that work unchanged."""
    names = ("RENDER_PT_format", "RENDER_PT_frame_range", "RENDER_PT_output", "RENDER_PT_color_management",
             "DATA_PT_light", "DATA_PT_lens", "DATA_PT_camera", "EEVEE_MATERIAL_PT_surface", "MATERIAL_PT_preview",
             "WORLD_PT_context_world", "EEVEE_WORLD_PT_surface", "DATA_PT_context_light")
    return [p for p in (getattr(bpy.types, n, None) for n in names) if p is not None and hasattr(p, "COMPAT_ENGINES")]


def register():
    bpy.utils.register_class(LANTERN_PT_sampling)
    for panel in _compatible_builtin_panels():
        panel.COMPAT_ENGINES.add(ENGINE_ID)


def unregister():
    for panel in _compatible_builtin_panels():
        panel.COMPAT_ENGINES.discard(ENGINE_ID)
    bpy.utils.unregister_class(LANTERN_PT_sampling)
