"""Export through headless Blender: stable connectivity, topology changes, shared instances, bad input.
Each case renders with the add-on (bpy.ops.render.render) and inspects the session it leaves."""

from __future__ import annotations

import numpy as np
import pytest

from addon.export_scene import ExportCache, ExportMessages, export_depsgraph, render_settings
from blend_scenes.scenes import scatter_instances
from native.scene import ChangeKind

from .conftest import add_camera, bpy, render_frame, use_lantern


def quad_cylinder(rings=24, segments=32, height=4.0, radius=0.5):
    """A cylinder of quads (no caps) standing on the origin."""
    z = np.linspace(0, height, rings + 1)
    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    verts = [(radius * np.cos(t), radius * np.sin(t), h) for h in z for t in a]
    faces = [(r * segments + s, r * segments + (s + 1) % segments, (r + 1) * segments + (s + 1) % segments,
              (r + 1) * segments + s) for r in range(rings) for s in range(segments)]
    mesh = bpy.data.meshes.new("Cylinder")
    mesh.from_pydata(verts, [], faces)
    obj = bpy.data.objects.new("Cylinder", mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def rig_with_two_bones(cylinder):
    arm_data = bpy.data.armatures.new("Rig")
    rig = bpy.data.objects.new("Rig", arm_data)
    bpy.context.scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    lower = arm_data.edit_bones.new("lower")
    lower.head, lower.tail = (0, 0, 0), (0, 0, 2)
    upper = arm_data.edit_bones.new("upper")
    upper.head, upper.tail = (0, 0, 2), (0, 0, 4)
    upper.parent = lower
    bpy.ops.object.mode_set(mode="OBJECT")
    z = np.array([v.co.z for v in cylinder.data.vertices])
    w_upper = np.clip((z - 1.5) / 1.0, 0, 1)
    for name, weights in (("lower", 1 - w_upper), ("upper", w_upper)):
        group = cylinder.vertex_groups.new(name=name)
        for i, w in enumerate(weights):
            if w > 0:
                group.add([i], float(w), "REPLACE")
    mod = cylinder.modifiers.new("Armature", "ARMATURE")
    mod.object = rig
    bone = rig.pose.bones["upper"]
    bone.rotation_mode = "XYZ"
    for frame, bend, twist in ((1, 0.0, 0.0), (10, 2.5, 2.0)):  # strong enough to flip some diagonals
        bone.rotation_euler = (bend, 0.0, twist)
        bone.keyframe_insert("rotation_euler", frame=frame)
    return rig


def loop_triangle_set(obj):
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mesh = obj.evaluated_get(depsgraph).data
    corners = np.empty(len(mesh.loop_triangles) * 3, np.int32)
    mesh.loop_triangles.foreach_get("vertices", corners)
    return {tuple(sorted(t)) for t in corners.reshape(-1, 3).tolist()}


def test_deformed_quads_keep_their_first_triangulation(empty_file):
    scene = use_lantern(empty_file)
    add_camera(scene)
    cylinder = quad_cylinder()
    rig_with_two_bones(cylinder)
    scene.frame_set(1)
    first = loop_triangle_set(cylinder)
    scene.frame_set(10)
    flipped = len(first - loop_triangle_set(cylinder))
    assert flipped > 0, "the deformation must make Blender flip some quad diagonals for this test to mean anything"
    session = render_frame(scene, 1)
    key = "obj:Cylinder"
    triangles_1 = session.export_cache.meshes[key].triangles.copy()
    assert key in session.renderer.last_stats.built
    session = render_frame(scene, 10)
    stats = session.renderer.last_stats
    assert stats.refit == [key] and stats.built == [], "same topology signature: refit, not rebuild"
    assert np.array_equal(session.export_cache.meshes[key].triangles, triangles_1)
    assert {tuple(sorted(t)) for t in triangles_1.tolist()} == first


def test_remesh_with_changing_vertex_count_is_new_topology(empty_file):
    scene = use_lantern(empty_file)
    add_camera(scene)
    bpy.ops.mesh.primitive_monkey_add()
    monkey = bpy.context.active_object
    remesh = monkey.modifiers.new("Remesh", "REMESH")
    remesh.mode = "VOXEL"
    for frame, size in ((1, 0.2), (2, 0.1)):
        remesh.voxel_size = size
        remesh.keyframe_insert("voxel_size", frame=frame)
    render_frame(scene, 1)
    session = render_frame(scene, 2)
    assert session.renderer.last_stats.built == ["obj:Suzanne"]
    session = render_frame(scene, 2)
    assert session.renderer.last_stats.unchanged == ["obj:Suzanne"]


def test_build_modifier_is_new_topology_every_frame(empty_file):
    scene = use_lantern(empty_file)
    add_camera(scene)
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3)
    sphere = bpy.context.active_object
    build = sphere.modifiers.new("Build", "BUILD")
    build.frame_start, build.frame_duration = 1, 10
    counts = []
    for frame in (3, 4, 5):
        session = render_frame(scene, frame)
        counts.append(session.renderer.scene.meshes[0].triangle_count)
        assert session.renderer.last_stats.built == ["obj:Icosphere"]
    assert counts[0] < counts[1] < counts[2]


def test_linked_duplicates_share_one_mesh_and_material_index_may_be_absent(empty_file):
    scene = use_lantern(empty_file)
    add_camera(scene)
    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.active_object
    assert cube.data.attributes.get("material_index") is None
    for k in range(3):
        dup = bpy.data.objects.new(f"dup{k}", cube.data)
        scene.collection.objects.link(dup)
        dup.location = (2.5 * (k + 1), 0, 0)
    session = render_frame(scene, 1)
    arrays = session.renderer.scene
    assert len(arrays.meshes) == 1 and len(arrays.instance_mesh) == 4
    assert (arrays.meshes[0].material_indices == 0).all()


def test_geometry_nodes_instances_key_by_data(empty_file):
    scene = use_lantern(empty_file)
    add_camera(scene)
    bpy.ops.mesh.primitive_plane_add(size=4)
    plane = bpy.context.active_object
    bpy.ops.mesh.primitive_cube_add(size=0.2)
    cube = bpy.context.active_object
    cube.hide_render = True
    scatter_instances(plane, cube)
    session = render_frame(scene, 1)
    arrays = session.renderer.scene
    assert len(arrays.instance_mesh) == 4 and len(arrays.meshes) == 1


def test_nan_and_empty_meshes_are_left_out_and_named(empty_file):
    scene = use_lantern(empty_file)
    add_camera(scene)
    bpy.ops.mesh.primitive_cube_add(location=(0, 0, 0))
    bpy.ops.mesh.primitive_cube_add(location=(3, 0, 0))
    broken = bpy.context.active_object
    broken.name = "Broken"
    co = np.zeros(len(broken.data.vertices) * 3, np.float32)
    broken.data.vertices.foreach_get("co", co)
    co[4] = np.nan
    broken.data.vertices.foreach_set("co", co)
    empty_mesh = bpy.data.objects.new("Nothing", bpy.data.meshes.new("Nothing"))
    scene.collection.objects.link(empty_mesh)
    messages = ExportMessages()
    arrays = export_depsgraph(bpy.context.evaluated_depsgraph_get(), ExportCache(),
                              render_settings(scene, scene.lantern), messages)
    assert any("Object 'Broken'" in w and "not finite" in w for w in messages.warnings), messages.warnings
    assert any("Object 'Nothing'" in i for i in messages.infos), messages.infos
    assert len(arrays.meshes) == 1
    session = render_frame(scene, 1)  # the rest of the frame renders
    assert session.renderer.film.samples == 1 and np.isfinite(session.renderer.image()).all()


def test_tiny_resolution_and_no_lights(empty_file):
    scene = use_lantern(empty_file, 4, 4, 2)
    scene.render.resolution_percentage = 25  # Blender's smallest size, 4 px, at 25%: one pixel
    add_camera(scene)
    bpy.data.objects.remove(bpy.data.objects["Sun"])
    bpy.ops.mesh.primitive_cube_add()
    session = render_frame(scene, 1)
    assert session.renderer.image().shape == (1, 1, 4)


def test_no_camera_is_a_clear_blender_error(empty_file):
    use_lantern(empty_file)
    bpy.ops.mesh.primitive_cube_add()
    with pytest.raises(RuntimeError, match="camera"):
        bpy.ops.render.render()


def test_change_kinds_from_export(empty_file):
    scene = use_lantern(empty_file)
    add_camera(scene)
    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.active_object
    cache = ExportCache()

    def kinds():
        arrays = export_depsgraph(bpy.context.evaluated_depsgraph_get(), cache, render_settings(scene, scene.lantern),
                                  ExportMessages())
        return [m.change for m in arrays.meshes]

    assert kinds() == [ChangeKind.ADDED]
    assert kinds() == [ChangeKind.UNCHANGED]
    cube.location.x = 1.0  # rigid move: the mesh itself is unchanged
    assert kinds() == [ChangeKind.UNCHANGED]
    cube.data.vertices[0].co.x += 0.1
    cube.data.update()
    assert kinds() == [ChangeKind.POSITIONS]
    assert kinds() == [ChangeKind.UNCHANGED]
    # Same geometry, other shading: a face given another material slot, then the mesh shaded smooth.
    second = bpy.data.materials.new("second")
    cube.data.materials.append(bpy.data.materials.new("first"))
    cube.data.materials.append(second)
    kinds()  # the new slots, numbered
    cube.data.polygons[0].material_index = 1
    cube.data.update()
    assert kinds() == [ChangeKind.SHADING]
    assert kinds() == [ChangeKind.UNCHANGED]
    for polygon in cube.data.polygons:
        polygon.use_smooth = True
    cube.data.update()
    assert kinds() == [ChangeKind.SHADING]


def test_bulk_geometry_nodes_instances_match_the_per_instance_path(empty_file, monkeypatch):
    """Transforms read in bulk from the instancer's GeometrySet equal depsgraph.object_instances'."""
    import addon.export_scene as export_scene

    scene = use_lantern(empty_file)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=4, y_subdivisions=5, size=3)
    grid = bpy.context.active_object
    grid.rotation_euler, grid.scale, grid.location = (0.3, 0.2, 0.9), (1.0, 2.0, 0.5), (1.0, -2.0, 0.5)
    bpy.ops.mesh.primitive_monkey_add(size=0.3)
    monkey = bpy.context.active_object
    monkey.hide_render = True
    monkey.location = (50, 0, 0)  # the reference's own placement must not leak into the instances
    scatter_instances(grid, monkey)

    def export():
        return export_depsgraph(bpy.context.evaluated_depsgraph_get(), ExportCache(),
                                render_settings(scene, scene.lantern), ExportMessages())

    bulk = export()
    monkeypatch.setattr(export_scene, "bulk_instances", lambda obj: None)
    slow = export()
    def pick(arrays):  # the scattered monkeys' transforms, not the hidden source object's own one
        monkeys = np.isin(arrays.instance_mesh, [i for i, m in enumerate(arrays.meshes) if m.triangle_count == 968])
        xf = arrays.instance_to_world[monkeys]
        return np.array(sorted(xf[xf[:, 0, 3] < 40].reshape(-1, 12).tolist()))

    assert len(pick(bulk)) == 30
    assert np.allclose(pick(bulk), pick(slow), atol=1e-5)
    assert any(m.key.startswith("gn:Grid:") for m in bulk.meshes)
