"""Blender's camera conventions in plain math: sensor fit, shift and clipping → a screen window.

The window is the camera-space rectangle at distance 1 (perspective) or at the camera (orthographic)
that the image covers; ``native/integrator`` turns pixels into rays through it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arrays import Camera, CameraType, SensorFit


@dataclass(frozen=True)
class ScreenWindow:
    half_x: float  # half width of the window
    half_y: float
    center_x: float  # offset of the window's center from the view axis (lens shift)
    center_y: float
    orthographic: bool
    camera_to_world: np.ndarray  # float32 [3,4], rotation orthonormalised (Blender ignores camera scale)
    clip_start: float
    clip_end: float


def screen_window(camera: Camera, width: int, height: int, pixel_aspect: float = 1.0) -> ScreenWindow:
    """Blender's viewplane: the sensor (or ortho scale) fits the dimension that ``sensor_fit`` picks."""
    aspect_x, aspect_y = width * pixel_aspect, float(height)
    fit = camera.sensor_fit
    if fit == SensorFit.AUTO:
        fit = SensorFit.HORIZONTAL if aspect_x >= aspect_y else SensorFit.VERTICAL
        sensor = camera.sensor_width_mm
    else:
        sensor = camera.sensor_width_mm if fit == SensorFit.HORIZONTAL else camera.sensor_height_mm
    if camera.type == CameraType.ORTHOGRAPHIC:
        half_fit = 0.5 * camera.ortho_scale
    else:
        half_fit = 0.5 * sensor / camera.lens_mm
    if fit == SensorFit.HORIZONTAL:
        half_x, half_y = half_fit, half_fit * aspect_y / aspect_x
    else:
        half_x, half_y = half_fit * aspect_x / aspect_y, half_fit
    m = np.asarray(camera.to_world, dtype=np.float64)
    rotation = m[:3, :3] / np.linalg.norm(m[:3, :3], axis=0, keepdims=True)
    to_world = np.concatenate([rotation, m[:3, 3:4]], axis=1).astype(np.float32)
    return ScreenWindow(half_x, half_y, 2.0 * half_fit * camera.shift_x, 2.0 * half_fit * camera.shift_y,
                        camera.type == CameraType.ORTHOGRAPHIC, to_world, camera.clip_start, camera.clip_end)
