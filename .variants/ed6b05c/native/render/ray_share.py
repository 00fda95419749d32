"""What part of a frame's rays a mesh is expected to get, for the update policy's trace-time forecast.

Why two estimates: the geometric probability (a mesh box's surface area over the scene box's) is what a
random ray through the scene sees, and it under-weights what the camera looks at: a wall filling the view
behind a 12 m floor gets 2% by area and half the camera rays. So the share is the larger of that and the
part of the image the mesh's instance boxes cover, projected through the camera (every camera ray that hits
the mesh enters one of those boxes, and each bounce starts near what the camera saw).
"""

from __future__ import annotations

import numpy as np

from ..scene import SceneArrays
from ..scene.camera import screen_window

CORNERS = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float64)


def camera_coverage(scene: SceneArrays, mesh_index: int, box: np.ndarray) -> float:
    """Part of the image covered by the bounding rectangles of the mesh's instance boxes' projections (``box``
    [2, 3], object space), at most 1; 1 when a box straddles the camera's near plane (it may fill the view),
    nothing for one wholly behind it; 0 without a camera."""
    camera = scene.camera
    if camera is None:
        return 0.0
    s = scene.settings
    window = screen_window(camera, s.width, s.height, s.pixel_aspect)
    to_world = window.camera_to_world.astype(np.float64)
    to_camera = np.linalg.inv(np.vstack([to_world, [0.0, 0.0, 0.0, 1.0]]))
    corners = box[0] + CORNERS * (box[1] - box[0])
    covered = 0.0
    for xf in np.asarray(scene.instance_to_world)[np.asarray(scene.instance_mesh) == mesh_index]:
        world = corners @ xf[:, :3].astype(np.float64).T + xf[:, 3]
        local = world @ to_camera[:3, :3].T + to_camera[:3, 3]
        depth = -local[:, 2]  # the camera looks down its -Z
        if window.orthographic:
            x, y = local[:, 0], local[:, 1]
        else:
            behind = depth <= window.clip_start
            if behind.all():
                continue  # wholly behind the camera: no camera ray enters it
            if behind.any():
                return 1.0  # (straddling the near plane: it may fill the view)
            x, y = local[:, 0] / depth, local[:, 1] / depth
        x0, x1 = np.clip([(x.min() - window.center_x) / window.half_x, (x.max() - window.center_x) / window.half_x],
                         -1.0, 1.0)
        y0, y1 = np.clip([(y.min() - window.center_y) / window.half_y, (y.max() - window.center_y) / window.half_y],
                         -1.0, 1.0)
        covered += 0.25 * (x1 - x0) * (y1 - y0)
    return float(min(covered, 1.0))
