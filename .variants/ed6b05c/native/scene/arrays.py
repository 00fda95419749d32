"""The scene model: plain numpy arrays and their invariants.

Everything the core renders arrives as a ``SceneArrays``. Units and conventions follow Cycles:
lengths in Blender units, light power in watts (point) or irradiance in W/m^2 (sun), emission and
world colors as radiance (color times strength), a scene-linear film.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from ..errors import SceneError


class ChangeKind(str, Enum):
    """What happened to a mesh since the previous frame (export → renderer)."""

    UNCHANGED = "unchanged"
    POSITIONS = "positions"  # same topology signature: refit or rebuild by policy
    SHADING = "shading"  # same geometry, other per-triangle materials or corner normals: re-upload only those
    TOPOLOGY = "topology"  # new triangles: rebuild
    ADDED = "added"


@dataclass
class MeshArrays:
    """One mesh in object space. ``key`` is stable across frames and shared by all its instances.

    positions float32 [V,3]; triangles uint32 [T,3] (vertex indices); material_indices int32 [T]
    (into ``SceneArrays.materials``); optional corner normals float32 [T,3,3], UVs float32 [T,3,2] and
    tangents float32 [T,3,4] (MikkTSpace tangent and bitangent sign, for normal maps).
    """

    key: str
    positions: np.ndarray
    triangles: np.ndarray
    material_indices: np.ndarray
    corner_normals: np.ndarray | None = None
    corner_uvs: np.ndarray | None = None
    corner_tangents: np.ndarray | None = None
    change: ChangeKind = ChangeKind.ADDED

    @property
    def triangle_count(self) -> int:
        return int(self.triangles.shape[0])

    def with_triangle_order(self, order: np.ndarray, change: ChangeKind | None = None) -> "MeshArrays":
        """This mesh with triangle i the one that was ``order[i]``, every per-triangle array with it (the
        paged layer's meshes are renumbered in page order: render/paged_layer.py); its vertices are shared."""
        take = lambda values: None if values is None else values[order]
        return dataclasses.replace(self, triangles=self.triangles[order], material_indices=self.material_indices[order],
                                   corner_normals=take(self.corner_normals), corner_uvs=take(self.corner_uvs),
                                   corner_tangents=take(self.corner_tangents),
                                   change=self.change if change is None else change)


class ClosureKind(str, Enum):
    """The shader nodes a material's closures come from (Cycles' closure types)."""

    PRINCIPLED = "principled"
    DIFFUSE = "diffuse"
    GLOSSY = "glossy"  # GGX reflection, constant Fresnel: ``base_color`` is its color
    GLASS = "glass"  # GGX reflection and refraction, dielectric Fresnel, ``base_color`` tints both
    TRANSPARENT = "transparent"  # straight through, tinted by ``base_color``
    EMISSION = "emission"  # ``emission`` only


@dataclass
class Texture:
    """An image that materials or the world read: a file (``path``; packed images are written out by the
    add-on) or ``pixels`` (float32 [H, W, C], rows bottom-up as Blender holds them), in Blender's color space
    and alpha mode, looked up with Blender's interpolation and extension (lower-case names)."""

    name: str
    path: str | None = None
    pixels: np.ndarray | None = None
    colorspace: str = "sRGB"
    alpha_mode: str = "straight"  # straight, premul, channel_packed, none
    interpolation: str = "linear"  # linear, closest, cubic (rendered linear), smart (linear)
    extension: str = "repeat"  # repeat, extend, clip, mirror
    unassociate: bool = True  # color returned straight; False: premultiplied (Cycles, when Alpha is unread)


@dataclass
class TextureInput:
    """A closure input read from a texture through the mesh's UVs: ``scale`` x the texture's ``channel``
    ("rgb", "r", "g", "b", "a" or "y", the luminance; a single channel fills all three). For "normal", the
    texture is a tangent-space normal map and ``scale[0]`` its strength; for "bump", a height map read through
    ``channel`` (Blender's Bump node), ``scale`` = (distance, negated by Invert; strength; height multiplier)."""

    texture: int  # into SceneArrays.textures
    channel: str = "rgb"
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)


TEXTURABLE_INPUTS = ("base_color", "roughness", "metallic", "alpha", "emission", "normal", "bump")


@dataclass
class WorldMap:
    """An equirectangular environment (Environment Texture node): radiance = ``strength`` x the texture in
    direction ``to_map`` @ d (the Mapping node's rotation; world directions to map directions)."""

    texture: int
    strength: tuple[float, float, float] = (1.0, 1.0, 1.0)
    to_map: np.ndarray = field(default_factory=lambda: np.eye(3))


@dataclass
class Closure:
    """One closure of a material, with the Principled BSDF's parameters in Blender's ranges and meanings
    (linear RGB colors; roughness as the UI's, squared into GGX widths by the kernel). Kinds other than
    PRINCIPLED read the fields their node has: color = ``base_color``, plus ``roughness`` and ``ior``.
    ``weight``: the mix weight Mix and Add Shader nodes give it. ``multiscatter``: energy-compensated GGX
    (Blender's default Multiscatter GGX distribution); off for plain GGX."""

    kind: ClosureKind = ClosureKind.PRINCIPLED
    weight: float = 1.0
    base_color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    metallic: float = 0.0
    roughness: float = 0.5
    ior: float = 1.5
    specular_level: float = 0.5
    specular_tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    transmission: float = 0.0
    coat_weight: float = 0.0
    coat_roughness: float = 0.03
    coat_ior: float = 1.5
    coat_tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    alpha: float = 1.0
    emission: tuple[float, float, float] = (0.0, 0.0, 0.0)  # color times strength
    multiscatter: bool = True
    textures: dict[str, TextureInput] = field(default_factory=dict)  # TEXTURABLE_INPUTS read from textures

    @property
    def transparency(self) -> np.ndarray:
        """What a shadow ray keeps passing through it (Cycles' transparent shadows)."""
        if self.kind == ClosureKind.TRANSPARENT:
            return self.weight * np.maximum(np.asarray(self.base_color, np.float64), 0.0)
        if self.kind == ClosureKind.PRINCIPLED:
            return np.full(3, self.weight * (1.0 - min(max(self.alpha, 0.0), 1.0)))
        return np.zeros(3)


@dataclass
class Material:
    """A material's closures (``closures``); without any, a diffuse surface of ``base_color`` (linear RGB)
    that emits ``emission`` (radiance: color times strength), which is what scripts and tests mostly need."""

    name: str
    base_color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    emission: tuple[float, float, float] = (0.0, 0.0, 0.0)
    closures: list[Closure] = field(default_factory=list)
    bump_map_correction: bool = True  # Cycles' material setting: glossy normals bent to reflect above the surface

    def closure_list(self) -> list[Closure]:
        if self.closures:
            return self.closures
        listed = [Closure(ClosureKind.DIFFUSE, base_color=self.base_color)]
        if max(self.emission) > 0.0:
            listed.append(Closure(ClosureKind.EMISSION, base_color=(0.0, 0.0, 0.0), emission=self.emission))
        return listed

    @property
    def total_emission(self) -> np.ndarray:
        """Emitted radiance summed over the closures (their layers' attenuation left out): what next-event
        estimation draws emissive triangles by."""
        return sum((c.weight * np.asarray(c.emission, np.float64) for c in self.closure_list()), np.zeros(3))

    @property
    def is_emissive(self) -> bool:
        return float(self.total_emission.max()) > 0.0

    @property
    def transparency(self) -> np.ndarray:
        return np.clip(sum((c.transparency for c in self.closure_list()), np.zeros(3)), 0.0, 1.0)


class LightType(str, Enum):
    POINT = "point"  # power in W; radius 0: emitted uniformly, intensity = power / (4 pi)
    SUN = "sun"  # irradiance in W/m^2 on a surface facing it; angle 0: a single direction
    SPOT = "spot"  # a point light whose cone of ``spot_size`` fades over ``spot_blend`` of it
    AREA = "area"  # power in W from one side of a square, rectangle, disk or ellipse


class AreaShape(str, Enum):
    SQUARE = "square"
    RECTANGLE = "rectangle"
    DISK = "disk"
    ELLIPSE = "ellipse"


@dataclass
class Light:
    """A Blender light in Cycles' conventions (``scene/light.cpp``). Point and spot lights of ``radius`` r > 0
    are a disk of radius r that faces the point it lights (Blender's Soft Falloff, the default) or, without
    ``soft_falloff``, a sphere; either way of radiance power / (4 pi^2 r^2). Area lights emit ``power / (pi A)``
    from their front (towards ``direction``) over the shape spanned by ``axis_u`` x ``size_u`` and ``axis_v``
    x ``size_v`` (ellipses inscribed), narrowed by ``spread`` (pi: none). Suns of ``angle`` > 0 are a disk of
    that angular diameter in the sky."""

    name: str
    type: LightType
    color: tuple[float, float, float]  # color times power (point, spot, area) or strength (sun)
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    direction: tuple[float, float, float] = (0.0, 0.0, -1.0)  # where the light travels (sun, spot axis, area front)
    radius: float = 0.0
    soft_falloff: bool = True
    spot_size: float = 0.7853981633974483  # the cone's full angle, radians
    spot_blend: float = 0.15
    angle: float = 0.0  # sun: angular diameter, radians
    shape: AreaShape = AreaShape.SQUARE
    size_u: float = 1.0
    size_v: float = 1.0
    axis_u: tuple[float, float, float] = (1.0, 0.0, 0.0)
    axis_v: tuple[float, float, float] = (0.0, 1.0, 0.0)
    spread: float = 3.141592653589793
    normalize: bool = True  # power spread over the light's size (Blender's Normalize); off: strength is radiance x pi
    cast_shadow: bool = True
    camera_visible: bool = True  # off: camera rays pass through it (it still lights the scene)


class CameraType(str, Enum):
    PERSPECTIVE = "perspective"
    ORTHOGRAPHIC = "orthographic"


class SensorFit(str, Enum):
    AUTO = "auto"
    HORIZONTAL = "horizontal"
    VERTICAL = "vertical"


@dataclass
class Camera:
    """A Blender camera: looks down its local -Z with +Y up; ``to_world`` is its 4x4 world matrix."""

    to_world: np.ndarray = field(default_factory=lambda: np.eye(4, dtype=np.float64))
    type: CameraType = CameraType.PERSPECTIVE
    lens_mm: float = 50.0
    ortho_scale: float = 7.3142857
    sensor_width_mm: float = 36.0
    sensor_height_mm: float = 24.0
    sensor_fit: SensorFit = SensorFit.AUTO
    shift_x: float = 0.0
    shift_y: float = 0.0
    clip_start: float = 0.1
    clip_end: float = 1000.0


@dataclass
class RenderSettings:
    """Resolution, samples and Cycles' light-path settings: bounce limits by kind (a path stops scattering
    once any limit is reached, and still sees the emission it hits next), and clamps of a sample's direct
    (first-vertex) and indirect contributions by their largest channel (0: off)."""

    width: int = 64
    height: int = 64
    samples: int = 16
    max_bounces: int = 8
    seed: int = 0
    filter_width: float = 1.5  # Blackman-Harris width in pixels, as Cycles' default
    pixel_aspect: float = 1.0
    diffuse_bounces: int = 1024
    glossy_bounces: int = 1024
    transmission_bounces: int = 1024
    transparent_bounces: int = 8
    clamp_direct: float = 0.0
    clamp_indirect: float = 0.0
    film_transparent: bool = False
    # Device memory for the meshes' trees and the texture tiles, in MiB (render/budget.py splits it): the static
    # meshes' trees and the tiles beyond it are paged through caches of what is left (render/paged_layer.py,
    # ooc/texture_cache.py). 0: automatic (the GPU's free memory; no limit on the CPU).
    gpu_cache_budget_mb: float = 0.0


@dataclass
class SceneArrays:
    """All a frame needs. ``instance_mesh`` int32 [N] indexes ``meshes``; ``instance_to_world`` float32 [N,3,4]."""

    meshes: list[MeshArrays] = field(default_factory=list)
    instance_mesh: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    instance_to_world: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 4), np.float32))
    materials: list[Material] = field(default_factory=lambda: [Material("default")])
    lights: list[Light] = field(default_factory=list)
    camera: Camera | None = None
    world_color: tuple[float, float, float] = (0.05, 0.05, 0.05)
    settings: RenderSettings = field(default_factory=RenderSettings)
    textures: list[Texture] = field(default_factory=list)
    world_map: WorldMap | None = None  # when set, the world is this map (world_color is then unused)

    @property
    def triangle_count(self) -> int:
        """Triangles in the scene counted per instance."""
        counts = np.array([m.triangle_count for m in self.meshes], dtype=np.int64)
        return int(counts[self.instance_mesh].sum()) if len(self.instance_mesh) else 0

    def replace(self, **changes) -> "SceneArrays":
        return dataclasses.replace(self, **changes)

    def validate(self) -> None:
        """Raise SceneError naming the first object that breaks an invariant."""
        for mesh in self.meshes:
            problem = mesh_problem(mesh, len(self.materials))
            if problem:
                raise SceneError(f"mesh '{mesh.key}'", problem)
        n = len(self.instance_mesh)
        if self.instance_to_world.shape != (n, 3, 4):
            raise SceneError("instances", f"transforms have shape {self.instance_to_world.shape}, expected ({n}, 3, 4)")
        if n and (self.instance_mesh.min() < 0 or self.instance_mesh.max() >= len(self.meshes)):
            raise SceneError("instances", "mesh index out of range")
        if n and not np.isfinite(self.instance_to_world).all():
            bad = int(np.flatnonzero(~np.isfinite(self.instance_to_world).reshape(n, -1).all(axis=1))[0])
            raise SceneError(f"instance {bad}", "transform is not finite")
        s = self.settings
        if s.width < 1 or s.height < 1:
            raise SceneError("render settings", f"resolution {s.width}x{s.height} must be at least 1x1")
        if s.samples < 1:
            raise SceneError("render settings", f"samples must be at least 1, got {s.samples}")
        for name in ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces",
                     "transparent_bounces"):
            if getattr(s, name) < 0:
                raise SceneError("render settings", f"{name} must be at least 0, got {getattr(s, name)}")
        for material in self.materials:
            for c in material.closure_list():
                values = np.r_[c.base_color, c.specular_tint, c.coat_tint, c.emission, c.weight, c.metallic,
                               c.roughness, c.ior, c.specular_level, c.transmission, c.coat_weight,
                               c.coat_roughness, c.coat_ior, c.alpha]
                if not np.isfinite(values).all():
                    raise SceneError(f"material '{material.name}'", "a closure parameter is not finite")
        for material in self.materials:
            for c in material.closure_list():
                for key, binding in c.textures.items():
                    if key not in TEXTURABLE_INPUTS:
                        raise SceneError(f"material '{material.name}'", f"input '{key}' cannot read a texture")
                    if not 0 <= binding.texture < len(self.textures):
                        raise SceneError(f"material '{material.name}'", f"texture {binding.texture} does not exist")
                    if binding.channel not in ("rgb", "r", "g", "b", "a", "y"):
                        raise SceneError(f"material '{material.name}'", f"texture channel '{binding.channel}'")
        if self.world_map is not None:
            m = np.asarray(self.world_map.to_map, np.float64)
            if not 0 <= self.world_map.texture < len(self.textures):
                raise SceneError("world", f"texture {self.world_map.texture} does not exist")
            if m.shape != (3, 3) or not np.isfinite(m).all() or not np.allclose(m @ m.T, np.eye(3), atol=1e-4):
                raise SceneError("world", "the environment's mapping must be a rotation")
            if not np.isfinite(self.world_map.strength).all():
                raise SceneError("world", "the environment's strength is not finite")
        for light in self.lights:
            values = np.r_[light.color, light.position, light.direction, light.radius, light.spot_size,
                           light.spot_blend, light.angle, light.size_u, light.size_v, light.axis_u, light.axis_v,
                           light.spread]
            if not np.isfinite(values).all():
                raise SceneError(f"light '{light.name}'", "a parameter (color, position, size...) is not finite")
            if light.type != LightType.POINT and np.linalg.norm(light.direction) == 0.0:
                raise SceneError(f"light '{light.name}'", "direction is zero")
            if light.radius < 0 or light.angle < 0 or light.size_u < 0 or light.size_v < 0:
                raise SceneError(f"light '{light.name}'", "radius, angle and sizes must not be negative")


def mesh_problem(mesh: MeshArrays, material_count: int) -> str | None:
    """The first broken invariant of ``mesh``, in words, or None. Used by validate and by export to skip."""
    p, t = mesh.positions, mesh.triangles
    if p.ndim != 2 or p.shape[1] != 3 or p.dtype != np.float32:
        return f"positions must be float32 [V,3], got {p.dtype} {p.shape}"
    if t.ndim != 2 or t.shape[1] != 3 or t.dtype != np.uint32:
        return f"triangles must be uint32 [T,3], got {t.dtype} {t.shape}"
    if t.shape[0] == 0:
        return "has no triangles"
    finite = np.isfinite(p).all(axis=1)
    if not finite.all():
        return f"{int((~finite).sum())} of {len(p)} vertices are not finite (NaN or infinite), e.g. vertex {int(np.flatnonzero(~finite)[0])}"
    if int(t.max()) >= len(p):
        return f"triangle vertex index {int(t.max())} is out of range for {len(p)} vertices"
    m = mesh.material_indices
    if m.shape != (t.shape[0],) or m.dtype != np.int32:
        return f"material_indices must be int32 [T], got {m.dtype} {m.shape}"
    if m.min() < 0 or m.max() >= material_count:
        return f"material index {int(m.max())} is out of range for {material_count} materials"
    if mesh.corner_normals is not None and mesh.corner_normals.shape != (t.shape[0], 3, 3):
        return f"corner_normals must be [T,3,3], got {mesh.corner_normals.shape}"
    if mesh.corner_uvs is not None and mesh.corner_uvs.shape != (t.shape[0], 3, 2):
        return f"corner_uvs must be [T,3,2], got {mesh.corner_uvs.shape}"
    if mesh.corner_tangents is not None and mesh.corner_tangents.shape != (t.shape[0], 3, 4):
        return f"corner_tangents must be [T,3,4], got {mesh.corner_tangents.shape}"
    for name in ("corner_normals", "corner_uvs", "corner_tangents"):
        values = getattr(mesh, name)
        if values is not None and not np.isfinite(values).all():
            return f"{name.replace('corner_', '')} are not finite (NaN or infinite)"
    return None
