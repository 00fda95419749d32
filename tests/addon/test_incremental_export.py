"""Incremental viewport updates from ``depsgraph.updates`` (issue 23): moving an object reads no mesh and
rebuilds no tree (the top level only); editing one mesh reads that mesh alone and updates its tree alone; a
material edit reads no mesh. Headless Blender has no viewport, so the updates come from the depsgraph update
handler the viewport's ``view_update`` sees them through."""

from __future__ import annotations

import numpy as np

from .conftest import add_camera, bpy, use_lantern


def scene_with_three_objects():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    use_lantern(scene, 16, 16, 1)
    add_camera(scene)
    for i, add in enumerate((bpy.ops.mesh.primitive_cube_add, bpy.ops.mesh.primitive_uv_sphere_add,
                             bpy.ops.mesh.primitive_monkey_add)):
        add(location=(2.0 * i - 2.0, 0.0, 0.5))
    material = bpy.data.materials.new("paint")
    material.use_nodes = True
    bpy.context.active_object.data.materials.append(material)
    light = bpy.data.objects.new("lamp", bpy.data.lights.new("lamp", "POINT"))
    scene.collection.objects.link(light)
    light.location = (0.0, -3.0, 4.0)
    return scene


class Updates:
    """The changed mesh keys of each depsgraph update, as view_update would compute them."""

    def __init__(self):
        self.keys = []
        bpy.app.handlers.depsgraph_update_post.append(self)

    def __call__(self, scene, depsgraph):
        from addon.export_scene import changed_mesh_keys

        self.keys.append(changed_mesh_keys(depsgraph))

    def take(self):
        bpy.context.view_layer.update()
        merged = set()
        for keys in self.keys:
            if keys is None:
                return None
            merged |= keys
        self.keys = []
        return merged

    def close(self):
        bpy.app.handlers.depsgraph_update_post.remove(self)


def test_each_kind_of_edit_reads_and_rebuilds_only_what_it_touched(lantern_addon):
    from addon.export_scene import ExportCache, ExportMessages, export_depsgraph, render_settings
    from native.render.renderer import Renderer

    scene = scene_with_three_objects()
    updates = Updates()
    try:
        cache, renderer = ExportCache(), Renderer("cpu")

        def export(changed):
            depsgraph = bpy.context.evaluated_depsgraph_get()
            arrays = export_depsgraph(depsgraph, cache, render_settings(scene, scene.lantern), ExportMessages(),
                                      geometry_changed=changed)
            return arrays, renderer.update(arrays)

        updates.take()
        _, first = export(None)
        assert cache.read == 3 and sorted(first.built) == ["data:Cube", "data:Sphere", "data:Suzanne"]
        updates.take()  # (the first evaluation's own updates)

        bpy.data.objects["Sphere"].location.x += 0.5  # a transform: the top level only
        arrays, stats = export(updates.take())
        assert cache.read == 0 and cache.reused == 3
        assert not stats.built and not stats.refit and stats.rigid == ["data:Sphere"]
        assert np.allclose(arrays.instance_to_world[list(arrays.instance_mesh).index(1)][0, 3], 0.5)

        cube = bpy.data.objects["Cube"]
        cube.data.vertices[0].co.z += 0.25  # one mesh's geometry: that mesh alone
        cube.data.update()
        changed = updates.take()
        arrays, stats = export(changed)
        assert changed is not None and "data:Cube" in changed
        assert cache.read == 1 and cache.reused == 2
        assert stats.refit + stats.built + stats.restructured + stats.local == ["data:Cube"]

        bpy.data.materials["paint"].diffuse_color = (0.1, 0.9, 0.1, 1.0)  # a material: no mesh read
        arrays, stats = export(updates.take())
        assert cache.read == 0 and not stats.built and not stats.refit
        renderer.release()
    finally:
        updates.close()
