"""Save and load a SceneArrays as one ``.npz`` file: arrays as entries, everything else as JSON in ``meta``."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from .arrays import (AreaShape, Camera, CameraType, ChangeKind, Closure, ClosureKind, Light, LightType, Material,
                     MeshArrays, RenderSettings, SceneArrays, SensorFit)

FORMAT_VERSION = 2  # 2: materials carry closures
_OPTIONAL_MESH_ARRAYS = ("corner_normals", "corner_uvs", "corner_tangents")


def save_scene(scene: SceneArrays, path: str | Path) -> None:
    entries: dict[str, np.ndarray] = {
        "instance_mesh": scene.instance_mesh,
        "instance_to_world": scene.instance_to_world,
    }
    for i, mesh in enumerate(scene.meshes):
        entries[f"mesh{i}.positions"] = mesh.positions
        entries[f"mesh{i}.triangles"] = mesh.triangles
        entries[f"mesh{i}.material_indices"] = mesh.material_indices
        for name in _OPTIONAL_MESH_ARRAYS:
            if getattr(mesh, name) is not None:
                entries[f"mesh{i}.{name}"] = getattr(mesh, name)
    camera = None
    if scene.camera is not None:
        camera = dataclasses.asdict(scene.camera)
        camera["to_world"] = np.asarray(scene.camera.to_world).tolist()
    meta = {
        "format_version": FORMAT_VERSION,
        "mesh_keys": [m.key for m in scene.meshes],
        "materials": [dataclasses.asdict(m) for m in scene.materials],
        "lights": [dataclasses.asdict(light) for light in scene.lights],
        "camera": camera,
        "world_color": list(scene.world_color),
        "settings": dataclasses.asdict(scene.settings),
    }
    entries["meta"] = np.frombuffer(json.dumps(meta, default=str).encode(), dtype=np.uint8)
    with open(path, "wb") as f:
        np.savez(f, **entries)


def load_scene(path: str | Path) -> SceneArrays:
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(bytes(data["meta"]).decode())
        if meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{path}: scene format {meta.get('format_version')} is not {FORMAT_VERSION}")
        meshes = []
        for i, key in enumerate(meta["mesh_keys"]):
            optional = {n: data[f"mesh{i}.{n}"] for n in _OPTIONAL_MESH_ARRAYS if f"mesh{i}.{n}" in data}
            meshes.append(MeshArrays(key, data[f"mesh{i}.positions"], data[f"mesh{i}.triangles"],
                                     data[f"mesh{i}.material_indices"], change=ChangeKind.ADDED, **optional))
        instance_mesh, instance_to_world = data["instance_mesh"], data["instance_to_world"]
    camera = None
    if meta["camera"] is not None:
        c = dict(meta["camera"])
        c["to_world"] = np.array(c["to_world"], dtype=np.float64)
        c["type"], c["sensor_fit"] = CameraType(c["type"]), SensorFit(c["sensor_fit"])
        camera = Camera(**c)
    lights = [_light(l) for l in meta["lights"]]
    materials = [_material(m) for m in meta["materials"]]
    return SceneArrays(meshes, instance_mesh, instance_to_world, materials, lights, camera,
                       tuple(meta["world_color"]), RenderSettings(**meta["settings"]))


def _material(m: dict) -> Material:
    closures = []
    for c in m.get("closures", []):
        fields = {k: tuple(v) if isinstance(v, list) else v for k, v in c.items()}
        fields["kind"] = ClosureKind(fields["kind"])
        closures.append(Closure(**fields))
    return Material(m["name"], tuple(m["base_color"]), tuple(m["emission"]), closures)


def _light(fields: dict) -> Light:
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
    fields["type"] = LightType(fields["type"])
    if "shape" in fields:
        fields["shape"] = AreaShape(fields["shape"])
    return Light(**fields)
