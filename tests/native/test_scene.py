"""Scene arrays: invariants named on entry, save/load, Blender's camera conventions, the CLI."""

from __future__ import annotations

import numpy as np
import pytest

from native import SceneError
from native.__main__ import main as cli_main
from native.imageio import read_image
from native.scene import (Camera, CameraType, MeshArrays, SensorFit, load_scene, mesh_problem, save_scene,
                          screen_window)
from native.scene.procedural import cornell_box


def mesh(positions, triangles, materials=None):
    t = np.asarray(triangles, np.uint32).reshape(-1, 3)
    m = np.zeros(len(t), np.int32) if materials is None else np.asarray(materials, np.int32)
    return MeshArrays("m", np.asarray(positions, np.float32).reshape(-1, 3), t, m)


def test_nan_vertex_is_named():
    p = np.zeros((3, 3), np.float32)
    p[1, 2] = np.nan
    assert "1 of 3 vertices are not finite" in mesh_problem(mesh(p, [0, 1, 2]), 1)
    scene = cornell_box(4, 4, 1)
    scene.meshes[2].positions[0, 0] = np.inf
    with pytest.raises(SceneError, match="mesh 'block': 1 of 8 vertices are not finite"):
        scene.validate()


@pytest.mark.parametrize("triangles,materials,expected", [
    ([], [], "has no triangles"),
    ([0, 1, 5], None, "vertex index 5 is out of range"),
    ([0, 1, 2], [3], "material index 3 is out of range"),
])
def test_mesh_problems(triangles, materials, expected):
    assert expected in mesh_problem(mesh(np.eye(3), triangles, materials), 1)


def test_zero_area_triangles_are_valid():
    assert mesh_problem(mesh(np.zeros((3, 3)), [0, 1, 2]), 1) is None


def test_settings_are_checked():
    scene = cornell_box(0, 4, 1)
    with pytest.raises(SceneError, match="resolution 0x4"):
        scene.validate()


def test_save_load_round_trip(tmp_path):
    scene = cornell_box(8, 6, 3)
    scene.meshes[0].corner_normals = np.ones((scene.meshes[0].triangle_count, 3, 3), np.float32)
    save_scene(scene, tmp_path / "s.npz")
    back = load_scene(tmp_path / "s.npz")
    assert [m.key for m in back.meshes] == [m.key for m in scene.meshes]
    for a, b in zip(scene.meshes, back.meshes):
        assert np.array_equal(a.positions, b.positions) and np.array_equal(a.triangles, b.triangles)
    assert np.array_equal(back.meshes[0].corner_normals, scene.meshes[0].corner_normals)
    assert back.meshes[1].corner_normals is None
    assert np.array_equal(back.instance_to_world, scene.instance_to_world)
    assert back.lights == scene.lights and back.materials == scene.materials
    assert np.array_equal(back.camera.to_world, scene.camera.to_world) and back.settings == scene.settings


@pytest.mark.parametrize("fit,width,height,half_x,half_y", [
    (SensorFit.AUTO, 200, 100, 0.36, 0.18),  # 36 mm on the wider side, 50 mm lens
    (SensorFit.AUTO, 100, 200, 0.18, 0.36),
    (SensorFit.HORIZONTAL, 100, 200, 0.36, 0.72),
    (SensorFit.VERTICAL, 200, 100, 0.48, 0.24),  # sensor height 24 mm fits vertically
])
def test_sensor_fit_matches_blender(fit, width, height, half_x, half_y):
    w = screen_window(Camera(sensor_fit=fit), width, height)
    assert (w.half_x, w.half_y) == pytest.approx((half_x, half_y))


def test_shift_and_orthographic():
    w = screen_window(Camera(type=CameraType.ORTHOGRAPHIC, ortho_scale=4.0, shift_x=0.25, shift_y=-0.5), 100, 50)
    assert (w.half_x, w.half_y, w.center_x, w.center_y) == pytest.approx((2.0, 1.0, 1.0, -2.0))
    assert w.orthographic


def test_cli_renders_a_scene_file(tmp_path):
    save_scene(cornell_box(12, 10, 2), tmp_path / "cb.npz")
    assert cli_main(["render", str(tmp_path / "cb.npz"), "-o", str(tmp_path / "cb.exr"), "--device", "cpu"]) == 0
    image = read_image(tmp_path / "cb.exr")
    assert image.shape == (10, 12, 4) and np.isfinite(image).all() and image[..., :3].mean() > 0.05
