"""Temporaries of a bounded-size build step kept from one build to the next on the same device.

Why: making a Warp array costs some microseconds of Python, and HLBVH2's top levels (grid SAH's one block
over the clusters) make about forty-five of them per build, every one sized by the cluster capacity (at
most 2^15 clusters, whatever the mesh): on the H100 a whole HLBVH2 build of the dragon took 2.3 ms to
queue against 1.1 ms of GPU time at 11 cluster bits (BENCHMARKS.md, session 8). Kept, they cost a few MB
a device (counted by ``scratch_bytes``) and none of that time.

Safe because: only arrays that no result refers to are taken from here; work on one device runs in
stream order, so the next build's kernels start after the last build's finished with them; one set is
kept per device and purpose (a build step), and a build that needs another size or layout replaces it. While the device is
capturing a graph a fresh set is handed out: the graph replays the addresses it recorded, so its arrays
must live as long as it does, not until another build replaces them. ``release_scratch`` frees them (the
geometry pool's release does, so a released renderer leaves no device memory behind).
"""

from __future__ import annotations

from typing import Any, Callable

import warp as wp


class ScratchSet:
    """Named temporaries for one build layout (``key``) on one device."""

    def __init__(self, device: wp.Device, key: tuple):
        self.device = device
        self.key = key
        self._objects: dict[str, Any] = {}
        self._made_as: dict[str, tuple] = {}  # name -> (shape, dtype) its array was made with (``empty``)

    def get(self, name: str, make: Callable[[], Any]) -> Any:
        """The object kept as ``name``, made by ``make()`` the first time (an array, or a struct of them)."""
        obj = self._objects.get(name)
        if obj is None:
            obj = self._objects[name] = make()
        return obj

    def empty(self, name: str, shape, dtype) -> wp.array:
        """The array kept as ``name``, made anew (replacing it) when it has another shape or type."""
        made_as = (tuple(shape) if isinstance(shape, (tuple, list)) else (int(shape),), dtype)
        if self._made_as.get(name) != made_as:
            self._objects[name] = wp.empty(made_as[0], dtype=dtype, device=self.device)
            self._made_as[name] = made_as
        return self._objects[name]


_KEPT: dict[tuple[str, str], ScratchSet] = {}  # (device alias, purpose) -> its set


def scratch_for(device: wp.Device, purpose: str, key: tuple) -> ScratchSet:
    """The device's kept set for ``purpose`` if it was made for ``key``, else a new one that replaces it
    (or, while the device captures a graph, a new one kept by nobody but the graph's arrays)."""
    if device.is_capturing:
        return ScratchSet(device, key)
    kept = _KEPT.get((device.alias, purpose))
    if kept is None or kept.key != key:
        kept = _KEPT[(device.alias, purpose)] = ScratchSet(device, key)
    return kept


def release_scratch(device: wp.Device | None = None) -> None:
    """Drop the kept sets of ``device`` (every device's when None)."""
    for alias, purpose in list(_KEPT):
        if device is None or alias == device.alias:
            del _KEPT[(alias, purpose)]


def scratch_bytes(device: wp.Device) -> int:
    """Device bytes the kept sets of ``device`` hold (an array held twice, as the unweighted bins' count and
    weight are, counted once)."""
    from .layout import struct_arrays

    arrays: dict[int, wp.array] = {}
    for (alias, _), kept in _KEPT.items():
        if alias != device.alias:
            continue
        for obj in kept._objects.values():
            for a in struct_arrays(obj) if hasattr(obj, "cls") else [obj]:
                if isinstance(a, wp.array):
                    arrays[id(a)] = a
    return sum(a.capacity for a in arrays.values())
