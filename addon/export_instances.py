"""Geometry-nodes instances in bulk: an instancer's evaluated GeometrySet holds every instance's transform
and reference index as point attributes, read with one ``foreach_get`` each, instead of one Python step per
instance through ``depsgraph.object_instances`` (about 10 s per million instances).

Only flat instancing is taken this way (each reference a plain mesh); nested instances, and instancers of
objects or collections whose references carry no mesh, go through the per-instance path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class BulkInstances:
    """One instancer's instances: reference meshes, and per instance its reference and world transform."""

    instancer: str  # original object name
    references: list  # evaluated Mesh per reference index
    reference_names: list[str]
    reference_index: np.ndarray  # int32 [N]
    to_world: np.ndarray  # float32 [N, 3, 4]
    keep_alive: tuple = ()  # the GeometrySet and its references: their meshes are freed with them


def _point_count(pointcloud) -> int:
    return 0 if pointcloud is None else len(pointcloud.points)


def bulk_instances(obj_eval) -> BulkInstances | None:
    """The object's geometry-nodes instances, or None when it has none or they need the per-instance path."""
    if not any(m.type == "NODES" for m in obj_eval.original.modifiers) or not hasattr(obj_eval, "evaluated_geometry"):
        return None
    geometry = obj_eval.evaluated_geometry()
    points = geometry.instances_pointcloud()
    n = _point_count(points)
    if n == 0:
        return None
    references = geometry.instance_references()
    meshes = []
    for ref in references:
        mesh = getattr(ref, "mesh", None)
        if mesh is None or _point_count(ref.instances_pointcloud()) > 0:
            return None
        meshes.append(mesh)
    index = np.empty(n, np.int32)
    points.attributes[".reference_index"].data.foreach_get("value", index)
    local = np.empty(n * 16, np.float32)
    points.attributes["instance_transform"].data.foreach_get("value", local)
    local = local.reshape(n, 4, 4).transpose(0, 2, 1)  # attributes store matrices column by column
    world = np.asarray(obj_eval.matrix_world, np.float64) @ local.astype(np.float64)
    return BulkInstances(obj_eval.original.name_full, meshes, [r.name for r in references], index,
                         world[:, :3, :].astype(np.float32), (geometry, references))
