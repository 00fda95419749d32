"""Evaluated Blender meshes → MeshArrays, fast, with stable connectivity across frames.

Reads go through ``foreach_get`` on attributes (``position``, ``.corner_vert``), never per-vertex
Python. Each mesh gets a topology signature from polygon-level data (vertex count, ``.corner_vert``,
polygon sizes): while it is unchanged the first frame's triangulation is kept and only positions are
sent, because Blender re-triangulates deformed quads (their diagonal flips) and that must not count as
new topology.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from .core import scene as core_scene

ChangeKind = core_scene.ChangeKind
MeshArrays = core_scene.MeshArrays


@dataclass
class MeshRecord:
    """What export keeps of a mesh between frames."""

    signature: bytes
    triangles: np.ndarray  # uint32 [T,3], the first frame's triangulation
    triangle_corners: np.ndarray  # int32 [T*3] corner (loop) ids of that triangulation
    triangle_polygons: np.ndarray  # int32 [T]
    positions: np.ndarray  # float32 [V,3] as last sent
    material_indices: np.ndarray | None = None  # int32 [T] as last sent
    corner_normals: np.ndarray | None = None  # float32 [T,3,3] as last sent (None: flat)


def _read(collection, attribute: str, count: int, dtype, width: int = 1) -> np.ndarray:
    out = np.empty(count * width, dtype)
    collection.foreach_get(attribute, out)
    return out.reshape(count, width) if width > 1 else out


def topology_signature(mesh) -> tuple[bytes, np.ndarray]:
    """(signature, corner_vert) of a mesh: a digest of vertex count, corner→vertex and polygon sizes."""
    corner_vert = _read(mesh.attributes[".corner_vert"].data, "value", len(mesh.loops), np.int32)
    sizes = _read(mesh.polygons, "loop_total", len(mesh.polygons), np.int32)
    h = hashlib.blake2b(digest_size=16)
    h.update(np.int64(len(mesh.vertices)).tobytes())
    h.update(corner_vert.tobytes())
    h.update(sizes.tobytes())
    return h.digest(), corner_vert


def read_positions(mesh) -> np.ndarray:
    return _read(mesh.attributes["position"].data, "vector", len(mesh.vertices), np.float32, 3)


def triangulate(mesh, corner_vert: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(triangles uint32 [T,3], corners int32 [T*3], polygon per triangle int32 [T]) from loop_triangles."""
    count = len(mesh.loop_triangles)
    corners = _read(mesh.loop_triangles, "loops", count, np.int32, 3).reshape(-1)
    polygons = _read(mesh.loop_triangle_polygons, "value", count, np.int32)
    return corner_vert[corners].astype(np.uint32).reshape(-1, 3), corners, polygons


def material_indices(mesh, polygons: np.ndarray, slot_to_material: np.ndarray) -> np.ndarray:
    """Per-triangle index into the scene's material table (the ``material_index`` attribute is absent
    when every face uses slot 0)."""
    attribute = mesh.attributes.get("material_index")
    if attribute is None or len(slot_to_material) <= 1:
        return np.full(len(polygons), slot_to_material[0] if len(slot_to_material) else 0, np.int32)
    per_face = _read(attribute.data, "value", len(mesh.polygons), np.int32)
    slots = np.clip(per_face[polygons], 0, len(slot_to_material) - 1)
    return slot_to_material[slots].astype(np.int32)


def corner_normals(mesh, corners: np.ndarray, polygons: np.ndarray) -> np.ndarray | None:
    """Corner normals [T,3,3] if any face is smooth shaded, else None (flat shading needs none)."""
    sharp = mesh.attributes.get("sharp_face")
    if sharp is not None and _read(sharp.data, "value", len(mesh.polygons), bool).all():
        return None
    normals = _read(mesh.corner_normals, "vector", len(mesh.loops), np.float32, 3)
    return normals[corners].reshape(-1, 3, 3)


def export_mesh(key: str, mesh, slot_to_material: np.ndarray, record: MeshRecord | None
                ) -> tuple[MeshArrays, MeshRecord]:
    """The mesh's arrays for this frame and what to remember; ``change`` says what differs from ``record``."""
    signature, corner_vert = topology_signature(mesh)
    positions = read_positions(mesh)
    if record is not None and record.signature == signature:
        materials = material_indices(mesh, record.triangle_polygons, slot_to_material)
        normals = corner_normals(mesh, record.triangle_corners, record.triangle_polygons)
        if not np.array_equal(positions, record.positions):
            change = ChangeKind.POSITIONS
        elif not (_same(materials, record.material_indices) and _same(normals, record.corner_normals)):
            # Faces given other materials, shading toggled smooth or flat, or the scene's material table
            # numbered differently this frame: nothing for the BVH, the shading arrays again.
            change = ChangeKind.SHADING
        else:
            change = ChangeKind.UNCHANGED
        record.positions = positions
    else:
        change = ChangeKind.ADDED if record is None else ChangeKind.TOPOLOGY
        triangles, corners, polygons = triangulate(mesh, corner_vert)
        record = MeshRecord(signature, triangles, corners, polygons, positions)
        materials = material_indices(mesh, record.triangle_polygons, slot_to_material)
        normals = corner_normals(mesh, record.triangle_corners, record.triangle_polygons)
    record.material_indices, record.corner_normals = materials, normals
    arrays = MeshArrays(key, positions, record.triangles, materials, normals, change=change)
    return arrays, record


def _same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return np.array_equal(a, b)
