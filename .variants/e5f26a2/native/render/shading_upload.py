"""The shading arrays of the geometry pool's meshes on the device: per-triangle material ids and the optional
corner attributes (normals, UVs, tangents), concatenated in the pool's packed mesh order, each with a per-mesh base
(-1: the mesh has none). Kept apart from the trees: what a frame changes here is decided by what its arrays hold,
not by the update policy."""

from __future__ import annotations

import numpy as np
import warp as wp

from ..scene import ChangeKind, MeshArrays

# Optional per-corner mesh attributes the shading kernels read: (MeshArrays field, device type, floats each).
CORNER_ATTRIBUTES = (("corner_normals", wp.vec3, 3), ("corner_uvs", wp.vec2, 2), ("corner_tangents", wp.vec4, 4))


class ShadingUpload:
    """``arrays`` by name (``triangle_material``, each corner attribute and its ``<name>_base``) for ``update``'s
    meshes; ``clear`` drops them."""

    def __init__(self, device):
        self.device = device
        self.arrays: dict[str, wp.array] = {}
        self._uploaded: dict[str, dict] = {}  # mesh key -> copies of what its ranges hold
        self._triangle_first: dict[str, int] = {}  # mesh key -> its first triangle in the shading arrays
        self._corner_first: dict[str, dict[str, int]] = {}  # attribute -> mesh key -> its first triangle

    def clear(self) -> None:
        self.arrays = {}

    def update(self, ordered: list[MeshArrays], repacked: bool) -> None:
        """Per-triangle material ids and (where a mesh has them) corner normals, UVs and tangents, concatenated
        like triangles. All of it again only when the layout changed (a repack, a mesh gaining or losing an
        attribute); otherwise each changed mesh's own ranges, and only where its arrays differ from what was
        uploaded: a deforming mesh's positions change every frame and its materials almost never (on the H100
        the whole re-upload was 1.87 of a 6.6 ms refit frame of the dragon, session 8)."""
        changed = [m for m in ordered if m.change != ChangeKind.UNCHANGED]
        if not repacked and self.arrays and not changed:
            return
        if repacked or not self.arrays or any(
                (getattr(m, name) is None) != (self._uploaded[m.key][name] is None)
                for m in changed for name, _, _ in CORNER_ATTRIBUTES):
            self._upload_all(ordered)
            return
        for m in changed:
            uploaded = self._uploaded[m.key]
            if not np.array_equal(m.material_indices, uploaded["material_indices"]):
                first = self._triangle_first[m.key]
                self.arrays["triangle_material"][first:first + m.triangle_count].assign(
                    m.material_indices.astype(np.int32))
            for name, _, width in CORNER_ATTRIBUTES:
                values = getattr(m, name)
                if values is not None and not np.array_equal(values, uploaded[name]):
                    first = 3 * self._corner_first[name][m.key]
                    self.arrays[name][first:first + 3 * m.triangle_count].assign(
                        values.reshape(-1, width).astype(np.float32))
            self._uploaded[m.key] = _shading_copy(m)

    def _upload_all(self, ordered: list[MeshArrays]) -> None:
        material = np.concatenate([m.material_indices for m in ordered]).astype(np.int32)
        self._triangle_first = {}
        triangles = 0
        for m in ordered:
            self._triangle_first[m.key] = triangles
            triangles += m.triangle_count
        self.arrays = {"triangle_material": wp.array(material, dtype=int, device=self.device)}
        self._corner_first = {}
        for name, dtype, width in CORNER_ATTRIBUTES:
            base = np.full(len(ordered), -1, np.int32)
            parts, cursor, firsts = [], 0, {}
            for i, m in enumerate(ordered):
                values = getattr(m, name)
                if values is not None:
                    base[i] = firsts[m.key] = cursor
                    parts.append(values.reshape(-1, width).astype(np.float32))
                    cursor += m.triangle_count
            data = np.concatenate(parts) if parts else np.zeros((3, width), np.float32)
            self.arrays[name] = wp.array(data, dtype=dtype, device=self.device)
            self.arrays[name + "_base"] = wp.array(base, dtype=int, device=self.device)
            self._corner_first[name] = firsts
        self._uploaded = {m.key: _shading_copy(m) for m in ordered}


def _shading_copy(mesh: MeshArrays) -> dict:
    """What a mesh's shading ranges hold once uploaded, copied: a caller may change its arrays in place
    and mark the mesh changed, which a kept reference would not see."""
    copy = {name: None if getattr(mesh, name) is None else np.array(getattr(mesh, name), copy=True)
            for name, _, _ in CORNER_ATTRIBUTES}
    copy["material_indices"] = np.array(mesh.material_indices, copy=True)
    return copy
