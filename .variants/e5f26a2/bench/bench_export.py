"""Export speed in headless Blender: a 1M-vertex mesh (first frame: signature + triangulation; then an
unchanged frame; then moved vertices) and 1M geometry-nodes instances of one mesh.

    python3 build.py bench --sections export
"""

from __future__ import annotations

import time

import numpy as np


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def export_row() -> dict:
    import bpy

    from addon.export_scene import ExportCache, ExportMessages, export_depsgraph
    from blend_scenes.scenes import scatter_instances
    from native.scene import RenderSettings

    rows = {}
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=999, y_subdivisions=999, size=4)
    grid = bpy.context.active_object
    cache = ExportCache()
    export = lambda: export_depsgraph(bpy.context.evaluated_depsgraph_get(), cache, RenderSettings(), ExportMessages())
    arrays, rows["mesh_first_frame_s"] = timed(export)
    rows["mesh_vertices"], rows["mesh_triangles"] = len(arrays.meshes[0].positions), arrays.meshes[0].triangle_count
    _, rows["mesh_unchanged_frame_s"] = timed(export)
    co = np.empty(len(grid.data.vertices) * 3, np.float32)
    grid.data.attributes["position"].data.foreach_get("vector", co)
    co[2::3] += 0.01
    grid.data.attributes["position"].data.foreach_set("vector", co)
    grid.data.update()
    arrays, rows["mesh_moved_frame_s"] = timed(export)
    assert arrays.meshes[0].change.value == "positions"
    slow = np.empty(len(grid.data.vertices) * 3, np.float32)
    _, rows["vertices_co_foreach_get_s"] = timed(lambda: grid.data.vertices.foreach_get("co", slow))
    _, rows["position_attribute_foreach_get_s"] = timed(
        lambda: grid.data.attributes["position"].data.foreach_get("vector", slow))

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=999, y_subdivisions=999, size=100)
    points = bpy.context.active_object
    bpy.ops.mesh.primitive_cube_add(size=0.05)
    cube = bpy.context.active_object
    cube.hide_render = True
    scatter_instances(points, cube)
    arrays, rows["instances_frame_s"] = timed(lambda: export_depsgraph(
        bpy.context.evaluated_depsgraph_get(), ExportCache(), RenderSettings(), ExportMessages()))
    rows["instances"], rows["instanced_meshes"] = len(arrays.instance_mesh), len(arrays.meshes)
    return rows


def print_export(row: dict) -> None:
    print(f"\nexport (headless bpy, this CPU): {row['mesh_vertices']:,}-vertex mesh ({row['mesh_triangles']:,} "
          f"triangles): first frame {1e3 * row['mesh_first_frame_s']:.0f} ms, unchanged "
          f"{1e3 * row['mesh_unchanged_frame_s']:.0f} ms, moved vertices {1e3 * row['mesh_moved_frame_s']:.0f} ms "
          f"(positions through the position attribute {1e3 * row['position_attribute_foreach_get_s']:.1f} ms, "
          f"vertices.co {1e3 * row['vertices_co_foreach_get_s']:.1f} ms); {row['instances']:,} instances of "
          f"{row['instanced_meshes']} meshes: {1e3 * row['instances_frame_s']:.0f} ms a frame")
