"""The film: float32 RGB sums per pixel on the device, scene-linear, row 0 at the bottom (Blender's order), and
the sums of what each sample saw of the background through a transparent film (alpha = 1 - their mean)."""

from __future__ import annotations

import numpy as np
import warp as wp

from ..kernel_options import KERNEL_OPTIONS

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)


@wp.kernel
def mean_rgba(sums: wp.array(dtype=wp.vec3), transparency: wp.array(dtype=float), samples: float,
              out: wp.array(dtype=wp.vec4)):
    """The film's mean: colour sums / samples, alpha 1 - mean transparency (divisions, as numpy's float32 ones)."""
    i = wp.tid()
    s = sums[i]
    out[i] = wp.vec4(s[0] / samples, s[1] / samples, s[2] / samples, 1.0 - transparency[i] / samples)


class Film:
    """Owns the accumulation buffer; ``pixels`` hands back the mean as float32 RGBA [H, W, 4].

    The mean is formed on the device and read back in one copy (through pinned memory on a GPU): at 1080p reading
    the sums and dividing on the host took 55 ms on the H200 machine, most of a viewport refinement."""

    def __init__(self, width: int, height: int, device):
        self.width, self.height = width, height
        self.sums = wp.zeros(width * height, dtype=wp.vec3, device=device)
        self.transparency = wp.zeros(width * height, dtype=float, device=device)
        self.samples = 0
        self._mean = None  # device RGBA, allocated at the first read-back
        self._host = None  # its pinned host copy (GPU only)

    def reset(self) -> None:
        self.sums.zero_()
        self.transparency.zero_()
        self.samples = 0

    def pixels(self) -> np.ndarray:
        if not self.samples:
            rgba = np.zeros((self.height, self.width, 4), np.float32)
            rgba[..., 3] = 1.0
            return rgba
        device = self.sums.device
        if self._mean is None:
            self._mean = wp.empty(self.width * self.height, dtype=wp.vec4, device=device)
            if device.is_cuda:
                self._host = wp.empty(self.width * self.height, dtype=wp.vec4, device="cpu", pinned=True)
        wp.launch(mean_rgba, dim=self.width * self.height, device=device,
                  inputs=[self.sums, self.transparency, float(self.samples), self._mean])
        if device.is_cuda:
            wp.copy(self._host, self._mean)
            wp.synchronize_device(device)
            source = self._host
        else:
            source = self._mean
        return source.numpy().reshape(self.height, self.width, 4).copy()  # (the caller's: the next pass reuses it)

    @property
    def nbytes(self) -> int:
        return self.sums.capacity + self.transparency.capacity + (self._mean.capacity if self._mean else 0)

    def release(self) -> None:
        self.sums = self.transparency = self._mean = self._host = None
