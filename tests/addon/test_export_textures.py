"""Materials, lights and worlds as Blender files hold them → the scene arrays: texture bindings (glTF's node
layouts included), UVs and tangents, packed and missing images, environment maps, light conventions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from addon.export_scene import ExportCache, ExportMessages, export_depsgraph, render_settings

from .conftest import add_camera, bpy, render_frame, use_lantern


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LANTERN_TEXTURE_CACHE", str(tmp_path / "cache"))


def export(scene):
    messages = ExportMessages()
    arrays = export_depsgraph(bpy.context.evaluated_depsgraph_get(), ExportCache(),
                              render_settings(scene, scene.lantern), messages)
    return arrays, messages


def image_file(tmp_path, name="tex.png", size=8, value=(0.5, 0.25, 1.0)):
    image = bpy.data.images.new(name, size, size, alpha=True)
    image.pixels.foreach_set(np.tile(np.array([*value, 1.0], np.float32), size * size))
    image.filepath_raw = str(tmp_path / name)
    image.file_format = "PNG"
    image.save()
    return image


def gltf_like_material(image_color, image_orm, image_normal):
    """The node layout Blender's glTF importer builds: base color texture x factor through a Mix node,
    metallic-roughness through Separate Color (G: roughness, B: metallic), a tangent-space normal map."""
    mat = bpy.data.materials.new("gltf")
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = next(n for n in nodes if n.type == "BSDF_PRINCIPLED")
    color = nodes.new("ShaderNodeTexImage")
    color.image = image_color
    mix = nodes.new("ShaderNodeMix")
    mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
    mix.inputs["Factor"].default_value = 1.0
    mix.inputs[7].default_value = (0.5, 1.0, 1.0, 1.0)
    links.new(color.outputs["Color"], mix.inputs[6])
    links.new(mix.outputs[2], bsdf.inputs["Base Color"])
    links.new(color.outputs["Alpha"], bsdf.inputs["Alpha"])
    orm = nodes.new("ShaderNodeTexImage")
    orm.image = image_orm
    orm.image.colorspace_settings.name = "Non-Color"
    separate = nodes.new("ShaderNodeSeparateColor")
    links.new(orm.outputs["Color"], separate.inputs["Color"])
    links.new(separate.outputs["Green"], bsdf.inputs["Roughness"])
    links.new(separate.outputs["Blue"], bsdf.inputs["Metallic"])
    normal_tex = nodes.new("ShaderNodeTexImage")
    normal_tex.image = image_normal
    normal_tex.image.colorspace_settings.name = "Non-Color"
    normal_map = nodes.new("ShaderNodeNormalMap")
    normal_map.inputs["Strength"].default_value = 0.7
    links.new(normal_tex.outputs["Color"], normal_map.inputs["Color"])
    links.new(normal_map.outputs["Normal"], bsdf.inputs["Normal"])
    return mat


def test_gltf_node_layout_binds_every_texture(empty_file, tmp_path):
    scene = use_lantern(empty_file)
    add_camera(scene)
    bpy.ops.mesh.primitive_uv_sphere_add()
    sphere = bpy.context.active_object
    images = [image_file(tmp_path, f"{n}.png") for n in ("color", "orm", "normal")]
    sphere.data.materials.append(gltf_like_material(*images))
    arrays, messages = export(scene)
    material = next(m for m in arrays.materials if m.name == "gltf")
    textures = material.closures[0].textures
    assert set(textures) == {"base_color", "alpha", "roughness", "metallic", "normal"}, messages.warnings
    assert textures["base_color"].channel == "rgb" and textures["base_color"].scale == pytest.approx((0.5, 1, 1))
    assert textures["alpha"].channel == "a"
    assert (textures["roughness"].channel, textures["metallic"].channel) == ("g", "b")
    assert textures["roughness"].texture == textures["metallic"].texture  # one image, read once
    assert textures["normal"].scale[0] == pytest.approx(0.7)
    names = [t.name for t in arrays.textures]
    assert sorted(names) == ["color.png", "normal.png", "orm.png"]
    assert [t.colorspace for t in arrays.textures if t.name == "orm.png"] == ["Non-Color"]
    mesh = arrays.meshes[0]
    assert mesh.corner_uvs.shape == (mesh.triangle_count, 3, 2) and np.isfinite(mesh.corner_uvs).all()
    assert mesh.corner_tangents.shape == (mesh.triangle_count, 3, 4)
    assert np.allclose(np.abs(mesh.corner_tangents[..., 3]), 1.0)  # bitangent signs
    assert not messages.warnings, messages.warnings


def test_missing_image_renders_magenta_and_is_named(empty_file, tmp_path):
    scene = use_lantern(empty_file, 8, 8, 4)
    add_camera(scene, location=(0.0, -3.0, 0.0), target=(0.0, 0.0, 0.0))
    bpy.ops.mesh.primitive_plane_add(size=20.0, rotation=(math.pi / 2, 0.0, 0.0))
    mat = bpy.data.materials.new("lost")
    mat.use_nodes = True
    node = mat.node_tree.nodes.new("ShaderNodeTexImage")
    node.image = bpy.data.images.new("gone.png", 4, 4)
    node.image.source = "FILE"
    node.image.filepath_raw = str(tmp_path / "gone.png")
    emission = mat.node_tree.nodes.new("ShaderNodeEmission")
    output = next(n for n in mat.node_tree.nodes if n.type == "OUTPUT_MATERIAL")
    mat.node_tree.links.new(node.outputs["Color"], emission.inputs["Color"])
    mat.node_tree.links.new(emission.outputs[0], output.inputs["Surface"])
    bpy.context.active_object.data.materials.append(mat)
    scene.world = None
    session = render_frame(scene, 1)
    warnings = session.renderer.warnings
    assert any("'gone.png'" in w and "magenta" in w for w in warnings), warnings
    pixel = session.renderer.image()[4, 4, :3]
    assert pixel[0] > 0.5 and pixel[2] > 0.5 and pixel[1] < 0.05 * pixel[0]


def test_packed_image_is_read_from_its_bytes(empty_file, tmp_path):
    scene = use_lantern(empty_file)
    add_camera(scene)
    image = image_file(tmp_path, "packed.png", value=(0.1, 0.9, 0.2))
    image.pack()
    (tmp_path / "packed.png").unlink()  # only the packed bytes remain
    bpy.ops.mesh.primitive_plane_add()
    mat = bpy.data.materials.new("packed")
    mat.use_nodes = True
    node = mat.node_tree.nodes.new("ShaderNodeTexImage")
    node.image = image
    bsdf = next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    mat.node_tree.links.new(node.outputs["Color"], bsdf.inputs["Base Color"])
    bpy.context.active_object.data.materials.append(mat)
    arrays, _ = export(scene)
    from native.texture.mip_cache import load_mip_chain

    t = arrays.textures[0]
    chain = load_mip_chain(t.name, t.colorspace, path=t.path, pixels=t.pixels, alpha_mode=t.alpha_mode)
    assert not chain.warnings and chain.srgb_encoded  # an 8-bit sRGB PNG: level 0 kept encoded, as Cycles does
    assert np.allclose(chain.levels[0][0, 0, :3].astype(float), [0.1, 0.9, 0.2], atol=3e-3)


def test_environment_texture_and_its_rotation(empty_file, tmp_path):
    scene = use_lantern(empty_file)
    add_camera(scene)
    world = bpy.data.worlds.new("sky")
    world.use_nodes = True
    nodes, links = world.node_tree.nodes, world.node_tree.links
    environment = nodes.new("ShaderNodeTexEnvironment")
    environment.image = image_file(tmp_path, "sky.png")
    mapping = nodes.new("ShaderNodeMapping")
    mapping.inputs["Rotation"].default_value = (0.0, 0.0, math.radians(90.0))
    links.new(mapping.outputs["Vector"], environment.inputs["Vector"])
    background = next(n for n in nodes if n.type == "BACKGROUND")
    background.inputs["Strength"].default_value = 2.5
    links.new(environment.outputs["Color"], background.inputs["Color"])
    scene.world = world
    arrays, messages = export(scene)
    m = arrays.world_map
    assert m is not None and arrays.textures[m.texture].name == "sky.png" and m.strength == (2.5,) * 3
    assert np.allclose(m.to_map @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-6)  # R v, R about +Z by 90 deg
    assert not messages.warnings, messages.warnings


def test_area_light_scale_stretches_its_shape(empty_file):
    scene = use_lantern(empty_file)
    add_camera(scene)
    data = bpy.data.lights.new("panel", "AREA")
    data.shape, data.size, data.energy = "SQUARE", 2.0, 100.0
    obj = bpy.data.objects.new("panel", data)
    obj.scale = (1.5, 0.5, 1.0)
    scene.collection.objects.link(obj)
    arrays, _ = export(scene)
    light = next(l for l in arrays.lights if l.name == "panel")
    assert (light.size_u, light.size_v) == pytest.approx((3.0, 1.0))
    assert light.shape.value == "rectangle" and light.direction == pytest.approx((0.0, 0.0, -1.0))
