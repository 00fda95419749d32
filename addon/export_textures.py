"""Image Texture nodes feeding shader inputs → scene ``Texture`` rows and ``TextureInput`` bindings.

A shader input is followed back through the nodes Lantern evaluates exactly: an Image Texture (its Color or
Alpha output) read through the mesh's UV map, optionally through Separate Color (one channel: the glTF
importer's metallic-roughness maps), a Mix node multiplying it by a constant color, or a Math node
multiplying it by a constant; a Normal input through a tangent-space Normal Map node. The result is
``scale x channel(texture)``. Any other node feeding an input leaves the socket's own value, and the material's
warning names the node type.

Images: a file on disk is read where it lies (Blender's path made absolute); a packed image is written once
to the texture cache under its hash; a generated or edited image in memory is sent as pixels.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from .core import _im, _pkg
from .core import scene as S

texture_cache = _im(f"{_pkg}.texture.mip_cache")

INTERPOLATION = {"Linear": "linear", "Closest": "closest", "Cubic": "cubic", "Smart": "smart"}


class TextureTable:
    """The scene's textures, each image and sampling setting once."""

    def __init__(self):
        self.textures: list = []
        self._index: dict[tuple, int] = {}

    def index(self, node) -> int:
        image = node.image
        # Cycles returns an image's color premultiplied when nothing reads its Alpha output
        alpha_used = "Alpha" in node.outputs and node.outputs["Alpha"].is_linked
        key = (image.name_full, image.colorspace_settings.name, image.alpha_mode,
               INTERPOLATION.get(node.interpolation, "linear"), getattr(node, "extension", "REPEAT").lower(),
               alpha_used or "Alpha" not in node.outputs)
        if key not in self._index:
            self._index[key] = len(self.textures)
            self.textures.append(_texture(image, key[3], key[4], key[5]))
        return self._index[key]


def _texture(image, interpolation: str, extension: str, unassociate: bool) -> "S.Texture":
    path, pixels = image_source(image)
    return S.Texture(image.name_full, path=path, pixels=pixels, colorspace=image.colorspace_settings.name,
                     alpha_mode=image.alpha_mode.lower(), interpolation=interpolation, extension=extension,
                     unassociate=unassociate)


def image_source(image) -> tuple[str | None, np.ndarray | None]:
    """(path, None) for files and packed images, (None, pixels) for images that live only in memory."""
    import bpy

    if image.packed_file is not None:
        data = bytes(image.packed_file.data)
        suffix = Path(image.filepath_raw or image.name).suffix or ".png"
        folder = packed_folder()
        target = folder / (hashlib.sha1(data).hexdigest() + suffix)
        if not target.exists():
            temporary = target.with_suffix(f".{os.getpid()}.tmp")
            temporary.write_bytes(data)
            os.replace(temporary, target)
        return str(target), None
    if image.source in ("FILE", "SEQUENCE", "TILED") and image.filepath_raw:
        return bpy.path.abspath(image.filepath_raw, library=image.library), None
    if image.has_data and image.size[0] > 0 and image.size[1] > 0:
        width, height = image.size
        channels = image.channels
        pixels = np.empty(width * height * channels, np.float32)
        image.pixels.foreach_get(pixels)
        return None, pixels.reshape(height, width, channels)
    return str(image.filepath_raw or image.name), None  # nothing to read: the core renders it magenta


def packed_folder() -> Path:
    folder = texture_cache.cache_dir() / "packed"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _linked(socket):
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


class InputReader:
    """Reads shader inputs as (constant, binding or None), recording what it could not evaluate."""

    def __init__(self, textures: TextureTable, notes):
        self.textures = textures
        self.notes = notes
        self.uv_maps: set[str] = set()

    def color(self, node, name: str, default) -> tuple[tuple, "S.TextureInput | None"]:
        socket = node.inputs.get(name)
        if socket is None:
            return tuple(default), None
        return tuple(float(c) for c in socket.default_value[:3]), self._binding(socket)

    def scalar(self, node, name: str, default: float) -> tuple[float, "S.TextureInput | None"]:
        socket = node.inputs.get(name)
        if socket is None:
            return default, None
        binding = self._binding(socket)
        if binding is not None and binding.channel == "rgb":  # a color into a scalar: Cycles takes its luminance
            binding = S.TextureInput(binding.texture, "y", binding.scale)
        return float(socket.default_value), binding

    def _binding(self, socket) -> "S.TextureInput | None":
        """The texture a linked socket reads, or None (unlinked, or through nodes it cannot follow: noted)."""
        found = _linked(socket)
        if found is None:
            return None
        binding = self._follow(*found, np.ones(3))
        if binding is None:
            self.notes.ignored.add(found[0].bl_label or found[0].type)
        return binding

    def normal(self, node, name: str = "Normal") -> dict:
        """The bindings a Normal input carries: "normal" (a tangent-space Normal Map) and "bump" (a Bump
        node's height map, on top of the normal map feeding its own Normal input)."""
        socket = node.inputs.get(name)
        found = _linked(socket) if socket is not None else None
        if found is None:
            return {}
        source, _ = found
        if source.type == "NORMAL_MAP":
            binding = self._normal_map(source)
            return {"normal": binding} if binding is not None else {}
        if source.type == "BUMP":
            out = self.normal(source, "Normal")
            out.pop("bump", None)
            height = _linked(source.inputs["Height"])
            binding = self._follow(*height, np.ones(3)) if height else None
            if binding is None:
                if height:
                    self.notes.ignored.add(height[0].bl_label or height[0].type)
                return out
            for socket_name in ("Strength", "Distance"):
                if source.inputs[socket_name].is_linked:
                    self.notes.notes.append(f"a linked Bump {socket_name} is read as its own value")
            distance = float(source.inputs["Distance"].default_value) * (-1.0 if source.invert else 1.0)
            channel = "y" if binding.channel == "rgb" else binding.channel
            strength = float(source.inputs["Strength"].default_value)
            out["bump"] = S.TextureInput(binding.texture, channel, (distance, strength, float(binding.scale[0])))
            return out
        self.notes.ignored.add(source.bl_label or source.type)
        return {}

    def _normal_map(self, source):
        if source.space != "TANGENT":
            self.notes.notes.append(f"Normal Map space {source.space} is not supported: left out")
            return None
        strength_socket = source.inputs["Strength"]
        if strength_socket.is_linked:
            self.notes.notes.append("a linked Normal Map strength is read as its own value")
        if source.uv_map:
            self.uv_maps.add(source.uv_map)
        color = _linked(source.inputs["Color"])
        binding = self._follow(*color, np.ones(3)) if color else None
        if binding is None or binding.channel != "rgb":
            if color:
                self.notes.ignored.add(color[0].bl_label or color[0].type)
            return None
        return S.TextureInput(binding.texture, "rgb", (float(strength_socket.default_value),) * 3)

    def _follow(self, node, socket, scale: np.ndarray, channel: str | None = None):
        """A binding for the value ``socket`` of ``node`` outputs, times ``scale``; None if not evaluable."""
        kind = node.type
        if kind == "TEX_IMAGE":
            if node.image is None:
                return None
            self._vector(node)
            picked = "a" if socket.name == "Alpha" else (channel or "rgb")
            if socket.name == "Alpha" and channel is not None:
                return None
            return S.TextureInput(self.textures.index(node), picked, tuple(float(x) for x in scale))
        if kind in ("SEPARATE_COLOR", "SEPRGB") and channel is None:
            if getattr(node, "mode", "RGB") != "RGB":
                return None
            picked = {"Red": "r", "Green": "g", "Blue": "b", "R": "r", "G": "g", "B": "b"}.get(socket.name)
            source = _linked(node.inputs[0])
            return self._follow(*source, scale, picked) if picked and source else None
        if kind == "MIX" and getattr(node, "data_type", "") == "RGBA" and node.blend_type == "MULTIPLY":
            return self._multiply(node.inputs["Factor"], node.inputs[6], node.inputs[7], scale, channel, True)
        if kind == "MIX_RGB" and node.blend_type == "MULTIPLY":
            return self._multiply(node.inputs["Fac"], node.inputs[1], node.inputs[2], scale, channel, True)
        if kind == "MATH" and node.operation == "MULTIPLY":
            return self._multiply(None, node.inputs[0], node.inputs[1], scale, channel, False)
        return None

    def _multiply(self, factor, a, b, scale, channel, is_color: bool):
        """mix(A, A x B, fac) = A x ((1 - fac) + fac x B), with one side a texture and the other constant."""
        if factor is not None and factor.is_linked:
            return None
        fac = float(factor.default_value) if factor is not None else 1.0
        for textured, constant in ((a, b), (b, a)):
            found = _linked(textured)
            if found is None or constant.is_linked:
                continue
            value = np.asarray(constant.default_value[:3] if is_color else [constant.default_value] * 3, np.float64)
            return self._follow(*found, scale * ((1.0 - fac) + fac * value), channel)
        return None

    def _vector(self, node) -> None:
        vector = _linked(node.inputs["Vector"])
        if vector is None:
            return
        source, out = vector
        if source.type == "UVMAP":
            if source.uv_map:
                self.uv_maps.add(source.uv_map)
        elif not (source.type == "TEX_COORD" and out.name == "UV"):
            self.notes.notes.append(f"texture coordinates from {source.bl_label} are read as the UV map")
