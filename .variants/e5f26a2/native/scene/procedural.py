"""Deterministic procedural scenes for tests, benchmarks and the demo when Blender is absent."""

from __future__ import annotations

import numpy as np

from .arrays import Camera, ChangeKind, Closure, ClosureKind, Light, LightType, Material, MeshArrays, RenderSettings, \
    SceneArrays, Texture, TextureInput, WorldMap


def quad(corner: np.ndarray, edge_u: np.ndarray, edge_v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.array([corner, corner + edge_u, corner + edge_u + edge_v, corner + edge_v], np.float32)
    return p, np.array([[0, 1, 2], [0, 2, 3]], np.uint32)


def merge(parts: list[tuple[np.ndarray, np.ndarray, int]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenate (positions, triangles, material) parts into one mesh's arrays."""
    positions, triangles, materials, base = [], [], [], 0
    for p, t, m in parts:
        positions.append(p)
        triangles.append(t + base)
        materials.append(np.full(len(t), m, np.int32))
        base += len(p)
    return np.concatenate(positions), np.concatenate(triangles).astype(np.uint32), np.concatenate(materials)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """A Blender camera matrix (looking down local -Z, +Y up) at ``eye`` facing ``target``."""
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, np.cross(back, right), back, eye
    return m


CORNELL_MATERIALS = [Material("white", (0.8, 0.8, 0.8)), Material("red", (0.8, 0.1, 0.1)),
                     Material("green", (0.1, 0.8, 0.1)), Material("emitter", (0.0, 0.0, 0.0), (4.0, 3.6, 3.0))]


def cornell_box(width: int = 64, height: int = 64, samples: int = 16) -> SceneArrays:
    """A 2 m box open towards the camera (-Y): diffuse walls, two blocks, an emissive quad below the
    ceiling, a point light and a sun through the open side. Matches blend_scenes/make_cornell.py."""
    v = np.array
    parts = [
        (*quad(v([-1, -1, 0.0]), v([2, 0, 0.0]), v([0, 2, 0.0])), 0),  # floor
        (*quad(v([-1, -1, 2.0]), v([0, 2, 0.0]), v([2, 0, 0.0])), 0),  # ceiling
        (*quad(v([-1, 1, 0.0]), v([2, 0, 0.0]), v([0, 0, 2.0])), 0),  # back
        (*quad(v([-1, -1, 0.0]), v([0, 0, 2.0]), v([0, 2, 0.0])), 1),  # left, red
        (*quad(v([1, -1, 0.0]), v([0, 2, 0.0]), v([0, 0, 2.0])), 2),  # right, green
    ]
    box_p, box_t, box_m = merge(parts)
    light_p, light_t = quad(v([-0.3, -0.3, 1.98]), v([0.6, 0, 0.0]), v([0, 0.6, 0.0]))
    block_p, block_t = box_mesh(v([0.6, 0.6, 1.2]))
    meshes = [
        MeshArrays("walls", box_p, box_t, box_m),
        MeshArrays("emitter", light_p, light_t, np.full(2, 3, np.int32)),
        MeshArrays("block", block_p, block_t, np.zeros(len(block_t), np.int32)),
    ]
    tall = _translate_rotate((-0.35, 0.3, 0.6), 0.3)
    short = _translate_rotate((0.4, -0.3, 0.3), -0.25) @ np.diag([1.0, 1.0, 0.5, 1.0])
    instances = np.array([np.eye(4)[:3], np.eye(4)[:3], tall[:3], short[:3]], np.float32)
    camera = Camera(to_world=look_at((0.0, -4.2, 1.0), (0.0, 0.0, 1.0)), lens_mm=40.0)
    lights = [Light("point", LightType.POINT, (60.0, 60.0, 60.0), position=(0.5, -0.5, 1.5)),
              Light("sun", LightType.SUN, (1.5, 1.4, 1.2), direction=(0.3, 0.8, -0.5))]
    return SceneArrays(meshes, np.array([0, 1, 2, 2], np.int32), instances, list(CORNELL_MATERIALS), lights,
                       camera, (0.02, 0.02, 0.03),
                       RenderSettings(width=width, height=height, samples=samples, max_bounces=8))


def material_box(width: int = 64, height: int = 64, samples: int = 16) -> SceneArrays:
    """The Cornell box with a glass ball (smooth normals), a cut-out ball (alpha 0.4), a metal ball and an
    area light added: every kernel feature but textures and the environment map."""
    base = cornell_box(width, height, samples)
    materials = list(base.materials) + [
        Material("glass", closures=[Closure(ClosureKind.GLASS, base_color=(1, 1, 1), ior=1.45, roughness=0.05)]),
        Material("cutout", closures=[Closure(base_color=(0.8, 0.3, 0.2), alpha=0.4, roughness=0.4)]),
        Material("metal", closures=[Closure(base_color=(0.9, 0.8, 0.5), metallic=1.0, roughness=0.2)]),
    ]
    p, t = uv_sphere(16, 32, 0.3)
    normals = (p[t] / np.linalg.norm(p[t], axis=2, keepdims=True)).astype(np.float32)
    first = len(base.materials)
    balls = [MeshArrays("glass_ball", p, t, np.full(len(t), first, np.int32), corner_normals=normals),
             MeshArrays("cutout_ball", p, t, np.full(len(t), first + 1, np.int32)),
             MeshArrays("metal_ball", p, t, np.full(len(t), first + 2, np.int32), corner_normals=normals)]
    moved = np.repeat(np.eye(4, dtype=np.float32)[None, :3], 3, axis=0)
    moved[:, :, 3] = [(0.3, -0.5, 0.4), (-0.4, -0.6, 1.5), (-0.5, -0.4, 0.35)]
    meshes = list(base.meshes) + balls
    area = Light("area", LightType.AREA, (40.0, 30.0, 20.0), position=(0.6, 0.2, 1.9), size_u=0.3, size_v=0.3)
    return base.replace(meshes=meshes, instance_to_world=np.concatenate([base.instance_to_world, moved]),
                        instance_mesh=np.concatenate([base.instance_mesh, np.arange(3, 6)]).astype(np.int32),
                        materials=materials, lights=list(base.lights) + [area])


def _translate_rotate(t, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = t
    return m


def noise_texture(size: int, seed: int, channels: int = 4) -> np.ndarray:
    """A deterministic float32 [size, size, channels] image in [0, 1]: value noise at four octaves, so every
    MIP level differs from the next."""
    rng = np.random.default_rng(seed)
    image = np.zeros((size, size, channels))
    for octave in range(4):
        cells = max(2, size >> (5 - octave))
        grid = rng.uniform(0, 1, (cells, cells, channels))
        image += np.kron(grid, np.ones((-(-size // cells),) * 2 + (1,)))[:size, :size] / 2 ** (octave + 1)
    return np.clip(image / 0.9375, 0.0, 1.0).astype(np.float32)


def textured_box(width: int = 64, height: int = 64, samples: int = 16, texture_size: int = 128) -> SceneArrays:
    """The material box with textures on everything new in it: a floor tile of base color, roughness and a
    tangent-space normal map (repeated 3 x 3 times), a ball with a bump map, a leaf cut out by an alpha map (its
    shadow rays read it) and an environment map seen through the open side. Six ``texture_size`` images."""
    base = material_box(width, height, samples)
    n = len(base.materials)
    size = texture_size
    normal = noise_texture(size, 4, 3) * np.array([0.4, 0.4, 0.0], np.float32) + np.array([0.3, 0.3, 1.0],
                                                                                           np.float32)
    alpha = noise_texture(size, 6, 4)
    alpha[..., 3] = (alpha[..., 3] > 0.5).astype(np.float32)
    textures = [Texture("floor_color", pixels=noise_texture(size, 1), colorspace="sRGB", alpha_mode="none"),
                Texture("floor_rough", pixels=noise_texture(size, 2), colorspace="Non-Color", alpha_mode="none"),
                Texture("floor_normal", pixels=np.clip(normal, 0, 1), colorspace="Non-Color", alpha_mode="none"),
                Texture("ball_height", pixels=noise_texture(size, 3), colorspace="Non-Color", alpha_mode="none"),
                Texture("leaf", pixels=alpha, colorspace="sRGB", alpha_mode="straight"),
                Texture("sky", pixels=noise_texture(size, 7) * 2.0, colorspace="Linear Rec.709", alpha_mode="none")]
    materials = list(base.materials) + [
        Material("floor", closures=[Closure(textures={"base_color": TextureInput(0), "roughness": TextureInput(1, "r"),
                                                      "normal": TextureInput(2, "rgb", (1.0, 1.0, 1.0))})]),
        Material("bumpy", closures=[Closure(base_color=(0.7, 0.7, 0.8), roughness=0.3,
                                            textures={"bump": TextureInput(3, "r", (0.05, 1.0, 1.0))})]),
        Material("leaf", closures=[Closure(textures={"base_color": TextureInput(4), "alpha": TextureInput(4, "a")})]),
    ]
    fp, ft = quad(np.array([-0.9, -0.9, 0.01]), np.array([1.8, 0.0, 0.0]), np.array([0.0, 1.8, 0.0]))
    corner_uv = np.array([[0, 0], [3, 0], [3, 3], [0, 3]], np.float32)
    floor = MeshArrays("floor_tile", fp, ft, np.full(2, n, np.int32), corner_uvs=corner_uv[ft],
                       corner_tangents=np.tile(np.array([1, 0, 0, 1], np.float32), (2, 3, 1)))
    bp, bt = uv_sphere(16, 32, 0.25)
    bp = bp + np.array([0.45, 0.3, 0.3], np.float32)
    centred = bp - np.array([0.45, 0.3, 0.3], np.float32)
    sphere_uv = np.stack([0.5 + np.arctan2(centred[:, 1], centred[:, 0]) / (2 * np.pi),
                          np.arccos(np.clip(centred[:, 2] / 0.25, -1, 1)) / np.pi], -1).astype(np.float32)
    ball = MeshArrays("bumpy_ball", bp, bt, np.full(len(bt), n + 1, np.int32), corner_uvs=sphere_uv[bt])
    lp, lt = quad(np.array([-0.6, 0.2, 0.5]), np.array([0.7, 0.0, 0.0]), np.array([0.0, -0.2, 0.7]))
    leaf = MeshArrays("leaf", lp, lt, np.full(2, n + 2, np.int32),
                      corner_uvs=np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)[lt])
    meshes = list(base.meshes) + [floor, ball, leaf]
    first = len(base.meshes)
    return base.replace(meshes=meshes, materials=materials, textures=textures, world_map=WorldMap(5, (0.5, 0.5, 0.6)),
                        instance_to_world=np.concatenate([base.instance_to_world,
                                                          np.repeat(np.eye(4, dtype=np.float32)[None, :3], 3, 0)]),
                        instance_mesh=np.concatenate([base.instance_mesh, np.arange(first, first + 3)]).astype(np.int32))


def box_mesh(size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A closed box centred at the origin: 8 shared vertices, 12 outward-facing triangles."""
    h = 0.5 * np.asarray(size, np.float64)
    p = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], np.float32) * h
    t = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]], np.uint32)
    return p.astype(np.float32), t


def uv_sphere(rings: int, segments: int, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A closed UV sphere with shared poles: every edge is shared by exactly two triangles."""
    theta = np.linspace(0, np.pi, rings + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.outer(np.sin(theta), np.cos(phi)), np.outer(np.sin(theta), np.sin(phi)),
                     np.repeat(np.cos(theta)[:, None], segments, 1)], -1).reshape(-1, 3)
    p = np.concatenate([[[0, 0, 1]], ring, [[0, 0, -1]]]) * radius
    tris = []
    j = np.arange(segments)
    jn = (j + 1) % segments
    tris += list(np.stack([np.zeros(segments, int), 1 + j, 1 + jn], 1))
    for r in range(rings - 2):
        a, b = 1 + r * segments, 1 + (r + 1) * segments
        tris += list(np.stack([a + j, b + j, b + jn], 1)) + list(np.stack([a + j, b + jn, a + jn], 1))
    south = len(p) - 1
    last = 1 + (rings - 2) * segments
    tris += list(np.stack([np.full(segments, south), last + jn, last + j], 1))
    return p.astype(np.float32), np.array(tris, np.uint32)


def displaced_grid(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """An n x n vertex height field with 2(n-1)^2 triangles: a large, deterministic benchmark mesh."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(-1, 1, n, dtype=np.float32), np.linspace(-1, 1, n, dtype=np.float32))
    z = 0.05 * np.sin(7 * x) * np.cos(5 * y) + 0.01 * rng.standard_normal(x.shape).astype(np.float32)
    p = np.stack([x, y, z], -1).reshape(-1, 3)
    i = np.arange((n - 1) * (n - 1))
    r, c = i // (n - 1), i % (n - 1)
    a = r * n + c
    t = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
    return p.astype(np.float32), t.astype(np.uint32)


def single_mesh_scene(positions: np.ndarray, triangles: np.ndarray, key: str = "mesh") -> SceneArrays:
    """One mesh, one identity instance, default material: for ray-casting tests and benchmarks."""
    mesh = MeshArrays(key, positions, triangles, np.zeros(len(triangles), np.int32), change=ChangeKind.ADDED)
    return SceneArrays([mesh], np.zeros(1, np.int32), np.eye(4, dtype=np.float32)[None, :3])


def rotated_rooms(rooms: int = 6, clutter: int = 300, seed: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Archviz-like geometry turned off the axes: a rooms x rooms block of 4 x 4 x 3 rooms (walls, floors and
    ceilings of two triangles each) around ``clutter`` small boxes, rotated 30 degrees about z and 20 about
    x, so the big triangles' boxes are mostly empty: the case triangle splitting is for. Every box is
    ``box_mesh``'s, scaled and moved (vectorised: 12.7M triangles take seconds)."""
    u = np.random.default_rng(seed).random((clutter, 6))  # per box: size x, y, z, then centre x, y, z
    i, j = np.meshgrid(np.arange(rooms), np.arange(rooms), indexing="ij")
    room_centres = np.stack([4.0 * i.ravel(), 4.0 * j.ravel(), np.full(rooms * rooms, 1.5)], 1)
    sizes = np.concatenate([np.tile([4.0, 4.0, 3.0], (rooms * rooms, 1)), 0.05 + 0.55 * u[:, :3]])
    span = 4.0 * rooms - 4.0
    centres = np.concatenate([room_centres, np.stack([span * u[:, 3], span * u[:, 4], 2.0 * u[:, 5]], 1)])
    corners, faces = box_mesh(np.ones(3))
    boxes = len(sizes)
    positions = (corners[None].astype(np.float64) * sizes[:, None].astype(np.float32)).astype(np.float32)
    positions = (positions + centres[:, None].astype(np.float32)).reshape(-1, 3)
    triangles = (faces[None] + (len(corners) * np.arange(boxes, dtype=np.uint32))[:, None, None]).reshape(-1, 3)
    a, b = np.radians(30.0), np.radians(20.0)
    turn_z = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    turn_x = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(b), -np.sin(b)], [0.0, np.sin(b), np.cos(b)]])
    return (positions.astype(np.float64) @ (turn_x @ turn_z).T).astype(np.float32), triangles.astype(np.uint32)
