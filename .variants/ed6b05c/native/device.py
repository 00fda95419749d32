"""Which Warp device renders: CUDA when Warp sees a GPU (or the user asks for it), else the CPU."""

from __future__ import annotations

import warp as wp

DEVICE_CHOICES = ("auto", "cpu", "cuda")


def init_warp() -> None:
    """Initialise Warp once, quietly (its banner would flood Blender's console)."""
    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
    wp.init()


def pick_device(preference: str = "auto") -> wp.Device:
    """``auto``, ``cpu``, ``cuda`` or a specific ``cuda:N``."""
    if preference not in DEVICE_CHOICES and not preference.startswith("cuda:"):
        raise ValueError(f"device '{preference}' is not one of {DEVICE_CHOICES} or 'cuda:N'")
    init_warp()
    if preference.startswith("cuda:"):
        if not wp.is_cuda_available():
            raise RuntimeError(f"device '{preference}' was asked for but Warp sees no CUDA GPU")
        return wp.get_device(preference)
    if preference == "cpu":
        return wp.get_device("cpu")
    if wp.is_cuda_available():
        return wp.get_device("cuda:0")
    if preference == "cuda":
        raise RuntimeError("device 'cuda' was asked for but Warp sees no CUDA GPU")
    return wp.get_device("cpu")


def describe(device: wp.Device) -> str:
    if device.is_cuda:
        return f"GPU ({device.name})"
    return "CPU (Warp CPU backend)"
