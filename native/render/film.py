"""The film: float32 RGB sums per pixel on the device, scene-linear, row 0 at the bottom (Blender's order), and
the sums of what each sample saw of the background through a transparent film (alpha = 1 - their mean)."""

from __future__ import annotations

import numpy as np
import warp as wp


class Film:
    """Owns the accumulation buffer; ``pixels`` hands back the mean as float32 RGBA [H, W, 4]."""

    def __init__(self, width: int, height: int, device):
        self.width, self.height = width, height
        self.sums = wp.zeros(width * height, dtype=wp.vec3, device=device)
        self.transparency = wp.zeros(width * height, dtype=float, device=device)
        self.samples = 0

    def reset(self) -> None:
        self.sums.zero_()
        self.transparency.zero_()
        self.samples = 0

    def pixels(self) -> np.ndarray:
        rgba = np.ones((self.height, self.width, 4), np.float32)
        if self.samples:
            rgba[..., :3] = self.sums.numpy().reshape(self.height, self.width, 3) / self.samples
            rgba[..., 3] = 1.0 - self.transparency.numpy().reshape(self.height, self.width) / self.samples
        else:
            rgba[..., :3] = 0.0
        return rgba

    @property
    def nbytes(self) -> int:
        return self.sums.capacity + self.transparency.capacity

    def release(self) -> None:
        self.sums = self.transparency = None
