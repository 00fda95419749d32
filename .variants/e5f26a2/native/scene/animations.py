"""Deterministic deforming meshes with constant connectivity, for the per-frame BVH update's tests and
benchmarks (``render/update_policy.py``), and the captured sequences of ``../shared/scenes``.

Each animation is a ``MeshAnimation``: one triangle array and ``positions(frame)`` for frames 0..frames-1.
The four generated ones each stress one thing a tree update can get wrong:
  rigid_parts   blocks of a machine sliding apart along their own axes (structured motion: refit stays good
                inside each part, the parts' common nodes grow);
  cloth_fold    a sheet folding over onto itself (every triangle moves; halves come to overlap);
  explosion     a sphere broken into fragments that fly off at random velocities and tumble (neighbours part:
                refit degrades without bound);
  arm_sweep     a body with an arm swinging down through it (one part moving through another).
``blend_scenes/animations.py`` writes the same meshes as .blend files (a Mesh Cache modifier over a PC2 file).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from .procedural import uv_sphere


@dataclass
class MeshAnimation:
    name: str
    triangles: np.ndarray  # [T, 3]
    frames: int
    positions: Callable[[int], np.ndarray]  # frame -> float32 [V, 3]


def _grid(n: int, size: float) -> tuple[np.ndarray, np.ndarray]:
    """An n x n quad sheet of side ``size`` in the xy plane, centred, as triangles."""
    u = np.linspace(-0.5 * size, 0.5 * size, n + 1)
    x, y = np.meshgrid(u, u, indexing="ij")
    positions = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1).astype(np.float32)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    triangles = np.concatenate([np.stack([a, a + n + 1, a + n + 2], 1), np.stack([a, a + n + 2, a + 1], 1)])
    return positions, triangles


def _rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices [N, 3, 3] about unit ``axis`` [N, 3] by ``angle`` [N] (Rodrigues)."""
    axis = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    k = np.zeros((len(axis), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k = k - k.transpose(0, 2, 1)
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3)[None] + s * k + (1.0 - c) * (k @ k)


def rigid_parts(frames: int = 100, parts: int = 6, resolution: int = 16) -> MeshAnimation:
    """``parts`` tessellated blocks, side by side at frame 0, each sliding off along its own direction."""
    rng = np.random.default_rng(11)
    pieces, triangles, base = [], [], 0
    for k in range(parts):
        p, t = _grid(resolution, 1.0)
        p[:, 2] = 0.1 * np.sin(6.0 * p[:, 0]) * np.cos(6.0 * p[:, 1])  # a relief, so parts are not flat
        p += np.array([1.05 * (k % 3), 1.05 * (k // 3), 0.0], np.float32)
        pieces.append(p)
        triangles.append(t + base)
        base += len(p)
    rest = np.concatenate(pieces)
    owner = np.repeat(np.arange(parts), len(pieces[0]))
    velocity = rng.standard_normal((parts, 3)) * np.array([1.0, 1.0, 0.3])

    def positions(frame: int) -> np.ndarray:
        return (rest + 3.0 * frame / max(frames - 1, 1) * velocity[owner]).astype(np.float32)

    return MeshAnimation("rigid_parts", np.concatenate(triangles), frames, positions)


def cloth_fold(frames: int = 100, resolution: int = 96) -> MeshAnimation:
    """A square sheet whose +x half folds up and over about the y axis, 0 to 175 degrees, onto the other."""
    rest, triangles = _grid(resolution, 2.0)

    def positions(frame: int) -> np.ndarray:
        angle = np.radians(175.0) * frame / max(frames - 1, 1)
        p = rest.astype(np.float64).copy()
        x = p[:, 0]
        ripple = 0.02 * np.sin(9.0 * p[:, 1] + 0.3 * frame)
        bent = x > 0.0
        p[bent, 0] = x[bent] * np.cos(angle)
        p[bent, 2] = x[bent] * np.sin(angle) + 0.01
        p[:, 2] += ripple
        return p.astype(np.float32)

    return MeshAnimation("cloth_fold", triangles, frames, positions)


def explosion(frames: int = 100, rings: int = 48, segments: int = 96, pieces: int = 400) -> MeshAnimation:
    """A sphere cut into ``pieces`` fragments (each triangle's fragment by its nearest of random seeds;
    vertices split along the cuts), which fly off at random velocities and tumble."""
    rng = np.random.default_rng(5)
    sphere, faces = uv_sphere(rings, segments)
    centroids = sphere[faces].mean(axis=1)
    seeds = rng.standard_normal((pieces, 3))
    seeds /= np.linalg.norm(seeds, axis=1, keepdims=True)
    fragment = np.argmax(centroids @ seeds.T, axis=1)
    # One copy of a vertex per fragment that uses it, so fragments separate.
    key = faces * pieces + fragment[:, None]
    unique, inverse = np.unique(key.ravel(), return_inverse=True)
    rest = sphere[unique // pieces].astype(np.float64)
    owner = unique % pieces
    triangles = inverse.reshape(-1, 3)
    centre = np.zeros((pieces, 3))
    np.add.at(centre, owner, rest)
    centre /= np.maximum(np.bincount(owner, minlength=pieces), 1)[:, None]
    velocity = 1.5 * centre + 0.8 * rng.standard_normal((pieces, 3))
    spin_axis = rng.standard_normal((pieces, 3))
    spin = rng.uniform(-6.0, 6.0, pieces)

    def positions(frame: int) -> np.ndarray:
        t = frame / max(frames - 1, 1)
        rotation = _rotation(spin_axis, spin * t)[owner]
        local = rest - centre[owner]
        moved = np.einsum("nij,nj->ni", rotation, local) + centre[owner] + 2.5 * t * velocity[owner]
        return moved.astype(np.float32)

    return MeshAnimation("explosion", triangles, frames, positions)


def arm_sweep(frames: int = 100, rings: int = 32, segments: int = 64) -> MeshAnimation:
    """A body (a tall ellipsoid) and an arm (a long thin ellipsoid) hinged at the shoulder, swinging from raised to
    straight down through the body and out the other side."""
    body, body_t = uv_sphere(rings, segments)
    body = body * np.array([0.45, 0.3, 1.0], np.float32)
    arm, arm_t = uv_sphere(rings // 2, segments // 2)
    arm = (arm * np.array([0.6, 0.09, 0.09]) + np.array([0.6, 0.0, 0.0])).astype(np.float32)  # x from 0 to 1.2
    shoulder = np.array([0.1, 0.0, 0.7])
    triangles = np.concatenate([body_t, arm_t + len(body)])

    def positions(frame: int) -> np.ndarray:
        angle = np.radians(60.0 - 260.0 * frame / max(frames - 1, 1))  # raised -> down -> through -> out
        c, s = np.cos(angle), np.sin(angle)
        rotated = arm.astype(np.float64) @ np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]]).T
        return np.concatenate([body, rotated + shoulder]).astype(np.float32)

    return MeshAnimation("arm_sweep", triangles, frames, positions)


def wall_breach(frames: int = 100, columns: int = 40, rows: int = 24, start: float = 0.25) -> MeshAnimation:
    """A wall of ``columns`` x ``rows`` bricks (boxes, their own vertices) in the x-z plane; from ``start`` of
    the way through, the bricks within a disc blow out towards -y, spreading and tumbling, and the rest hold:
    one part of a mesh explodes while most of it stays (the case for a local rebuild)."""
    rng = np.random.default_rng(11)
    width, height, depth = 3.0 / columns, 1.2 / rows, 0.08
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float64)
    corners *= np.array([0.94 * width, depth, 0.9 * height])
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    i, j = np.meshgrid(np.arange(columns), np.arange(rows), indexing="ij")
    offset = np.where(j % 2 == 1, 0.5 * width, 0.0)  # a running bond
    origin = np.stack([-1.5 + i * width + offset, np.zeros_like(i, float), j * height], -1).reshape(-1, 1, 3)
    rest = (origin + corners[None]).reshape(-1, 3)
    bricks = len(origin)
    triangles = (faces[None] + 8 * np.arange(bricks)[:, None, None]).reshape(-1, 3)
    centre = origin[:, 0] + corners.mean(axis=0)
    blown = np.linalg.norm((centre - np.array([0.2, 0.0, 0.55]))[:, [0, 2]], axis=1) < 0.35
    velocity = np.where(blown[:, None], np.array([0.0, -1.6, 0.4]) + 0.6 * rng.standard_normal((bricks, 3)), 0.0)
    spin_axis = rng.standard_normal((bricks, 3))
    spin = np.where(blown, rng.uniform(-8.0, 8.0, bricks), 0.0)
    owner = np.repeat(np.arange(bricks), 8)

    def positions(frame: int) -> np.ndarray:
        t = max(0.0, frame / max(frames - 1, 1) - start) / (1.0 - start)
        rotation = _rotation(spin_axis, spin * t)[owner]
        local = rest - centre[owner]
        moved = np.einsum("nij,nj->ni", rotation, local) + centre[owner] + t * velocity[owner]
        return moved.astype(np.float32)

    return MeshAnimation("wall_breach", triangles, frames, positions)


GENERATED = {"rigid_parts": rigid_parts, "cloth_fold": cloth_fold, "explosion": explosion, "arm_sweep": arm_sweep,
             "wall_breach": wall_breach}
CAPTURED = {"horse_gallop": "horse_gallop.npz", "samba": "samba.npz", "fox": "fox_skinned_frames.npz"}


def captured(name: str, scenes: Path | None = None, frames: int = 100) -> MeshAnimation | None:
    """A sequence from ``../shared/scenes`` (``LANTERN_SHARED_SCENES``), its first ``frames`` frames; None
    when the file is absent."""
    root = scenes or Path(os.environ.get("LANTERN_SHARED_SCENES",
                                         Path(__file__).resolve().parents[2].parent / "shared" / "scenes"))
    path = root / CAPTURED[name]
    if not path.exists():
        return None
    data = np.load(path)
    vertices = data["vertices"]
    count = min(frames, len(vertices))
    return MeshAnimation(name, data["indices"].reshape(-1, 3).astype(np.int64), count,
                         lambda frame: vertices[frame].astype(np.float32))


def animation(name: str, frames: int = 100) -> MeshAnimation | None:
    return GENERATED[name](frames) if name in GENERATED else captured(name, frames=frames)
