"""The film: float32 RGB sums per pixel on the device, scene-linear, row 0 at the bottom (Blender's order)."""

from __future__ import annotations

import numpy as np
import warp as wp


class Film:
    """Owns the accumulation buffer; ``pixels`` hands back the mean as float32 RGBA [H, W, 4]."""

    def __init__(self, width: int, height: int, device):
        self.width, self.height = width, height
        self.sums = wp.zeros(width * height, dtype=wp.vec3, device=device)
        self.samples = 0

    def reset(self) -> None:
        self.sums.zero_()
        self.samples = 0

    def pixels(self) -> np.ndarray:
        rgba = np.ones((self.height, self.width, 4), np.float32)
        if self.samples:
            rgba[..., :3] = self.sums.numpy().reshape(self.height, self.width, 3) / self.samples
        else:
            rgba[..., :3] = 0.0
        return rgba

    def release(self) -> None:
        self.sums = None
