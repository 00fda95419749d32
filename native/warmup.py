"""Kernels ready before the first render: every kernel module, and the wavefront stages of the scenes a user most
likely renders first, compiled (or loaded from Warp's kernel cache) on a background thread, in the order a
first render needs them.

Why: with an empty kernel cache the first render of a 15.7K-triangle sphere under a point light (320x240, 16
samples, this 2-core CPU) took 15.5 s against 0.73 s once compiled: the stages 7.8 s, the refit 3.2 s, the grid
SAH builder's modules 3.8 s. Compiling runs in native code that releases the GIL, so Blender stays responsive
while it runs; a render that starts before it ends waits for it (``wait``) instead of compiling the same
modules again beside it.

Feature sets beyond ``LIKELY_FEATURES`` (textures, glass, emitters, ...) still compile on first use.
"""

from __future__ import annotations

import importlib
import threading
import time
from dataclasses import dataclass, field

import warp as wp

from .integrator.materials import MaterialFeatures
from .integrator.pathtracer import SceneFeatures

# Every module with kernels, in the order a first render (grid SAH trees, the default) loads them; then the rest.
KERNEL_MODULES = ["native.render.geometry_kernels", "native.bvh.triangle_split", "native.bvh.grid_cells",
                  "native.bvh.grid_levels", "native.bvh.grid_small_nodes", "native.bvh.grid_one_block",
                  "native.bvh.grid_sah", "native.bvh.level_loop", "native.bvh.wide", "native.bvh.wide_sah",
                  "native.bvh.refit", "native.bvh.climb", "native.bvh.lbvh", "native.integrator.camera_rays",
                  "native.integrator.energy_tables", "native.bvh.local_rebuild", "native.bvh.hlbvh2",
                  "native.bvh.rotations", "native.integrator.wavefront", "native.ooc.cache",
                  "native.ooc.trace"]
GLOSSY = MaterialFeatures(glossy=True, transmission=False, transparency=False, mixed=False)
# Blender's default scene (Principled BSDF, a point light of radius 0.1), then the same shaded smooth.
LIKELY_FEATURES = [SceneFeatures(True, True, False, False, GLOSSY), SceneFeatures(True, True, False, True, GLOSSY)]


@dataclass
class WarmupStatus:
    done: int = 0
    total: int = 0
    current: str = ""
    seconds: float = 0.0
    errors: list[str] = field(default_factory=list)

    def line(self) -> str:
        if self.done >= self.total:
            return f"kernels ready ({self.seconds:.1f} s)"
        return f"preparing kernels {self.done + 1}/{self.total} ({self.current})"


def warm_modules(features: list[SceneFeatures] = LIKELY_FEATURES) -> list:
    """The Warp modules to load: the kernel modules in order, the stages of ``features`` after the modules a
    render needs first."""
    from .integrator.wavefront import wavefront_kernels

    modules = [wp.get_module(importlib.import_module(name).__name__) for name in KERNEL_MODULES]
    stages = [wavefront_kernels(f)["shade"].module for f in features]
    first = KERNEL_MODULES.index("native.integrator.energy_tables") + 1
    return modules[:first] + stages[:1] + modules[first:] + stages[1:]


class Warmup:
    """Loads ``warm_modules(features)`` for ``device`` on a daemon thread; ``status`` says how far it is.

    A render waits for the modules a first render needs (``wait_essential``: up to the first stage module) and
    then ``hold``s the rest while it runs, so the two never compile side by side; ``release`` lets it go on."""

    def __init__(self, device, features: list[SceneFeatures] = LIKELY_FEATURES):
        self.device = wp.get_device(device)
        self.features = features
        self.status = WarmupStatus()
        self._done = threading.Event()
        self._essential = threading.Event()
        self._running = threading.Event()  # cleared by ``hold``
        self._running.set()
        self._between = threading.Event()  # set while no module is loading
        self._between.set()
        self._holds = 0
        self._hold_lock = threading.Lock()
        self._thread: threading.Thread | None = None

    def start(self) -> "Warmup":
        self._thread = threading.Thread(target=self._run, name="lantern-warmup", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        start = time.perf_counter()
        try:
            modules = warm_modules(self.features)
            essential = KERNEL_MODULES.index("native.integrator.energy_tables") + 2  # through the first stages
            self.status.total = len(modules)
            for i, module in enumerate(modules):
                if i == essential:
                    self._essential.set()
                self._running.wait()
                self._between.clear()
                self.status.current = module.name.rsplit(".", 1)[-1]
                try:  # (Warp's CPU launches load their module at block_dim 1: the same executable)
                    module.load(self.device, block_dim=1 if self.device.is_cpu else None)
                except Exception as e:  # a module that fails here fails again, with its message, where used
                    self.status.errors.append(f"{module.name}: {type(e).__name__}: {e}")
                finally:
                    self._between.set()
                self.status.done += 1
        finally:
            self.status.seconds = time.perf_counter() - start
            self._essential.set()
            self._done.set()

    @property
    def finished(self) -> bool:
        return self._done.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        """Until every module is loaded (True) or ``timeout`` seconds passed (False)."""
        return self._done.wait(timeout)

    def wait_essential(self, timeout: float | None = None) -> bool:
        """Until the modules a first render needs are loaded (True) or ``timeout`` seconds passed (False)."""
        return self._essential.wait(timeout)

    def hold(self) -> None:
        """Pause before the next module and wait out the one loading now (holds nest)."""
        with self._hold_lock:
            self._holds += 1
            self._running.clear()
        self._between.wait()

    def release(self) -> None:
        with self._hold_lock:
            self._holds = max(0, self._holds - 1)
            if self._holds == 0:
                self._running.set()
