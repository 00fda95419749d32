"""The camera's share of a mesh's rays (render/ray_share.py) against rays cast in float64."""

from __future__ import annotations

import numpy as np

from native.render.ray_share import camera_coverage
from native.scene import SceneArrays
from native.scene.arrays import Camera
from native.scene.camera import screen_window


def scene_with(box_instances, width=64, height=48, lens=50.0):
    """A camera at the origin looking down -Z and one mesh instanced at each translation given."""
    scene = SceneArrays([], np.zeros(len(box_instances), np.int32), np.zeros((len(box_instances), 3, 4), np.float32))
    for i, t in enumerate(box_instances):
        scene.instance_to_world[i, :, :3] = np.eye(3)
        scene.instance_to_world[i, :, 3] = t
    scene.camera = Camera(lens_mm=lens)
    scene.settings.width, scene.settings.height = width, height
    return scene


def ray_fraction(scene, box, translation) -> float:
    """Pixels whose pinhole ray through the camera's window hits the box (slab test, float64)."""
    s = scene.settings
    w = screen_window(scene.camera, s.width, s.height)
    u = ((np.arange(s.width) + 0.5) / s.width * 2 - 1) * w.half_x
    v = ((np.arange(s.height) + 0.5) / s.height * 2 - 1) * w.half_y
    d = np.stack(np.meshgrid(u, v), -1).reshape(-1, 2)
    d = np.concatenate([d, -np.ones((len(d), 1))], axis=1)
    lo, hi = box[0] + translation, box[1] + translation
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = lo / d, hi / d
    near = np.minimum(t0, t1).max(axis=1)
    far = np.maximum(t0, t1).min(axis=1)
    return float(((near <= far) & (far > 0)).mean())


def test_a_thin_box_facing_the_camera_covers_what_its_rays_hit():
    box = np.array([[-0.5, -0.3, -0.01], [0.5, 0.3, 0.01]])
    for z in (-2.0, -5.0, -20.0):
        scene = scene_with([(0.1, 0.0, z)])
        expected = ray_fraction(scene, box, np.array([0.1, 0.0, z]))
        assert abs(camera_coverage(scene, 0, box) - expected) < 0.03 + 0.05 * expected, (z, expected)


def test_instances_add_up_and_clip_and_boxes_behind_the_camera_get_nothing():
    box = np.array([[-0.2, -0.2, -0.2], [0.2, 0.2, 0.2]])
    one = camera_coverage(scene_with([(0.0, 0.0, -5.0)]), 0, box)
    two = camera_coverage(scene_with([(0.0, 0.0, -5.0), (1.0, 0.0, -5.0)]), 0, box)
    assert two > 1.9 * one > 0
    assert camera_coverage(scene_with([(0.0, 0.0, 5.0)]), 0, box) == 0.0  # behind
    assert camera_coverage(scene_with([(0.0, 0.0, -0.05)]), 0, box) == 1.0  # around the near plane
    huge = np.array([[-50.0, -50.0, -1.0], [50.0, 50.0, 1.0]])
    assert camera_coverage(scene_with([(0.0, 0.0, -5.0)]), 0, huge) == 1.0  # fills the view, clipped


def test_a_wall_filling_the_view_behind_a_large_floor_gets_the_share_of_its_pixels():
    """The demo's case: by surface area the wall is a sliver of the scene box; by the camera, most of the image."""
    from native.render.geometry import GeometryPool
    from native.scene import ChangeKind, MeshArrays
    from native.scene.procedural import displaced_grid

    import warp as wp

    floor_p, floor_t = displaced_grid(8)
    floor_p = (floor_p * np.array([40.0, 40.0, 0.0]) - np.array([20.0, 20.0, 1.0])).astype(np.float32)
    wall_p, wall_t = displaced_grid(32)
    wall_p = (wall_p * np.array([3.0, 2.0, 0.05]) - np.array([1.5, 1.0, 4.0])).astype(np.float32)
    meshes = [MeshArrays("floor", floor_p, floor_t, np.zeros(len(floor_t), np.int32)),
              MeshArrays("wall", wall_p, wall_t, np.zeros(len(wall_t), np.int32))]
    xf = np.repeat(np.eye(4, dtype=np.float32)[None, :3], 2, axis=0)
    scene = SceneArrays(meshes, np.arange(2, dtype=np.int32), xf)
    scene.camera = Camera(lens_mm=35.0)
    pool = GeometryPool(wp.get_device("cpu"), "hlbvh2")
    pool.update(scene)
    moved = wall_p.copy()
    moved[:, 2] += 0.01
    scene.meshes[1] = MeshArrays("wall", moved, wall_t, np.zeros(len(wall_t), np.int32), change=ChangeKind.POSITIONS)
    scene.meshes[0] = MeshArrays("floor", floor_p, floor_t, np.zeros(len(floor_t), np.int32))
    pool.update(scene)
    assert pool.slots["wall"].share > 0.5, pool.slots["wall"].share
    pool.release()
