"""The rendered viewport's camera: rebuilt from a view and projection matrix, it must frame what Blender's
own projection of that camera frames (perspective and orthographic, with lens shift)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from addon.export_scene import convert_camera
from addon.viewport import viewport_camera
from native.scene import screen_window

from .conftest import bpy


@pytest.mark.parametrize("kind,shift", [("PERSP", (0.0, 0.0)), ("PERSP", (0.2, -0.1)), ("ORTHO", (0.1, 0.3))])
def test_viewport_camera_matches_blenders_projection(empty_file, kind, shift):
    scene = empty_file
    cam_data = bpy.data.cameras.new("Cam")
    cam_data.type = kind
    cam_data.lens, cam_data.ortho_scale = 35.0, 5.0
    cam_data.shift_x, cam_data.shift_y = shift
    cam = bpy.data.objects.new("Cam", cam_data)
    scene.collection.objects.link(cam)
    cam.location, cam.rotation_euler = (1.0, -4.0, 2.0), (1.2, 0.0, 0.3)
    width, height = 320, 180
    depsgraph = bpy.context.evaluated_depsgraph_get()
    projection = cam.calc_matrix_camera(depsgraph, x=width, y=height)
    region_data = SimpleNamespace(view_matrix=cam.matrix_world.inverted(), window_matrix=projection,
                                  is_perspective=kind == "PERSP")
    space = SimpleNamespace(clip_start=cam_data.clip_start, clip_end=cam_data.clip_end)
    ours = screen_window(viewport_camera(region_data, space), width, height)
    blender = screen_window(convert_camera(cam, cam.matrix_world), width, height)
    assert ours.orthographic == blender.orthographic
    assert (ours.half_x, ours.half_y, ours.center_x, ours.center_y) == pytest.approx(
        (blender.half_x, blender.half_y, blender.center_x, blender.center_y), rel=1e-5, abs=1e-6)
    assert np.allclose(ours.camera_to_world, blender.camera_to_world, atol=1e-5)
