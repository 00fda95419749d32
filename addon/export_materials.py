"""Blender materials → Lantern's closures (``native.scene.Closure``), read from the node tree as Cycles reads it.

The surface socket of the active Material Output is followed back through Mix Shader (weights ``1 - fac``
and ``fac``) and Add Shader nodes (both at the same weight) and reroutes, down to shader nodes: Principled,
Diffuse, Glossy, Glass, Transparent and Emission BSDFs become closures of their own (their unlinked socket
values; texture inputs are read by the texture export). Anything else is rendered by its closest supported
closure, and one warning per material names the node types it left out or approximated.
"""

from __future__ import annotations

from .core import scene as S

MULTISCATTER = "MULTI_GGX"
# Approximations for nodes Lantern has no closure for: (closure kind, which input gives the color).
APPROXIMATED = {"BSDF_TRANSLUCENT": (S.ClosureKind.DIFFUSE, "Color"),
                "BSDF_SHEEN": (S.ClosureKind.DIFFUSE, "Color"),
                "SUBSURFACE_SCATTERING": (S.ClosureKind.DIFFUSE, "Color"),
                "BSDF_REFRACTION": (S.ClosureKind.GLASS, "Color"),
                "BSDF_TOON": (S.ClosureKind.DIFFUSE, "Color"),
                "BSDF_HAIR": (S.ClosureKind.DIFFUSE, "Color"),
                "BSDF_HAIR_PRINCIPLED": (S.ClosureKind.DIFFUSE, "Color"),
                "BSDF_RAY_PORTAL": (S.ClosureKind.TRANSPARENT, "Color"),
                "BSDF_METALLIC": (S.ClosureKind.GLOSSY, "Base Color")}
MAX_DEPTH = 64  # nested mix and add shaders followed before a tree is judged cyclic


class MaterialNotes:
    """What one material's conversion left out or approximated: node types, then other notes."""

    def __init__(self):
        self.ignored: set[str] = set()
        self.notes: list[str] = []

    def message(self, name: str) -> str | None:
        parts = []
        if self.ignored:
            parts.append("nodes not supported, rendered by their closest closure or left out: "
                         + ", ".join(sorted(self.ignored)))
        parts += self.notes
        return f"Material '{name}': " + "; ".join(parts) if parts else None


def convert_material(material, messages) -> "S.Material":
    """The material's closures; a material without nodes is a diffuse surface of its viewport color."""
    name = material.name_full
    notes = MaterialNotes()
    closures = []
    output = _active_output(material)
    if output is None:
        closures = [S.Closure(S.ClosureKind.DIFFUSE, base_color=tuple(material.diffuse_color[:3]))]
    elif output.inputs["Surface"].is_linked:
        link = output.inputs["Surface"].links[0]
        closures = _closures(link.from_node, link.from_socket, 1.0, notes, 0)
    message = notes.message(name)
    if message:
        messages.warnings.append(message)
    return S.Material(name, closures=closures or [S.Closure(S.ClosureKind.EMISSION, weight=0.0)])


def _active_output(material):
    if not material.use_nodes or material.node_tree is None:
        return None
    outputs = [n for n in material.node_tree.nodes if n.type == "OUTPUT_MATERIAL"]
    return next((n for n in outputs if n.is_active_output), outputs[0] if outputs else None)


def _linked(socket):
    """(node, socket) feeding ``socket``, through reroutes; None when unlinked or muted."""
    if not socket.is_linked:
        return None
    link = socket.links[0]
    node, out = link.from_node, link.from_socket
    while node.type == "REROUTE":
        if not node.inputs[0].is_linked:
            return None
        link = node.inputs[0].links[0]
        node, out = link.from_node, link.from_socket
    return None if node.mute else (node, out)


def _closures(node, socket, weight: float, notes: MaterialNotes, depth: int) -> list:
    if depth > MAX_DEPTH or weight <= 0.0:
        return []
    kind = node.type
    if kind == "REROUTE":
        found = _linked(node.inputs[0])
        return _closures(*found, weight, notes, depth + 1) if found else []
    if kind == "MIX_SHADER":
        fac = min(max(_float(node.inputs[0], 0.5, notes, "Mix Shader factor"), 0.0), 1.0)
        out = []
        for shader_input, share in ((node.inputs[1], 1.0 - fac), (node.inputs[2], fac)):
            found = _linked(shader_input)
            if found:
                out += _closures(*found, weight * share, notes, depth + 1)
        return out
    if kind == "ADD_SHADER":
        out = []
        for shader_input in node.inputs[:2]:
            found = _linked(shader_input)
            if found:
                out += _closures(*found, weight, notes, depth + 1)
        return out
    convert = CONVERTERS.get(kind)
    if convert is not None:
        return [convert(node, weight, notes)]
    notes.ignored.add(node.bl_label or kind)
    approximation = APPROXIMATED.get(kind)
    if approximation is None:
        return []
    closure_kind, color_input = approximation
    return [S.Closure(closure_kind, weight, base_color=_color(node, color_input, (0.8, 0.8, 0.8), notes),
                      roughness=_float(node.inputs.get("Roughness"), 0.0, notes), ior=_float(node.inputs.get("IOR"),
                                                                                              1.5, notes))]


def _color(node, name: str, default, notes: MaterialNotes) -> tuple[float, float, float]:
    socket = node.inputs.get(name)
    if socket is None:
        return tuple(default)
    if socket.is_linked:
        notes.notes.append(f"'{name}' of {node.bl_label} is linked to nodes not evaluated; its own value is used")
    return tuple(float(c) for c in socket.default_value[:3])


def _float(socket, default: float, notes: MaterialNotes, label: str | None = None) -> float:
    if socket is None:
        return default
    if socket.is_linked:
        notes.notes.append(f"'{label or socket.name}' is linked to nodes not evaluated; its own value is used")
    return float(socket.default_value)


def _distribution(node) -> bool:
    return getattr(node, "distribution", MULTISCATTER) == MULTISCATTER


def _principled(node, weight: float, notes: MaterialNotes) -> "S.Closure":
    value = lambda name, default: _float(node.inputs.get(name), default, notes)
    for name, label in (("Subsurface Weight", "subsurface"), ("Sheen Weight", "sheen"), ("Anisotropic", "anisotropy"),
                        ("Thin Film Thickness", "thin film"), ("Diffuse Roughness", "diffuse roughness")):
        if value(name, 0.0) > 0.0:
            notes.notes.append(f"Principled {label} is not supported: left out")
    strength = value("Emission Strength", 0.0)
    emission = tuple(c * strength for c in _color(node, "Emission Color", (1.0, 1.0, 1.0), notes))
    return S.Closure(
        S.ClosureKind.PRINCIPLED, weight, base_color=_color(node, "Base Color", (0.8, 0.8, 0.8), notes),
        metallic=value("Metallic", 0.0), roughness=value("Roughness", 0.5), ior=value("IOR", 1.5),
        specular_level=value("Specular IOR Level", 0.5), specular_tint=_color(node, "Specular Tint", (1, 1, 1), notes),
        transmission=value("Transmission Weight", 0.0), coat_weight=value("Coat Weight", 0.0),
        coat_roughness=value("Coat Roughness", 0.03), coat_ior=value("Coat IOR", 1.5),
        coat_tint=_color(node, "Coat Tint", (1, 1, 1), notes), alpha=value("Alpha", 1.0), emission=emission,
        multiscatter=_distribution(node))


def _diffuse(node, weight: float, notes: MaterialNotes) -> "S.Closure":
    if _float(node.inputs.get("Roughness"), 0.0, notes) > 0.0:
        notes.notes.append("Diffuse BSDF roughness (Oren-Nayar) is rendered as Lambertian")
    return S.Closure(S.ClosureKind.DIFFUSE, weight, base_color=_color(node, "Color", (0.8, 0.8, 0.8), notes))


def _glossy(node, weight: float, notes: MaterialNotes) -> "S.Closure":
    if getattr(node, "distribution", MULTISCATTER) not in (MULTISCATTER, "GGX"):
        notes.notes.append(f"Glossy BSDF distribution {node.distribution} is rendered as GGX")
    if _float(node.inputs.get("Anisotropy"), 0.0, notes) != 0.0:
        notes.notes.append("Glossy BSDF anisotropy is not supported: left out")
    return S.Closure(S.ClosureKind.GLOSSY, weight, base_color=_color(node, "Color", (0.8, 0.8, 0.8), notes),
                     roughness=_float(node.inputs.get("Roughness"), 0.5, notes), multiscatter=_distribution(node))


def _glass(node, weight: float, notes: MaterialNotes) -> "S.Closure":
    if getattr(node, "distribution", MULTISCATTER) not in (MULTISCATTER, "GGX"):
        notes.notes.append(f"Glass BSDF distribution {node.distribution} is rendered as GGX")
    return S.Closure(S.ClosureKind.GLASS, weight, base_color=_color(node, "Color", (1.0, 1.0, 1.0), notes),
                     roughness=_float(node.inputs.get("Roughness"), 0.0, notes),
                     ior=_float(node.inputs.get("IOR"), 1.5, notes), multiscatter=_distribution(node))


def _transparent(node, weight: float, notes: MaterialNotes) -> "S.Closure":
    return S.Closure(S.ClosureKind.TRANSPARENT, weight, base_color=_color(node, "Color", (1.0, 1.0, 1.0), notes))


def _emission(node, weight: float, notes: MaterialNotes) -> "S.Closure":
    strength = _float(node.inputs.get("Strength"), 1.0, notes)
    color = _color(node, "Color", (1.0, 1.0, 1.0), notes)
    return S.Closure(S.ClosureKind.EMISSION, weight, base_color=(0.0, 0.0, 0.0),
                     emission=tuple(c * strength for c in color))


CONVERTERS = {"BSDF_PRINCIPLED": _principled, "BSDF_DIFFUSE": _diffuse, "BSDF_GLOSSY": _glossy,
              "BSDF_ANISOTROPIC": _glossy, "BSDF_GLASS": _glass, "BSDF_TRANSPARENT": _transparent,
              "EMISSION": _emission}
