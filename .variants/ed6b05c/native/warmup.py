"""Kernels ready before the first render: every kernel module, and the wavefront stages of the scenes a user most
likely renders first, compiled (or loaded from Warp's kernel cache) on a background thread, in the order a
first render needs them.

Why: with an empty kernel cache the first render of a 15.7K-triangle sphere under a point light (320x240, 16
samples, this 2-core CPU) took 15.5 s against 0.73 s once compiled: the stages 7.8 s, the refit 3.2 s, the grid
SAH builder's modules 3.8 s. Compiling runs in native code that releases the GIL, so Blender stays responsive
while it runs; a render that starts before it ends asks for its own modules first (``Warmup.prepare``) instead of
compiling them again beside it.

Feature sets beyond ``LIKELY_FEATURES`` (textures, glass, emitters, ...) still compile on first use.
"""

from __future__ import annotations

import importlib
import threading
import time
from dataclasses import dataclass, field

import warp as wp

from .bvh.grid_one_block import ONE_BLOCK_THREADS
from .integrator.materials import MaterialFeatures
from .integrator.pathtracer import SceneFeatures

# Every module with kernels, in the order a first render (grid SAH trees, the default) loads them; then the rest.
KERNEL_MODULES = ["native.render.geometry_kernels", "native.bvh.triangle_split", "native.bvh.grid_cells",
                  "native.bvh.grid_levels", "native.bvh.grid_small_nodes", "native.bvh.grid_one_block",
                  "native.bvh.grid_sah", "native.bvh.level_loop", "native.bvh.wide", "native.bvh.wide_sah",
                  "native.bvh.refit", "native.bvh.climb", "native.bvh.local_rebuild", "native.bvh.lbvh",
                  "native.bvh.hlbvh2", "native.integrator.camera_rays", "native.render.film", "native.ooc.cache",
                  "native.integrator.energy_tables", "native.bvh.rotations", "native.integrator.wavefront",
                  "native.ooc.trace", "native.ooc.texture_cache"]
# Modules whose CUDA launches name their own block size (a module loads once per block size).
CUDA_BLOCK_DIMS = {"grid_one_block": ONE_BLOCK_THREADS}
LOAD_LOCK = threading.Lock()  # every module load of the preparation, whichever thread runs it
ESSENTIAL_MODULES = KERNEL_MODULES.index("native.integrator.energy_tables") + 1  # what any render loads
GLOSSY = MaterialFeatures(glossy=True, transmission=False, transparency=False, mixed=False)
# Blender's default scene (Principled BSDF, a point light of radius 0.1); a new object without a material under
# it (diffuse only); the default material shaded smooth.
LIKELY_FEATURES = [SceneFeatures(True, True, False, False, GLOSSY), SceneFeatures(True, True, False, False),
                   SceneFeatures(True, True, False, True, GLOSSY)]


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


def kernel_module(name: str):
    """The Warp module of ``KERNEL_MODULES`` entry ``name``, imported under this package's own name (``native``
    in a checkout, ``bl_ext.<repo>.lantern.native`` in the installed extension)."""
    return wp.get_module(importlib.import_module("." + name.split(".", 1)[1], __package__).__name__)


def warm_modules(features: list[SceneFeatures] = LIKELY_FEATURES) -> list:
    """The Warp modules to load: the kernel modules in order, the stages of ``features`` after the modules a
    render needs first."""
    from .integrator.wavefront import wavefront_kernels

    modules = [kernel_module(name) for name in KERNEL_MODULES]
    stages = [wavefront_kernels(f)["shade"].module for f in features]
    return modules[:ESSENTIAL_MODULES] + stages[:1] + modules[ESSENTIAL_MODULES:] + stages[1:]


class Warmup:
    """Loads ``warm_modules(features)`` for ``device`` on a daemon thread, one module at a time (``LOAD_LOCK``);
    ``status`` says how far it is.

    A render asks for what it needs (``prepare``): it loads those no worker has started itself and waits for
    the ones a worker is loading, so a module is never loaded twice and a render that starts early waits only
    for its own modules."""

    def __init__(self, device, features: list[SceneFeatures] = LIKELY_FEATURES, workers: int = 1,
                 install=None):
        """``install()``: run on the worker before any load (the extension's shipped binaries copied into Warp's
        kernel cache: ``kernel_binaries.install_binaries``); a render's ``prepare`` waits for it first."""
        self.device = wp.get_device(device)
        self._install = install
        self._installed = threading.Event()
        self.install_report = None
        self.features = features
        self.workers = workers
        self.status = WarmupStatus()
        self._lock = threading.Condition()
        self._queue: list = []  # modules not started, the next one first
        self._requested: list = []  # modules a preparing render asked for and has not reached yet
        self._preparing = 0  # renders preparing or running now: the workers then load only what they asked for
        self._loaded: dict[str, threading.Event] = {}  # name -> set once loaded (or failed)
        self._active = 0
        self._started = time.perf_counter()
        self._threads: list[threading.Thread] = []

    def start(self) -> "Warmup":
        with self._lock:
            for module in warm_modules(self.features):
                self._enqueue(module, front=False)
        if self._install is None:
            self._installed.set()
        for i in range(self.workers):
            thread = threading.Thread(target=self._work, name=f"lantern-warmup-{i}", daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def _enqueue(self, module, front: bool) -> threading.Event:
        event = self._loaded.get(module.name)
        if event is None:
            event = self._loaded[module.name] = threading.Event()
            self.status.total += 1
        if not event.is_set() and not getattr(event, "started", False):
            if module in self._queue:
                self._queue.remove(module)
            self._queue.insert(0 if front else len(self._queue), module)
            self._lock.notify()
        return event

    def _work(self) -> None:
        if not self._installed.is_set():
            try:  # the device's context and memory pool first (on a GPU ~0.1 s), then the shipped binaries
                wp.empty(1, dtype=float, device=self.device)
                self.install_report = self._install()
            except Exception as e:  # (without the binaries every module compiles, as without an extension)
                self.status.errors.append(f"shipped kernels: {type(e).__name__}: {e}")
            self._installed.set()
        while True:
            with self._lock:
                while not self._requested and (self._preparing or not self._queue):
                    self._lock.wait()  # (while a render prepares, only the modules it asked for)
                module = (self._requested or self._queue).pop(0)
                event = self._take(module)
            self._load(module, event)

    def _take(self, module) -> threading.Event:
        """Mark ``module`` started by the caller (lock held)."""
        event = self._loaded[module.name]
        event.started = True
        self._active += 1
        self.status.current = module.name.rsplit(".", 1)[-1]
        return event

    def _load(self, module, event: threading.Event) -> None:
        try:  # one load at a time: Warp's CUDA module loads from two threads at once crashed (H200)
            from .kernel_binaries import load_ptx_fallback

            block_dim = 1 if self.device.is_cpu else CUDA_BLOCK_DIMS.get(module.name.rsplit(".", 1)[-1])
            with LOAD_LOCK, wp.ScopedDevice(self.device):  # (Warp's CPU launches load at block_dim 1)
                if not load_ptx_fallback(module, self.device, block_dim):
                    module.load(self.device, block_dim=block_dim)
        except Exception as e:  # a module that fails here fails again, with its message, where used
            self.status.errors.append(f"{module.name}: {type(e).__name__}: {e}")
        with self._lock:
            self._active -= 1
            self.status.done += 1
            self.status.seconds = time.perf_counter() - self._started
            event.set()
            self._lock.notify_all()

    def prepare(self, modules: list, timeout: float | None = None, cancelled=None, on_wait=None) -> bool:
        """Load ``modules`` (Warp modules) and wait for them, the background work paused meanwhile: the caller
        loads each one nobody has started (the workers help with the rest of its list), and waits for those
        already loading. True once all are loaded, False when ``timeout`` passed or ``cancelled()`` said stop.
        ``on_wait(status line)`` meanwhile."""
        deadline = None if timeout is None else time.perf_counter() + timeout
        if not self.wait_installed(cancelled, on_wait):
            return False
        with self._lock:
            self._preparing += 1
            events = [self._enqueue(m, front=True) for m in modules]
            for module, event in zip(modules, events):
                if module in self._queue:
                    self._queue.remove(module)
                if not event.is_set() and not getattr(event, "started", False) and module not in self._requested:
                    self._requested.append(module)
            self._lock.notify_all()
        try:
            for module, event in zip(modules, events):
                with self._lock:
                    mine = module in self._requested
                    if mine:
                        self._requested.remove(module)
                        self._take(module)
                if mine:
                    self._load(module, event)
                    continue
                while not event.wait(0.25):
                    if on_wait is not None:
                        on_wait(self.status.line())
                    if (cancelled is not None and cancelled()) or \
                            (deadline is not None and time.perf_counter() > deadline):
                        return False
            return True
        finally:
            with self._lock:
                self._preparing -= 1
                for module in modules:  # what this call gave up on goes back to the background
                    if module in self._requested:
                        self._requested.remove(module)
                        self._queue.insert(0, module)
                self._lock.notify_all()

    def wait_installed(self, cancelled=None, on_wait=None) -> bool:
        """Until the shipped binaries are in the kernel cache (at once without any): a render's first kernel
        load before that would compile what was shipped. False when ``cancelled()`` said stop first."""
        while not self._installed.wait(0.25):
            if on_wait is not None:
                on_wait("installing the shipped kernels")
            if cancelled is not None and cancelled():
                return False
        return True

    def hold(self) -> None:
        """Pause the background work while a render runs: its compiles would take the render's cores. On a GPU
        the hold also waits out the module loading now (a render's launches may load modules of their own, and
        two CUDA loads at once crashed); on the CPU the render starts at once beside it. Holds nest; ``release``
        each. It first waits for the shipped binaries to be installed: a render's first load before that would
        compile what was shipped."""
        self.wait_installed()
        with self._lock:
            self._preparing += 1
            while self._active and self.device.is_cuda:
                self._lock.wait()

    def release(self) -> None:
        with self._lock:
            self._preparing = max(0, self._preparing - 1)
            self._lock.notify_all()

    def prepare_render(self, features: SceneFeatures | None = None, **wait) -> bool:
        """The kernel modules every render needs, and the stages of ``features`` if given."""
        modules = [kernel_module(name) for name in KERNEL_MODULES[:ESSENTIAL_MODULES]]
        if features is not None:
            from .integrator.wavefront import wavefront_kernels

            modules.append(wavefront_kernels(features)["shade"].module)
        return self.prepare(modules, **wait)

    @property
    def finished(self) -> bool:
        with self._lock:
            return not self._queue and not self._requested and self._active == 0

    def wait(self, timeout: float | None = None) -> bool:
        """Until every queued module is loaded (True) or ``timeout`` seconds passed (False)."""
        deadline = None if timeout is None else time.perf_counter() + timeout
        while not self.finished:
            if deadline is not None and time.perf_counter() > deadline:
                return False
            time.sleep(0.05)
        return True
