"""The demo scene: what Lantern is for, built reproducibly in headless bpy.

Khronos' FlightHelmet (textured glTF: base color, normal and occlusion-roughness-metal maps) and the animated
Fox (skinned, walking) imported by Blender's own glTF importer from ``../shared/scenes``, the Stanford dragon
in polished gold on a checkerboard floor, a brick wall behind them whose middle blows out towards the camera
(``wall_breach``, baked to a PC2 cache: most of the mesh holds while one part explodes, so the per-frame BVH
policy keeps, rotates and locally rebuilds its tree), a small pennant rippling at the side (kept by refit),
lit by one of Blender's own HDRIs and a warm area light, the camera drifting round. Any asset missing from
``../shared/scenes`` is left out with a note and the rest still renders (the dragon becomes a sphere).
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import bpy
from mathutils import Vector

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from blend_scenes import textures  # noqa: E402
from blend_scenes.materials import _image_node, _principled_material, studio_world  # noqa: E402


def shared_scenes() -> Path:
    return Path(os.environ.get("LANTERN_SHARED_SCENES", ROOT.parent / "shared" / "scenes"))


def _imported(before: set) -> list:
    return [o for o in bpy.data.objects if o.name not in before]


def _fit(objects, height: float, location) -> None:
    """Scale and move a group of imported objects (through their roots) to ``height`` standing at ``location``."""
    bpy.context.view_layer.update()
    corners = [o.matrix_world @ Vector(c) for o in objects if o.type == "MESH" for c in o.bound_box]
    if not corners:
        return
    lo = Vector((min(c.x for c in corners), min(c.y for c in corners), min(c.z for c in corners)))
    hi = Vector((max(c.x for c in corners), max(c.y for c in corners), max(c.z for c in corners)))
    s = height / max(hi.z - lo.z, 1e-6)
    base = Vector(((lo.x + hi.x) / 2, (lo.y + hi.y) / 2, lo.z))
    for root in [o for o in objects if o.parent is None]:
        root.location = (root.location - base) * s + Vector(location)
        root.scale = root.scale * s


def _import_gltf(path: Path, notes: list) -> list:
    if not path.exists():
        notes.append(f"{path.name} is not in {path.parent}: left out")
        return []
    before = {o.name for o in bpy.data.objects}
    bpy.ops.import_scene.gltf(filepath=str(path))
    return _imported(before)


def _dragon(notes: list):
    path = shared_scenes() / "dragon_vrip_res3.ply.gz"
    gold = _principled_material("gold", **{"Base Color": (1.0, 0.71, 0.29), "Metallic": 1.0, "Roughness": 0.22})
    if path.exists():
        import gzip
        import tempfile

        with tempfile.TemporaryDirectory() as folder:
            plain = Path(folder) / "dragon.ply"
            plain.write_bytes(gzip.decompress(path.read_bytes()))
            before = {o.name for o in bpy.data.objects}
            bpy.ops.wm.ply_import(filepath=str(plain))
            dragon = _imported(before)[0]
        bpy.context.view_layer.objects.active = dragon
        bpy.ops.object.shade_smooth()
    else:
        notes.append(f"{path.name} is not in {path.parent}: a sphere stands in for the dragon")
        bpy.ops.mesh.primitive_uv_sphere_add(segments=64, ring_count=32)
        dragon = bpy.context.active_object
        bpy.ops.object.shade_smooth()
    dragon.name = "dragon"
    dragon.data.materials.clear()
    dragon.data.materials.append(gold)
    dragon.rotation_euler = (math.pi / 2, 0.0, math.radians(-30.0))
    _fit([dragon], 0.55, (-0.75, 0.35, 0.0))
    return dragon


def _breached_wall(scene, frames: int, cache_dir: Path | None) -> None:
    import tempfile

    from blend_scenes.animations import baked_object
    from native.scene.animations import wall_breach

    folder = Path(cache_dir) if cache_dir is not None else Path(tempfile.mkdtemp(prefix="lantern_demo_"))
    wall = baked_object(wall_breach(max(frames, 2)), folder, scene)
    wall.location = (0.0, 1.25, 0.0)
    wall.data.materials.append(_principled_material("brick", **{"Base Color": (0.45, 0.16, 0.09),
                                                              "Roughness": 0.8}))


def _pennant() -> None:
    """A small cloth pennant rippling gently at the side: a mesh that deforms a little every frame and draws few
    rays, which the BVH policy keeps by refit alone."""
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=24, y_subdivisions=16, size=0.3, location=(1.35, 0.9, 0.75),
                                    rotation=(math.pi / 2, 0.0, 0.3))
    pennant = bpy.context.active_object
    pennant.name = "pennant"
    wave = pennant.modifiers.new("ripple", "WAVE")
    # (Blender's pulse is exp(-(d x narrowness)^2) less its value at d = width: narrowness scales as 1 / width)
    wave.height, wave.width, wave.narrowness, wave.speed = 0.008, 0.08, 2.25 / 0.08, 0.02
    wave.use_cyclic, wave.use_normal, wave.time_offset = True, False, -20.0
    pennant.data.materials.append(_principled_material("pennant", **{"Base Color": (0.1, 0.25, 0.6),
                                                                   "Roughness": 0.6}))


def build_showcase(frames: int = 8, width: int = 480, height: int = 270, samples: int = 16,
                   cache_dir: Path | None = None):
    """The demo in an empty file; returns (scene, notes on anything left out). ``cache_dir``: where the wall's
    point cache is written (a temporary folder when None)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    notes: list[str] = []
    bpy.ops.mesh.primitive_plane_add(size=12.0)
    floor = bpy.context.active_object
    checker = _principled_material("checker floor", Roughness=0.55, **{"Specular IOR Level": 0.4})
    image = _image_node(checker, textures.checker(512, 8), "sRGB")
    checker.node_tree.links.new(image.outputs["Color"], next(
        n for n in checker.node_tree.nodes if n.type == "BSDF_PRINCIPLED").inputs["Base Color"])
    floor.data.materials.append(checker)
    for loop_uv in floor.data.uv_layers.active.uv:
        loop_uv.vector = loop_uv.vector * 6.0
    helmet = _import_gltf(shared_scenes() / "FlightHelmet" / "FlightHelmet.gltf", notes)
    _fit(helmet, 1.0, (0.1, 0.25, 0.0))
    fox = _import_gltf(shared_scenes() / "Fox.glb", notes)
    _fit(fox, 0.5, (0.85, -0.3, 0.0))
    armature = next((o for o in fox if o.type == "ARMATURE"), None)
    walk = next((a for a in bpy.data.actions if a.name.lower().startswith("walk")), None)
    if armature is not None and walk is not None:
        armature.animation_data_create()
        armature.animation_data.action = walk
        for track in list(armature.animation_data.nla_tracks):
            armature.animation_data.nla_tracks.remove(track)
    _breached_wall(scene, frames, cache_dir)
    _pennant()
    dragon = _dragon(notes)
    for frame, angle in ((1, -30.0), (frames, 10.0)):
        dragon.rotation_euler[2] = math.radians(angle)
        dragon.keyframe_insert("rotation_euler", index=2, frame=frame)
    world = bpy.data.worlds.new("courtyard")
    world.use_nodes = True
    nodes, links = world.node_tree.nodes, world.node_tree.links
    environment = nodes.new("ShaderNodeTexEnvironment")
    environment.image = bpy.data.images.load(str(studio_world("courtyard.exr")))
    background = next(n for n in nodes if n.type == "BACKGROUND")
    links.new(environment.outputs["Color"], background.inputs["Color"])
    background.inputs["Strength"].default_value = 0.8
    scene.world = world
    light = bpy.data.objects.new("softbox", bpy.data.lights.new("softbox", "AREA"))
    light.data.shape, light.data.size, light.data.energy = "DISK", 1.5, 180.0
    light.data.color = (1.0, 0.85, 0.7)
    light.location = (-1.6, -1.8, 2.4)
    light.rotation_euler = (Vector((0.0, 0.0, 0.4)) - light.location).to_track_quat("-Z", "Y").to_euler()
    scene.collection.objects.link(light)
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    camera.data.lens = 35.0
    scene.collection.objects.link(camera)
    scene.camera = camera
    target = Vector((0.0, 0.1, 0.4))
    for frame in (1, frames):
        t = (frame - 1) / max(frames - 1, 1)
        angle = math.radians(-100.0 + 25.0 * t)
        camera.location = target + Vector((2.7 * math.cos(angle), 2.7 * math.sin(angle), 0.8))
        camera.rotation_euler = (target - camera.location).to_track_quat("-Z", "Y").to_euler()
        camera.keyframe_insert("location", frame=frame)
        camera.keyframe_insert("rotation_euler", frame=frame)
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"
    scene.frame_start, scene.frame_end = 1, frames
    return scene, notes
