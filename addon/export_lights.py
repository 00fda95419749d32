"""Blender lights → scene ``Light`` rows, read as Cycles' Blender sync reads them (``blender/light.cpp``).

Strength is color x power (sun: strength) x 2^exposure, times the light's Emission node where it has a node
tree. Point and spot radii are Blender's Radius (``shadow_soft_size``); area sizes are scaled by the object's
scale along the light's axes, as in Cycles; every light shines down its local -Z.
"""

from __future__ import annotations

import math

import numpy as np

from .core import scene as core_scene

S = core_scene


def convert_light(obj, matrix, messages) -> "S.Light | None":
    """The light of object ``obj`` at world matrix ``matrix``; None (with a warning) when it cannot be."""
    light = obj.data
    m = np.asarray(matrix, np.float64)
    exposure = 2.0 ** float(getattr(light, "exposure", 0.0))
    strength = np.asarray(light.color[:3], np.float64) * float(light.energy) * exposure
    strength = strength * _node_emission(obj.name, light, messages)
    if getattr(light, "use_temperature", False):
        messages.warnings.append(f"Light '{obj.name}': its temperature is ignored (rendered in its color)")
    if not np.isfinite(strength).all() or not np.isfinite(m).all():
        messages.warnings.append(f"Light '{obj.name}': its strength or transform is not finite; left out")
        return None
    common = dict(position=tuple(m[:3, 3]), direction=tuple(_unit(-m[:3, 2])),
                  normalize=bool(getattr(light, "normalize", True)), cast_shadow=bool(getattr(light, "use_shadow", True)),
                  camera_visible=bool(getattr(obj, "visible_camera", True)))
    for flag in ("visible_diffuse", "visible_glossy", "visible_transmission"):
        if not getattr(obj, flag, True):
            messages.warnings.append(f"Light '{obj.name}': {flag.replace('_', ' ')} off is ignored (it lights "
                                     "every kind of surface)")
    color = tuple(float(c) for c in strength)
    if light.type in ("POINT", "SPOT"):
        extra = dict(radius=max(float(light.shadow_soft_size), 0.0),
                     soft_falloff=bool(getattr(light, "use_soft_falloff", True)))
        if light.type == "SPOT":
            if getattr(light, "use_square", False):
                messages.warnings.append(f"Light '{obj.name}': a square spot is rendered round")
            return S.Light(obj.name, S.LightType.SPOT, color, spot_size=float(light.spot_size),
                           spot_blend=float(light.spot_blend), **extra, **common)
        return S.Light(obj.name, S.LightType.POINT, color, **extra, **common)
    if light.type == "SUN":
        return S.Light(obj.name, S.LightType.SUN, color, angle=max(float(light.angle), 0.0), **common)
    if light.type == "AREA":
        # The object's scale stretches the shape (a scaled square is a rectangle), as in Cycles.
        round_shape = light.shape in ("DISK", "ELLIPSE")
        size_v = light.size_y if light.shape in ("RECTANGLE", "ELLIPSE") else light.size
        return S.Light(obj.name, S.LightType.AREA, color,
                       shape=S.AreaShape.ELLIPSE if round_shape else S.AreaShape.RECTANGLE,
                       size_u=float(light.size) * float(np.linalg.norm(m[:3, 0])),
                       size_v=float(size_v) * float(np.linalg.norm(m[:3, 1])), axis_u=tuple(_unit(m[:3, 0])),
                       axis_v=tuple(_unit(m[:3, 1])), spread=float(min(max(light.spread, 0.0), math.pi)), **common)
    messages.warnings.append(f"Light '{obj.name}': {light.type.lower()} lights are not supported; left out")
    return None


def _node_emission(name: str, light, messages) -> np.ndarray:
    """The Emission node's color x strength feeding the light's output (1 without a node tree)."""
    tree = light.node_tree if getattr(light, "use_nodes", False) else None
    if tree is None:
        return np.ones(3)
    output = next((n for n in tree.nodes if n.type == "OUTPUT_LIGHT" and n.is_active_output), None) \
        or next((n for n in tree.nodes if n.type == "OUTPUT_LIGHT"), None)
    links = output.inputs["Surface"].links if output is not None else ()
    node = links[0].from_node if links else None
    if node is None or node.type != "EMISSION":
        messages.warnings.append(f"Light '{name}': its node tree is not one Emission node; rendered without it")
        return np.ones(3)
    if node.inputs["Color"].is_linked or node.inputs["Strength"].is_linked:
        messages.warnings.append(f"Light '{name}': nodes linked into its Emission node are ignored")
    return np.asarray(node.inputs["Color"].default_value[:3], np.float64) * float(node.inputs["Strength"].default_value)


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else np.array([0.0, 0.0, -1.0])
