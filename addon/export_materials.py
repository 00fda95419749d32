"""Blender materials → Lantern's closures (``native.scene.Closure``), read from the node tree as Cycles reads it.

The surface socket of the active Material Output is followed back through Mix Shader (weights ``1 - fac``
and ``fac``) and Add Shader nodes (both at the same weight) and reroutes, down to shader nodes: Principled,
Diffuse, Glossy, Glass, Transparent and Emission BSDFs become closures of their own, their inputs constants
or image textures (``export_textures``). Anything else is rendered by its closest supported closure, and
one warning per material names the node types it left out or approximated.
"""

from __future__ import annotations

from .core import scene as S
from .export_textures import InputReader, TextureTable, _linked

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


def convert_material(material, messages, textures: TextureTable | None = None) -> "S.Material":
    """The material's closures; a material without nodes is a diffuse surface of its viewport color.
    Textures it reads are added to ``textures`` (the scene's table)."""
    name = material.name_full
    notes = MaterialNotes()
    reader = InputReader(textures if textures is not None else TextureTable(), notes)
    closures = []
    output = _active_output(material)
    if output is None:
        closures = [S.Closure(S.ClosureKind.DIFFUSE, base_color=tuple(material.diffuse_color[:3]))]
    elif output.inputs["Surface"].is_linked:
        link = output.inputs["Surface"].links[0]
        closures = _closures(link.from_node, link.from_socket, 1.0, reader, 0)
    message = notes.message(name)
    if message:
        messages.warnings.append(message)
    correction = bool(getattr(getattr(material, "cycles", None), "use_bump_map_correction", True))
    return S.Material(name, closures=closures or [S.Closure(S.ClosureKind.EMISSION, weight=0.0)],
                      bump_map_correction=correction)


def _active_output(material):
    if not material.use_nodes or material.node_tree is None:
        return None
    outputs = [n for n in material.node_tree.nodes if n.type == "OUTPUT_MATERIAL"]
    return next((n for n in outputs if n.is_active_output), outputs[0] if outputs else None)


def _closures(node, socket, weight: float, reader: InputReader, depth: int) -> list:
    if depth > MAX_DEPTH or weight <= 0.0:
        return []
    kind = node.type
    if kind == "REROUTE":
        found = _linked(node.inputs[0])
        return _closures(*found, weight, reader, depth + 1) if found else []
    if kind == "MIX_SHADER":
        fac = min(max(_float(node.inputs[0], 0.5, reader.notes, "Mix Shader factor"), 0.0), 1.0)
        out = []
        for shader_input, share in ((node.inputs[1], 1.0 - fac), (node.inputs[2], fac)):
            found = _linked(shader_input)
            if found:
                out += _closures(*found, weight * share, reader, depth + 1)
        return out
    if kind == "ADD_SHADER":
        out = []
        for shader_input in node.inputs[:2]:
            found = _linked(shader_input)
            if found:
                out += _closures(*found, weight, reader, depth + 1)
        return out
    convert = CONVERTERS.get(kind)
    if convert is not None:
        return [convert(node, weight, reader)]
    notes = reader.notes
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


def _bind(textures: dict, key: str, binding) -> None:
    if binding is not None:
        textures[key] = binding


def _principled(node, weight: float, reader: InputReader) -> "S.Closure":
    notes = reader.notes
    value = lambda name, default: _float(node.inputs.get(name), default, notes)
    for name, label in (("Subsurface Weight", "subsurface"), ("Sheen Weight", "sheen"), ("Anisotropic", "anisotropy"),
                        ("Thin Film Thickness", "thin film"), ("Diffuse Roughness", "diffuse roughness")):
        if value(name, 0.0) > 0.0:
            notes.notes.append(f"Principled {label} is not supported: left out")
    textures = {}
    base_color, binding = reader.color(node, "Base Color", (0.8, 0.8, 0.8))
    _bind(textures, "base_color", binding)
    roughness, binding = reader.scalar(node, "Roughness", 0.5)
    _bind(textures, "roughness", binding)
    metallic, binding = reader.scalar(node, "Metallic", 0.0)
    _bind(textures, "metallic", binding)
    alpha, binding = reader.scalar(node, "Alpha", 1.0)
    _bind(textures, "alpha", binding)
    textures.update(reader.normal(node))
    strength = value("Emission Strength", 0.0)
    emission_color, binding = reader.color(node, "Emission Color", (1.0, 1.0, 1.0))
    emission = tuple(c * strength for c in emission_color)
    if binding is not None and strength > 0.0:
        # the light sampler draws the triangle by its texture's scale (the texture read as white)
        textures["emission"] = S.TextureInput(binding.texture, binding.channel,
                                              tuple(c * strength for c in binding.scale))
        emission = textures["emission"].scale
    return S.Closure(
        S.ClosureKind.PRINCIPLED, weight, base_color=base_color, metallic=metallic, roughness=roughness,
        ior=value("IOR", 1.5), specular_level=value("Specular IOR Level", 0.5),
        specular_tint=_color(node, "Specular Tint", (1, 1, 1), notes), transmission=value("Transmission Weight", 0.0),
        coat_weight=value("Coat Weight", 0.0), coat_roughness=value("Coat Roughness", 0.03),
        coat_ior=value("Coat IOR", 1.5), coat_tint=_color(node, "Coat Tint", (1, 1, 1), notes), alpha=alpha,
        emission=emission, multiscatter=_distribution(node), textures=textures)


def _colored(node, reader: InputReader, default, roughness_default: float | None = None) -> tuple:
    """(color, roughness, texture bindings) of a Diffuse, Glossy, Glass or Transparent node."""
    textures = {}
    color, binding = reader.color(node, "Color", default)
    _bind(textures, "base_color", binding)
    roughness = 0.0
    if roughness_default is not None:
        roughness, binding = reader.scalar(node, "Roughness", roughness_default)
        _bind(textures, "roughness", binding)
    textures.update(reader.normal(node))
    return color, roughness, textures


def _diffuse(node, weight: float, reader: InputReader) -> "S.Closure":
    if _float(node.inputs.get("Roughness"), 0.0, reader.notes) > 0.0:
        reader.notes.notes.append("Diffuse BSDF roughness (Oren-Nayar) is rendered as Lambertian")
    color, _, textures = _colored(node, reader, (0.8, 0.8, 0.8))
    return S.Closure(S.ClosureKind.DIFFUSE, weight, base_color=color, textures=textures)


def _glossy(node, weight: float, reader: InputReader) -> "S.Closure":
    notes = reader.notes
    if getattr(node, "distribution", MULTISCATTER) not in (MULTISCATTER, "GGX"):
        notes.notes.append(f"Glossy BSDF distribution {node.distribution} is rendered as GGX")
    if _float(node.inputs.get("Anisotropy"), 0.0, notes) != 0.0:
        notes.notes.append("Glossy BSDF anisotropy is not supported: left out")
    color, roughness, textures = _colored(node, reader, (0.8, 0.8, 0.8), 0.5)
    return S.Closure(S.ClosureKind.GLOSSY, weight, base_color=color, roughness=roughness,
                     multiscatter=_distribution(node), textures=textures)


def _glass(node, weight: float, reader: InputReader) -> "S.Closure":
    if getattr(node, "distribution", MULTISCATTER) not in (MULTISCATTER, "GGX"):
        reader.notes.notes.append(f"Glass BSDF distribution {node.distribution} is rendered as GGX")
    color, roughness, textures = _colored(node, reader, (1.0, 1.0, 1.0), 0.0)
    return S.Closure(S.ClosureKind.GLASS, weight, base_color=color, roughness=roughness,
                     ior=_float(node.inputs.get("IOR"), 1.5, reader.notes), multiscatter=_distribution(node),
                     textures=textures)


def _transparent(node, weight: float, reader: InputReader) -> "S.Closure":
    color, _, textures = _colored(node, reader, (1.0, 1.0, 1.0))
    textures.pop("normal", None)
    textures.pop("bump", None)
    return S.Closure(S.ClosureKind.TRANSPARENT, weight, base_color=color, textures=textures)


def _emission(node, weight: float, reader: InputReader) -> "S.Closure":
    strength = _float(node.inputs.get("Strength"), 1.0, reader.notes)
    color, binding = reader.color(node, "Color", (1.0, 1.0, 1.0))
    textures = {}
    emission = tuple(c * strength for c in color)
    if binding is not None:
        textures["emission"] = S.TextureInput(binding.texture, binding.channel,
                                              tuple(c * strength for c in binding.scale))
        emission = textures["emission"].scale
    return S.Closure(S.ClosureKind.EMISSION, weight, base_color=(0.0, 0.0, 0.0), emission=emission,
                     textures=textures)


CONVERTERS = {"BSDF_PRINCIPLED": _principled, "BSDF_DIFFUSE": _diffuse, "BSDF_GLOSSY": _glossy,
              "BSDF_ANISOTROPIC": _glossy, "BSDF_GLASS": _glass, "BSDF_TRANSPARENT": _transparent,
              "EMISSION": _emission}
