"""Lantern's scene arrays as a Mitsuba 3 scene dictionary, for the second speed anchor (bench_speed_error.py).

Only what Mitsuba models the way Cycles does is translated, so that both engines render the same light
transport: Diffuse, Glass (smooth) and Glossy (GGX) closures, emission on meshes (both sides, as Cycles emits),
square, rectangle, disk and ellipse area lights without spread, radius-0 point lights, and a constant world.
Anything else raises ``Untranslatable`` naming it (Principled's layering, sun angle, spot blend, soft falloff,
area spread, textures and HDRIs have no exact Mitsuba counterpart), and the benchmark leaves that scene out.
Meshes go to binary PLY files in world space with one vertex per corner, so corner normals survive as-is.
Cycles' light-path count ``max_bounces`` is Mitsuba's ``max_depth - 1``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from native.scene.arrays import AreaShape, CameraType, ClosureKind, LightType, SceneArrays, SensorFit


class Untranslatable(Exception):
    """The scene uses a feature Mitsuba renders differently from Cycles."""


def _rgb(value) -> dict:
    return {"type": "rgb", "value": [float(c) for c in value[:3]]}


def _write_ply(path: Path, corners: np.ndarray, normals: np.ndarray | None) -> None:
    """Binary little-endian PLY of triangles given as (n, 3, 3) corner positions (and normals)."""
    n = corners.shape[0]
    columns = [corners.reshape(-1, 3)]
    names = ["x", "y", "z"]
    if normals is not None:
        columns.append(normals.reshape(-1, 3))
        names += ["nx", "ny", "nz"]
    vertices = np.ascontiguousarray(np.concatenate(columns, axis=1), dtype="<f4")
    faces = np.empty(n, dtype=[("count", "u1"), ("index", "<i4", (3,))])
    faces["count"] = 3
    faces["index"] = np.arange(3 * n, dtype=np.int32).reshape(n, 3)
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {3 * n}"]
    header += [f"property float {name}" for name in names]
    header += [f"element face {n}", "property list uchar int vertex_indices", "end_header"]
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode())
        f.write(vertices.tobytes())
        f.write(faces.tobytes())


def _bsdf(material) -> tuple[dict, np.ndarray | None]:
    """(Mitsuba BSDF, emitted radiance or None) of one Lantern material."""
    closures = material.closures
    emission = [c for c in closures if c.kind == ClosureKind.EMISSION]
    surface = [c for c in closures if c.kind != ClosureKind.EMISSION]
    radiance = sum((np.asarray(c.emission) * c.weight for c in emission), np.zeros(3)) if emission else None
    if any(c.textures for c in closures):
        raise Untranslatable(f"material '{material.name}' is textured")
    if len(surface) > 1 or any(abs(c.weight - 1.0) > 1e-6 for c in surface):
        raise Untranslatable(f"material '{material.name}' mixes closures")
    if not surface:
        return {"type": "diffuse", "reflectance": _rgb((0.0, 0.0, 0.0))}, radiance
    c = surface[0]
    if c.kind == ClosureKind.DIFFUSE:
        return {"type": "diffuse", "reflectance": _rgb(c.base_color)}, radiance
    if c.kind == ClosureKind.GLASS and c.roughness == 0.0 and np.allclose(c.base_color, 1.0):
        return {"type": "dielectric", "int_ior": float(c.ior), "ext_ior": 1.0}, radiance
    if c.kind == ClosureKind.GLOSSY and not c.multiscatter:
        return {"type": "roughconductor", "material": "none", "distribution": "ggx",
                "alpha": float(c.roughness) ** 2, "specular_reflectance": _rgb(c.base_color)}, radiance
    raise Untranslatable(f"material '{material.name}': {c.kind.value} closure")


def _area_light(light) -> dict:
    if light.spread < math.pi:
        raise Untranslatable(f"area light '{light.name}' has a spread")
    disk = light.shape in (AreaShape.DISK, AreaShape.ELLIPSE)
    size_v = light.size_u if light.shape in (AreaShape.SQUARE, AreaShape.DISK) else light.size_v
    area = light.size_u * size_v * (math.pi / 4 if disk else 1.0)
    u = np.asarray(light.axis_u, np.float64)
    v = np.asarray(light.axis_v, np.float64)
    n = np.asarray(light.direction, np.float64)
    frame = np.eye(4)
    frame[:3, 0] = u / np.linalg.norm(u) * 0.5 * light.size_u
    frame[:3, 1] = v / np.linalg.norm(v) * 0.5 * size_v
    frame[:3, 2] = n / np.linalg.norm(n)
    frame[:3, 3] = light.position
    import mitsuba as mi

    scale = (1.0 / area if light.normalize else 1.0) / math.pi
    return {"type": "disk" if disk else "rectangle", "to_world": mi.ScalarTransform4f(frame.tolist()),
            "emitter": {"type": "area", "radiance": _rgb(np.asarray(light.color) * scale)},
            "bsdf": {"type": "diffuse", "reflectance": _rgb((0.0, 0.0, 0.0))}}


def _light(light) -> dict:
    if not light.cast_shadow:  # camera visibility is not checked: the scenes keep lights out of frame
        raise Untranslatable(f"light '{light.name}' casts no shadow")
    if light.type == LightType.AREA:
        return _area_light(light)
    if light.type == LightType.POINT and light.radius == 0.0:
        import mitsuba as mi

        # Cycles' radius-0 point (Light::area 4 when normalized): intensity = power / (4 pi) per steradian.
        scale = (0.25 if light.normalize else 1.0) / math.pi
        return {"type": "point", "position": mi.ScalarPoint3f(*map(float, light.position)),
                "intensity": _rgb(np.asarray(light.color) * scale)}
    raise Untranslatable(f"light '{light.name}': {light.type.value} light"
                         + (" with radius" if light.type == LightType.POINT else ""))


def _camera(arrays: SceneArrays) -> dict:
    import mitsuba as mi

    cam = arrays.camera
    s = arrays.settings
    if cam is None or cam.type != CameraType.PERSPECTIVE or cam.shift_x or cam.shift_y:
        raise Untranslatable("camera is not an unshifted perspective camera")
    to_world = np.asarray(cam.to_world, np.float64)
    origin = to_world[:3, 3]
    target = origin - to_world[:3, 2]
    up = to_world[:3, 1]
    horizontal = s.width >= s.height if cam.sensor_fit == SensorFit.AUTO else cam.sensor_fit == SensorFit.HORIZONTAL
    sensor = cam.sensor_width_mm if cam.sensor_fit != SensorFit.VERTICAL else cam.sensor_height_mm
    fov = math.degrees(2.0 * math.atan(0.5 * sensor / cam.lens_mm))
    return {"type": "perspective", "fov": fov, "fov_axis": "x" if horizontal else "y",
            "near_clip": float(cam.clip_start), "far_clip": float(cam.clip_end),
            "to_world": mi.ScalarTransform4f().look_at(origin=origin.tolist(), target=target.tolist(),
                                                       up=up.tolist()),
            "film": {"type": "hdrfilm", "width": s.width, "height": s.height, "pixel_format": "rgb",
                     # Cycles' Blackman-Harris of width 1.5 px is closest to a Gaussian of sigma ~0.3 px.
                     "rfilter": {"type": "gaussian", "stddev": 0.3}},
            "sampler": {"type": "independent", "seed": int(s.seed)}}


def to_mitsuba(arrays: SceneArrays, workdir: Path) -> dict:
    """The Mitsuba scene dict of ``arrays``; raises ``Untranslatable`` naming the first feature it cannot map."""
    if arrays.world_map is not None:
        raise Untranslatable("the world is an environment map")
    s = arrays.settings
    if min(s.diffuse_bounces, s.glossy_bounces, s.transmission_bounces) < s.max_bounces:
        raise Untranslatable("per-type bounce limits below the total")
    workdir.mkdir(parents=True, exist_ok=True)
    scene = {"type": "scene", "integrator": {"type": "path", "max_depth": int(s.max_bounces) + 1},
             "sensor": _camera(arrays)}
    if any(v > 0 for v in arrays.world_color):
        scene["world"] = {"type": "constant", "radiance": _rgb(arrays.world_color)}
    bsdfs = [_bsdf(m) for m in arrays.materials]
    for k, light in enumerate(arrays.lights):
        if np.any(np.asarray(light.color) > 0):
            scene[f"light_{k}"] = _light(light)
    for k, (mesh_index, to_world) in enumerate(zip(arrays.instance_mesh, arrays.instance_to_world)):
        mesh = arrays.meshes[int(mesh_index)]
        matrix = np.asarray(to_world, np.float64)
        corners = mesh.positions[mesh.triangles].astype(np.float64) @ matrix[:, :3].T + matrix[:, 3]
        normals = None
        if mesh.corner_normals is not None:
            normal_matrix = np.linalg.inv(matrix[:, :3]).T
            normals = mesh.corner_normals.reshape(-1, 3, 3).astype(np.float64) @ normal_matrix.T
            normals /= np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-30)
        for material in np.unique(mesh.material_indices):
            select = mesh.material_indices == material
            bsdf, radiance = bsdfs[int(material)]
            path = workdir / f"mesh_{k}_{material}.ply"
            _write_ply(path, corners[select], None if normals is None else normals[select])
            scene[f"mesh_{k}_{material}"] = {"type": "ply", "filename": str(path), "bsdf": bsdf,
                                             "face_normals": normals is None}
            if radiance is not None and np.any(radiance > 0):
                scene[f"mesh_{k}_{material}"]["emitter"] = {"type": "area", "radiance": _rgb(radiance)}
                # Cycles emits from both sides, a Mitsuba area emitter from its front only: a reversed copy
                # 0.1 mm behind it (coincident, either copy would hide the other's light half of the time).
                front = corners[select]
                face_n = np.cross(front[:, 1] - front[:, 0], front[:, 2] - front[:, 0])
                face_n /= np.maximum(np.linalg.norm(face_n, axis=-1, keepdims=True), 1e-30)
                back = workdir / f"mesh_{k}_{material}_back.ply"
                _write_ply(back, (front - 1e-4 * face_n[:, None])[:, ::-1],
                           None if normals is None else -normals[select][:, ::-1])
                scene[f"mesh_{k}_{material}_back"] = {"type": "ply", "filename": str(back), "bsdf": bsdf,
                                                      "face_normals": normals is None,
                                                      "emitter": {"type": "area", "radiance": _rgb(radiance)}}
    return scene
