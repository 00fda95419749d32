"""Small .blend scenes that each isolate one shading feature, for Lantern-against-Cycles tests and benchmarks
(run inside Blender or headless bpy). Every scene is the same stage: a smooth sphere holding the feature on a
grey diffuse floor with a grey back wall, a point light, a constant grey world, a 128x128 camera; a scene may
change the stage's lights (the light scenes replace its point light). ``SCENES`` maps each name to its builder; ``build(name)`` makes one in an empty
file and returns the Blender scene. ``render_references.py`` renders converged Cycles images of them.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import bpy
from mathutils import Vector

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SIZE = 128
# Light-path limits both renderers use here (Cycles: also no clamps, no glossy filter, caustics on).
BOUNCES = {"max": 8, "diffuse": 8, "glossy": 8, "transmission": 8, "transparent": 8}


def _material(name: str):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    return mat, mat.node_tree.nodes, mat.node_tree.links


def _principled_material(name: str, **inputs):
    mat, nodes, _ = _material(name)
    bsdf = next(n for n in nodes if n.type == "BSDF_PRINCIPLED")
    for key, value in inputs.items():
        socket = bsdf.inputs[key]
        socket.default_value = (*value, 1.0) if isinstance(value, tuple) and len(value) == 3 else value
    return mat


def _shader_material(name: str, node_type: str, **inputs):
    """A material whose surface is one shader node of ``node_type`` with ``inputs``."""
    mat, nodes, links = _material(name)
    for n in [n for n in nodes if n.type != "OUTPUT_MATERIAL"]:
        nodes.remove(n)
    out = next(n for n in nodes if n.type == "OUTPUT_MATERIAL")
    shader = nodes.new(node_type)
    for key, value in inputs.items():
        if key == "distribution":
            shader.distribution = value
            continue
        socket = shader.inputs[key]
        socket.default_value = (*value, 1.0) if isinstance(value, tuple) and len(value) == 3 else value
    links.new(shader.outputs[0], out.inputs["Surface"])
    return mat


def _diffuse(name: str, color):
    return _shader_material(name, "ShaderNodeBsdfDiffuse", Color=color)


def aimed_camera(scene, location, target, lens: float = 50.0):
    """The scene's camera, at ``location`` looking (its -Z, +Y up) at ``target``."""
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    camera.data.lens = lens
    camera.location = Vector(location)
    camera.rotation_euler = (Vector(target) - camera.location).to_track_quat("-Z", "Y").to_euler()
    scene.collection.objects.link(camera)
    scene.camera = camera
    return camera


def constant_world(scene, color) -> None:
    """A world of one colour at strength 1."""
    world = bpy.data.worlds.new("world")
    world.use_nodes = True
    background = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
    background.inputs["Color"].default_value = (*color, 1.0)
    background.inputs["Strength"].default_value = 1.0
    scene.world = world


def _stage(make_material):
    """The shared stage in an empty file; the sphere wears the material ``make_material()`` makes."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    feature_material = make_material()
    scene = bpy.context.scene
    bpy.ops.mesh.primitive_plane_add(size=8.0, location=(0.0, 0.0, 0.0))
    bpy.context.active_object.data.materials.append(_diffuse("floor", (0.5, 0.5, 0.5)))
    bpy.ops.mesh.primitive_plane_add(size=8.0, location=(0.0, 2.5, 2.0), rotation=(math.pi / 2, 0.0, 0.0))
    bpy.context.active_object.data.materials.append(_diffuse("wall", (0.6, 0.6, 0.6)))
    bpy.ops.mesh.primitive_uv_sphere_add(segments=64, ring_count=32, radius=0.8, location=(0.0, 0.0, 0.8))
    sphere = bpy.context.active_object
    sphere.name = "subject"
    sphere.data.materials.append(feature_material)
    bpy.ops.object.shade_smooth()
    light = bpy.data.objects.new("point", bpy.data.lights.new("point", "POINT"))
    light.data.energy = 300.0
    light.data.shadow_soft_size = 0.0
    light.location = (2.0, -2.0, 3.0)
    scene.collection.objects.link(light)
    aimed_camera(scene, (0.0, -4.5, 1.8), (0.0, 0.0, 0.7), lens=45.0)
    constant_world(scene, (0.2, 0.2, 0.2))
    scene.render.resolution_x = scene.render.resolution_y = SIZE
    scene.render.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    return scene


def rough_metal():
    return _stage(lambda: _principled_material("rough gold", **{"Base Color": (0.95, 0.64, 0.37), "Metallic": 1.0,
                                                        "Roughness": 0.45, "Specular Tint": (1.0, 0.9, 0.8)}))


def smooth_glass():
    return _stage(lambda: _shader_material("glass", "ShaderNodeBsdfGlass", Color=(1.0, 1.0, 1.0), Roughness=0.0,
                                   IOR=1.5))


def rough_glass():
    return _stage(lambda: _principled_material("frosted", **{"Base Color": (0.9, 0.95, 1.0), "Transmission Weight": 1.0,
                                                     "Roughness": 0.3, "IOR": 1.45}))


def coat():
    return _stage(lambda: _principled_material("coated red", **{"Base Color": (0.7, 0.05, 0.05), "Roughness": 0.6,
                                                        "Coat Weight": 1.0, "Coat Roughness": 0.08,
                                                        "Coat IOR": 1.5, "Coat Tint": (0.9, 0.95, 1.0)}))


def plastic():
    return _stage(lambda: _principled_material("plastic", **{"Base Color": (0.1, 0.25, 0.7), "Roughness": 0.3,
                                                     "Specular IOR Level": 0.7, "Specular Tint": (1.0, 0.85, 0.85)}))


def glossy():
    return _stage(lambda: _shader_material("glossy", "ShaderNodeBsdfGlossy", Color=(0.8, 0.8, 0.9), Roughness=0.25))


def _mixed_material():
    mat, nodes, links = _material("mixed")
    for n in [n for n in nodes if n.type != "OUTPUT_MATERIAL"]:
        nodes.remove(n)
    out = next(n for n in nodes if n.type == "OUTPUT_MATERIAL")
    mix = nodes.new("ShaderNodeMixShader")
    mix.inputs["Fac"].default_value = 0.35
    diffuse = nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (0.1, 0.6, 0.2, 1.0)
    shiny = nodes.new("ShaderNodeBsdfGlossy")
    shiny.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    shiny.inputs["Roughness"].default_value = 0.15
    links.new(diffuse.outputs[0], mix.inputs[1])
    links.new(shiny.outputs[0], mix.inputs[2])
    links.new(mix.outputs[0], out.inputs["Surface"])
    return mat


def mix_shader():
    return _stage(_mixed_material)


def alpha():
    return _stage(lambda: _principled_material("half transparent", **{"Base Color": (0.8, 0.3, 0.1), "Roughness": 0.5,
                                                             "Alpha": 0.4}))


def emissive_mesh():
    scene = _stage(lambda: _diffuse("matte", (0.8, 0.8, 0.8)))
    bpy.data.objects["point"].data.energy = 0.0
    bpy.ops.mesh.primitive_plane_add(size=1.2, location=(-1.6, -0.6, 2.2), rotation=(0.0, math.radians(40.0), 0.0))
    panel = bpy.context.active_object
    panel.data.materials.append(_shader_material("panel", "ShaderNodeEmission", Color=(1.0, 0.85, 0.7),
                                                 Strength=12.0))
    return scene


def _light(scene, name: str, kind: str, location, target=(0.0, 0.0, 0.8), **settings):
    """A light of ``kind`` at ``location`` aimed (its -Z) at ``target``, with data ``settings``."""
    data = bpy.data.lights.new(name, kind)
    for key, value in settings.items():
        setattr(data, key, value)
    obj = bpy.data.objects.new(name, data)
    obj.location = location
    obj.rotation_euler = (Vector(target) - Vector(location)).to_track_quat("-Z", "Y").to_euler()
    scene.collection.objects.link(obj)
    return obj


def _lit_by(make_material, *lights):
    """The stage with its point light replaced by ``lights`` (``_light`` argument tuples)."""
    scene = _stage(make_material)
    bpy.data.objects.remove(bpy.data.objects["point"])
    for name, kind, location, settings in lights:
        _light(scene, name, kind, location, **settings)
    return scene


def _matte():
    return _diffuse("matte", (0.8, 0.8, 0.8))


def area_square():
    return _lit_by(_matte, ("square", "AREA", (1.8, -1.6, 2.6), dict(shape="SQUARE", size=1.0, energy=250.0)))


def area_rectangle():
    """A rectangle seen by the camera, narrowed by spread, over a glossy plastic: MIS between the two."""
    return _lit_by(lambda: _principled_material("plastic", **{"Base Color": (0.6, 0.2, 0.1), "Roughness": 0.25}),
                   ("rectangle", "AREA", (1.6, 0.6, 2.4), dict(shape="RECTANGLE", size=1.6, size_y=0.5,
                                                               energy=300.0, spread=math.radians(70.0))))


def area_disk():
    return _lit_by(_matte, ("disk", "AREA", (-1.8, -1.2, 2.4), dict(shape="DISK", size=1.2, energy=250.0,
                                                                     color=(1.0, 0.8, 0.6))))


def area_ellipse():
    """An ellipse on a non-uniformly scaled object: the scale stretches it, as in Cycles."""
    scene = _lit_by(_matte, ("ellipse", "AREA", (0.5, -2.0, 3.0), dict(shape="ELLIPSE", size=1.0, size_y=0.4,
                                                                        energy=250.0, color=(0.6, 0.8, 1.0))))
    bpy.data.objects["ellipse"].scale = (1.5, 0.8, 1.0)
    return scene


def sun_and_spot():
    return _lit_by(_matte, ("sun", "SUN", (-3.0, -1.0, 4.0), dict(angle=math.radians(12.0), energy=2.0)),
                   ("spot", "SPOT", (2.2, -1.0, 3.2), dict(spot_size=math.radians(40.0), spot_blend=0.35,
                                                            shadow_soft_size=0.15, energy=600.0,
                                                            color=(1.0, 0.7, 0.4))))


def point_radius():
    """Two point lights of radius: one with Soft Falloff (Blender's default), one a hard-edged sphere."""
    return _lit_by(_matte, ("soft", "POINT", (2.0, -2.0, 3.0), dict(shadow_soft_size=0.5, energy=250.0)),
                   ("sphere", "POINT", (-1.6, -0.8, 1.6), dict(shadow_soft_size=0.3, energy=60.0,
                                                                use_soft_falloff=False, color=(0.5, 0.7, 1.0))))


def _image_node(mat, path, colorspace: str):
    node = mat.node_tree.nodes.new("ShaderNodeTexImage")
    node.image = bpy.data.images.load(str(path))
    node.image.colorspace_settings.name = colorspace
    return node


def _bsdf(mat):
    return next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")


def checker_grazing():
    """A checkerboard floor 30 m deep seen at a grazing angle: the far squares shrink below a pixel, where
    the texture filter must converge to their average, as Cycles' supersampling does."""
    from blend_scenes import textures

    scene = _stage(lambda: _diffuse("matte", (0.8, 0.8, 0.8)))
    for name in ("Plane", "Plane.001"):
        bpy.data.objects.remove(bpy.data.objects[name])
    bpy.ops.mesh.primitive_plane_add(size=30.0, location=(0.0, 12.0, 0.0))
    floor = bpy.context.active_object
    mat = _principled_material("checker", Roughness=0.8, **{"Specular IOR Level": 0.2})
    image = _image_node(mat, textures.checker(bits=16), "sRGB")
    mat.node_tree.links.new(image.outputs["Color"], _bsdf(mat).inputs["Base Color"])
    floor.data.materials.append(mat)
    for loop_uv in floor.data.uv_layers.active.uv:
        loop_uv.vector = loop_uv.vector * 15.0  # 120 squares over 30 m
    camera = scene.camera
    camera.location = (0.0, -4.0, 0.45)
    camera.rotation_euler = (Vector((0.0, 8.0, 0.0)) - camera.location).to_track_quat("-Z", "Y").to_euler()
    return scene


def normal_map():
    """A plastic sphere whose Normal input is a tangent-space bump map (through the UV sphere's UVs)."""
    from blend_scenes import textures

    def make():
        mat = _principled_material("bumpy", **{"Base Color": (0.7, 0.45, 0.2), "Roughness": 0.3})
        image = _image_node(mat, textures.bumps_normal_map(), "Non-Color")
        normal_map_node = mat.node_tree.nodes.new("ShaderNodeNormalMap")
        normal_map_node.inputs["Strength"].default_value = 1.0
        mat.node_tree.links.new(image.outputs["Color"], normal_map_node.inputs["Color"])
        mat.node_tree.links.new(normal_map_node.outputs["Normal"], _bsdf(mat).inputs["Normal"])
        return mat

    return _stage(make)


def hdri():
    """Lit by an HDRI alone (Blender's own forest.exr): a rough metal sphere on a floor, no lights."""
    scene = _stage(lambda: _principled_material("steel", **{"Base Color": (0.8, 0.8, 0.85), "Metallic": 1.0,
                                                            "Roughness": 0.3}))
    bpy.data.objects.remove(bpy.data.objects["point"])
    bpy.data.objects.remove(bpy.data.objects["Plane.001"])
    world = scene.world
    nodes, links = world.node_tree.nodes, world.node_tree.links
    environment = nodes.new("ShaderNodeTexEnvironment")
    environment.image = bpy.data.images.load(str(studio_world("forest.exr")))
    mapping = nodes.new("ShaderNodeMapping")
    mapping.inputs["Rotation"].default_value = (0.0, 0.0, math.radians(60.0))
    coordinates = nodes.new("ShaderNodeTexCoord")
    links.new(coordinates.outputs["Generated"], mapping.inputs["Vector"])
    links.new(mapping.outputs["Vector"], environment.inputs["Vector"])
    background = next(n for n in nodes if n.type == "BACKGROUND")
    links.new(environment.outputs["Color"], background.inputs["Color"])
    background.inputs["Strength"].default_value = 1.0
    return scene


def studio_world(name: str) -> Path:
    """One of the CC0 HDRIs that ship inside Blender (and the bpy wheel)."""
    return Path(bpy.utils.system_resource("DATAFILES")) / "studiolights" / "world" / name


def alpha_cutout():
    """A sheet with holes cut by its texture's alpha, between the camera and the sphere (and its shadow)."""
    from blend_scenes import textures

    scene = _stage(lambda: _diffuse("matte", (0.8, 0.8, 0.8)))
    bpy.ops.mesh.primitive_plane_add(size=1.6, location=(0.5, -1.2, 1.0), rotation=(math.pi / 2, 0.0, 0.3))
    sheet = bpy.context.active_object
    mat = _principled_material("leaf", Roughness=0.6)
    image = _image_node(mat, textures.leaf_alpha(), "sRGB")
    mat.node_tree.links.new(image.outputs["Color"], _bsdf(mat).inputs["Base Color"])
    mat.node_tree.links.new(image.outputs["Alpha"], _bsdf(mat).inputs["Alpha"])
    sheet.data.materials.append(mat)
    return scene


SCENES = {"rough_metal": rough_metal, "smooth_glass": smooth_glass, "rough_glass": rough_glass, "coat": coat,
          "plastic": plastic, "glossy": glossy, "mix_shader": mix_shader, "alpha": alpha,
          "emissive_mesh": emissive_mesh, "area_square": area_square, "area_rectangle": area_rectangle,
          "area_disk": area_disk, "area_ellipse": area_ellipse, "sun_and_spot": sun_and_spot,
          "point_radius": point_radius, "checker_grazing": checker_grazing, "normal_map": normal_map, "hdri": hdri,
          "alpha_cutout": alpha_cutout}


def build(name: str):
    return SCENES[name]()


def configure_lantern(scene, samples: int, seed: int = 0) -> None:
    scene.render.engine = "LANTERN"
    s = scene.lantern
    s.samples, s.seed, s.device, s.filter_width = samples, seed, "CPU", 1.5
    s.max_bounces, s.diffuse_bounces, s.glossy_bounces = BOUNCES["max"], BOUNCES["diffuse"], BOUNCES["glossy"]
    s.transmission_bounces, s.transparent_bounces = BOUNCES["transmission"], BOUNCES["transparent"]
    s.clamp_direct = s.clamp_indirect = 0.0


def configure_cycles(scene, samples: int, seed: int = 0) -> None:
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.device, c.samples, c.seed, c.use_denoising, c.use_adaptive_sampling = "CPU", samples, seed, False, False
    c.max_bounces, c.diffuse_bounces, c.glossy_bounces = BOUNCES["max"], BOUNCES["diffuse"], BOUNCES["glossy"]
    c.transmission_bounces, c.transparent_max_bounces = BOUNCES["transmission"], BOUNCES["transparent"]
    c.volume_bounces = 0
    c.sample_clamp_direct = c.sample_clamp_indirect = 0.0
    c.blur_glossy = 0.0
    c.caustics_reflective = c.caustics_refractive = True
    c.light_sampling_threshold = 0.0
    c.filter_width = 1.5
    c.use_animated_seed = False
