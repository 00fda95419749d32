"""The Blender world → a constant color, or an equirectangular environment (``scene.WorldMap``).

The active World Output's surface is followed to a Background node. Its Color unlinked: a constant of color
x strength. Linked to an Environment Texture node (equirectangular): that image x strength, looked up in the
direction a Mapping node rotates (Vector or Point type: R v; Texture type: R^-1 v; scale and location, which
do not turn a direction into a direction, are left out with a warning). Anything else renders its socket's
own color, with a warning naming the node.
"""

from __future__ import annotations

import numpy as np

from .export_textures import TextureTable, _linked
from .core import scene as S


def convert_world(world, textures: TextureTable, messages) -> tuple[tuple, "S.WorldMap | None"]:
    """(constant color, environment map or None) of ``world``."""
    if world is None:
        return (0.0, 0.0, 0.0), None
    if not world.use_nodes or world.node_tree is None:
        return tuple(float(c) for c in world.color[:3]), None
    nodes = world.node_tree.nodes
    outputs = [n for n in nodes if n.type == "OUTPUT_WORLD"]
    output = next((n for n in outputs if n.is_active_output), outputs[0] if outputs else None)
    found = _linked(output.inputs["Surface"]) if output is not None else None
    if found is None:
        return (0.0, 0.0, 0.0), None
    background, _ = found
    if background.type != "BACKGROUND":
        messages.warnings.append(f"World '{world.name}': {background.bl_label} is not supported; the world is black")
        return (0.0, 0.0, 0.0), None
    strength_socket = background.inputs["Strength"]
    if strength_socket.is_linked:
        messages.warnings.append(f"World '{world.name}': a linked Strength is read as its own value")
    strength = float(strength_socket.default_value)
    color_socket = background.inputs["Color"]
    color = tuple(float(c) * strength for c in color_socket.default_value[:3])
    source = _linked(color_socket)
    if source is None:
        return color, None
    node, _ = source
    if node.type != "TEX_ENVIRONMENT" or node.image is None:
        messages.warnings.append(f"World '{world.name}': {node.bl_label} feeding the background is not supported; "
                                 "its color is used")
        return color, None
    if node.projection != "EQUIRECTANGULAR":
        messages.warnings.append(f"World '{world.name}': {node.projection.lower()} projection is read as "
                                 "equirectangular")
    to_map = _mapping_rotation(world.name, node, messages)
    return color, S.WorldMap(textures.index(node), (strength,) * 3, to_map)


def _mapping_rotation(name: str, node, messages) -> np.ndarray:
    vector = _linked(node.inputs["Vector"])
    if vector is None:
        return np.eye(3)
    mapping, _ = vector
    if mapping.type != "MAPPING":
        if mapping.type != "TEX_COORD":
            messages.warnings.append(f"World '{name}': {mapping.bl_label} before the environment is left out")
        return np.eye(3)
    from mathutils import Euler

    inputs = mapping.inputs
    rotation = np.array(Euler(tuple(inputs["Rotation"].default_value), "XYZ").to_matrix(), np.float64)
    scale = np.asarray(inputs["Scale"].default_value[:3], np.float64) if "Scale" in inputs else np.ones(3)
    location = np.asarray(inputs["Location"].default_value[:3], np.float64) if "Location" in inputs else np.zeros(3)
    if not np.allclose(scale, 1.0) or (mapping.vector_type == "POINT" and not np.allclose(location, 0.0)):
        messages.warnings.append(f"World '{name}': the Mapping node's scale and location are left out (only its "
                                 "rotation turns the environment)")
    return rotation.T if mapping.vector_type == "TEXTURE" else rotation
