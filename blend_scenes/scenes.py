"""Scripts that make Lantern's .blend scenes reproducibly (run inside Blender or headless bpy).

``build_cornell`` makes in Blender the exact scene of ``native.scene.procedural.cornell_box``;
``build_demo`` adds animation to it: a deforming (Wave modifier) sphere, a rotating block, a moving
light. ``python blend_scenes/scenes.py out.blend`` writes the demo scene file.
"""

from __future__ import annotations

import sys
from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from native.scene import procedural  # noqa: E402


def _principled(name: str, base_color, emission=(0.0, 0.0, 0.0), strength: float = 0.0):
    """A Principled BSDF without its specular layer: Lambert diffuse plus emission, as Lantern renders."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    bsdf = next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (*base_color, 1.0)
    bsdf.inputs["Specular IOR Level"].default_value = 0.0
    bsdf.inputs["Roughness"].default_value = 1.0
    bsdf.inputs["Emission Color"].default_value = (*emission, 1.0)
    bsdf.inputs["Emission Strength"].default_value = strength
    return mat


def _mesh_object(name: str, positions, triangles, material_indices, materials, matrix=None):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(positions.tolist(), [], triangles.tolist())
    for m in materials:
        mesh.materials.append(m)
    mesh.polygons.foreach_set("material_index", material_indices.astype(np.int32))
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    if matrix is not None:
        obj.matrix_world = Matrix(np.asarray(matrix, np.float64).tolist())
    return obj


def scatter_instances(target, instance_object):
    """A geometry-nodes modifier on ``target`` putting an instance of ``instance_object`` on every vertex."""
    tree = bpy.data.node_groups.new("scatter", "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    n_in, n_out = tree.nodes.new("NodeGroupInput"), tree.nodes.new("NodeGroupOutput")
    points = tree.nodes.new("GeometryNodeMeshToPoints")
    info = tree.nodes.new("GeometryNodeObjectInfo")
    info.inputs["Object"].default_value = instance_object
    inst = tree.nodes.new("GeometryNodeInstanceOnPoints")
    tree.links.new(n_in.outputs[0], points.inputs["Mesh"])
    tree.links.new(points.outputs["Points"], inst.inputs["Points"])
    tree.links.new(info.outputs["Geometry"], inst.inputs["Instance"])
    tree.links.new(inst.outputs["Instances"], n_out.inputs[0])
    target.modifiers.new("Scatter", "NODES").node_group = tree
    return tree


def build_cornell(width: int = 64, height: int = 64, samples: int = 16):
    """An empty file holding the Cornell box of ``procedural.cornell_box``; returns the scene."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ref = procedural.cornell_box(width, height, samples)
    scene = bpy.context.scene
    mats = []
    for m in ref.materials:
        strength = max(m.emission)
        emission = tuple(c / strength for c in m.emission) if strength > 0 else (0.0, 0.0, 0.0)
        mats.append(_principled(m.name, m.base_color, emission, strength))
    mesh_objects = {}
    for inst, mesh_id in enumerate(ref.instance_mesh):
        mesh = ref.meshes[mesh_id]
        matrix = np.eye(4)
        matrix[:3] = ref.instance_to_world[inst]
        used = sorted(set(mesh.material_indices.tolist()))
        local = np.searchsorted(used, mesh.material_indices)
        name = f"{mesh.key}.{inst}"
        if mesh.key in mesh_objects:  # instances share mesh data, as in Blender's linked duplicates
            obj = bpy.data.objects.new(name, mesh_objects[mesh.key].data)
            scene.collection.objects.link(obj)
            obj.matrix_world = Matrix(matrix.tolist())
        else:
            mesh_objects[mesh.key] = _mesh_object(name, mesh.positions, mesh.triangles, local,
                                                  [mats[i] for i in used], matrix)
    for light in ref.lights:
        kind = "POINT" if light.type.value == "point" else "SUN"
        data = bpy.data.lights.new(light.name, kind)
        strength = max(light.color)
        data.color = tuple(c / strength for c in light.color)
        data.energy = strength
        if kind == "POINT":
            data.shadow_soft_size = 0.0
        else:
            data.angle = 0.0
        obj = bpy.data.objects.new(light.name, data)
        scene.collection.objects.link(obj)
        if kind == "POINT":
            obj.location = light.position
        else:
            d = -np.asarray(light.direction, np.float64)
            obj.rotation_mode = "QUATERNION"
            from mathutils import Vector
            obj.rotation_quaternion = Vector((0, 0, 1)).rotation_difference(Vector(d.tolist()))
    cam_data = bpy.data.cameras.new("Camera")
    cam_data.lens = ref.camera.lens_mm
    cam = bpy.data.objects.new("Camera", cam_data)
    scene.collection.objects.link(cam)
    cam.matrix_world = Matrix(ref.camera.to_world.tolist())
    scene.camera = cam
    world = bpy.data.worlds.new("World")
    world.use_nodes = True
    bg = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
    bg.inputs["Color"].default_value = (*ref.world_color, 1.0)
    bg.inputs["Strength"].default_value = 1.0
    scene.world = world
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    return scene


def build_demo(frames: int = 8, width: int = 160, height: int = 160, samples: int = 16):
    """The Cornell box with animation: deforming sphere, rotating block, moving point light."""
    scene = build_cornell(width, height, samples)
    bpy.ops.mesh.primitive_uv_sphere_add(segments=48, ring_count=24, radius=0.35, location=(0.25, -0.45, 0.9))
    sphere = bpy.context.active_object
    sphere.data.materials.append(_principled("sphere", (0.2, 0.3, 0.8)))
    bpy.ops.object.shade_smooth()
    wave = sphere.modifiers.new("Wave", "WAVE")
    wave.height, wave.width, wave.speed = 0.06, 0.25, 0.05
    block = bpy.data.objects["block.2"]
    block.rotation_mode = "XYZ"
    for frame, angle in ((1, 0.3), (frames, 1.2)):
        block.rotation_euler = (0.0, 0.0, angle)
        block.keyframe_insert("rotation_euler", frame=frame)
    point = bpy.data.objects["point"]
    for frame, x in ((1, 0.5), (frames, -0.5)):
        point.location.x = x
        point.keyframe_insert("location", frame=frame)
    scene.frame_start, scene.frame_end = 1, frames
    return scene


if __name__ == "__main__":
    out = sys.argv[-1] if sys.argv[-1].endswith(".blend") else "demo.blend"
    build_demo()
    bpy.ops.wm.save_as_mainfile(filepath=str(Path(out).resolve()))
    print(f"wrote {out}")
