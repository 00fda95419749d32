"""A renderer driven from a UI thread that must never wait on it (Blender's rendered viewport).

The UI thread only records what changed (``submit``: a new frame of scene arrays, a camera, a viewport size) and
returns; one worker thread owns the ``Renderer``: it applies the newest submission (BVH updates included), then
renders coarse to fine — one sample at a pixel size of ``2^k`` halving down to 1, as Cycles' start resolution
does, so a camera move shows an image after a fraction of one full-resolution sample — and accumulates at full
resolution until the sample target or the next submission. A submission stops the running launch at its next
check (``Renderer.render``'s ``should_stop``: every ~0.1 s of work) and what it replaced is dropped, never
queued: a storm of resizes or camera moves costs one restart, not one per event.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import BudgetError, Cancelled, SceneError
from ..scene import Camera, ChangeKind, SceneArrays

# The coarsest pass has at most this many pixels along its longer side (Cycles' "start resolution", 64).
START_RESOLUTION = 64
# A full-resolution pass's length: the image refines about 15 times a second while it accumulates.
REFINE_SECONDS = 0.066


@dataclass
class Frame:
    """What the UI draws: mean radiance [h, w, 4] (row 0 at the bottom), rendered at 1 / ``pixel_size`` of the
    viewport's size (the UI scales it up), ``samples`` per pixel, for submission number ``generation``."""

    pixels: np.ndarray
    pixel_size: int
    samples: int
    generation: int


@dataclass
class _Submission:
    scene: SceneArrays | None = None
    camera: Camera | None = None
    size: tuple[int, int] | None = None
    samples: int | None = None


# How much of a mesh's device state a change invalidates: a replaced, unapplied frame passes its changes on.
CHANGE_SEVERITY = {ChangeKind.UNCHANGED: 0, ChangeKind.SHADING: 1, ChangeKind.POSITIONS: 2, ChangeKind.TOPOLOGY: 3,
                   ChangeKind.ADDED: 4}


def carried_changes(older: SceneArrays, newer: SceneArrays) -> SceneArrays:
    """``newer`` with each mesh's change at least what ``older`` (a frame the renderer never saw, replaced by
    ``newer``) said of it: a mesh that moved in the dropped frame and not since must still be refit."""
    before = {m.key: m.change for m in older.meshes}
    meshes = []
    for mesh in newer.meshes:
        old = before.get(mesh.key, ChangeKind.UNCHANGED)
        meshes.append(dataclasses.replace(mesh, change=old) if CHANGE_SEVERITY[old] > CHANGE_SEVERITY[mesh.change]
                      else mesh)
    return newer.replace(meshes=meshes)


def pixel_sizes(width: int, height: int, start_resolution: int = START_RESOLUTION) -> list[int]:
    """The coarse-to-fine pixel sizes: powers of two from the one that leaves at most ``start_resolution``
    pixels along the longer side, halving to 1 (just [1] for an image no larger than that)."""
    size = 1
    while max(width, height) / size > start_resolution:
        size *= 2
    sizes = []
    while size >= 1:
        sizes.append(size)
        size //= 2
    return sizes


class InteractiveRender:
    """One worker thread rendering ``renderer`` from the newest submission; see the module docstring.

    ``prepare(renderer, cancelled) -> bool``: called on the worker before it renders a new scene (the kernel
    preparation: False means stopped first); ``guard()``: a context manager held around each worker step (the
    add-on pauses its background kernel compilation then). Errors of a submission (an invalid scene, a budget)
    are kept as text for the UI (``take_errors``) and the worker waits for the next submission."""

    def __init__(self, renderer, prepare: Callable | None = None, guard: Callable | None = None,
                 on_frame: Callable[[], None] | None = None, start_resolution: int = START_RESOLUTION):
        self.renderer = renderer
        self._prepare = prepare or (lambda renderer, cancelled: True)
        self._guard = guard or contextlib.nullcontext
        self._on_frame = on_frame or (lambda: None)
        self.start_resolution = start_resolution
        self._cond = threading.Condition()
        self._pending: _Submission | None = None
        self._generation = 0
        self._restart = threading.Event()
        self._closing = False
        self._frame: Frame | None = None
        self._errors: list[str] = []
        self._warnings: list[str] = []  # what a scene's update found wrong but rendered (missing images)
        self._camera: Camera | None = None
        self._size: tuple[int, int] | None = None
        self._samples = 1
        self._target_reached = threading.Event()
        self.restarts = 0  # submissions the worker acted on (a storm folds into few)
        self.frames = 0  # passes published
        self._thread = threading.Thread(target=self._work, name="Lantern interactive render", daemon=True)
        self._thread.start()

    # -- the UI thread ----------------------------------------------------------------------------
    def submit(self, scene: SceneArrays | None = None, camera: Camera | None = None,
               size: tuple[int, int] | None = None, samples: int | None = None) -> None:
        """Record a change and return at once; fields left None keep their last value. A new scene replaces an
        unapplied one (each SceneArrays is a whole frame)."""
        with self._cond:
            if self._closing:
                return
            p = self._pending or _Submission()
            if scene is not None and p.scene is not None:
                scene = carried_changes(p.scene, scene)
            p.scene = scene if scene is not None else p.scene
            p.camera = camera if camera is not None else p.camera
            p.size = size if size is not None else p.size
            p.samples = samples if samples is not None else p.samples
            self._pending = p
            self._generation += 1
            self._target_reached.clear()
            self._restart.set()
            self._cond.notify()

    def latest(self) -> Frame | None:
        """The newest finished pass (of any submission: the UI keeps showing the last image until a new one)."""
        with self._cond:
            return self._frame

    def take_errors(self) -> list[str]:
        with self._cond:
            errors, self._errors = self._errors, []
            return errors

    def take_warnings(self) -> list[str]:
        with self._cond:
            warnings, self._warnings = self._warnings, []
            return warnings

    def wait(self, timeout: float = 60.0) -> bool:
        """Block until the newest submission reached its sample target (or failed); tests and benches only."""
        return self._target_reached.wait(timeout)

    def close(self, wait: bool = True) -> None:
        """Stop the worker at its next check; with ``wait``, wait for it (the renderer is the caller's again
        after that). Without: return at once (a UI closing its view), and ``join`` before reusing the renderer."""
        with self._cond:
            self._closing = True
            self._restart.set()
            self._cond.notify()
        if wait:
            self.join()

    def join(self) -> None:
        self._thread.join()

    @property
    def closed(self) -> bool:
        return self._closing

    # -- the worker -------------------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._closing:
                    self._cond.wait()
                if self._closing:
                    return
                submission, self._pending = self._pending, None
                generation = self._generation
                self._restart.clear()
                self.restarts += 1
            try:
                with self._guard():
                    self._apply(submission)
                    if self.renderer.scene is None or self._size is None or self._render(generation):
                        self._reached(generation)  # (nothing to render yet is a reached target too)
            except Cancelled:  # closed while a paged layer was built: the renderer released it, nothing to say
                pass
            except (SceneError, BudgetError) as e:
                self._fail(str(e))
            except MemoryError as e:
                self.renderer.release()
                self._fail(f"out of memory ({e}); the viewport's scene data was released")
            except Exception as e:  # the worker must outlive any one submission
                self._fail(f"{type(e).__name__}: {e}")

    def _fail(self, message: str) -> None:
        with self._cond:
            self._errors.append(message)
            if self._pending is None:
                self._target_reached.set()

    def _reached(self, generation: int) -> None:
        with self._cond:  # (not when a newer submission came in meanwhile: its target is not reached)
            if generation == self._generation:
                self._target_reached.set()

    def _stopped(self) -> bool:
        return self._restart.is_set()

    def _apply(self, submission: _Submission) -> None:
        self._camera = submission.camera or self._camera
        self._size = submission.size or self._size
        self._samples = submission.samples or self._samples
        if submission.scene is not None:  # (a huge scene's page build stops between its stages on close)
            self.renderer.update(submission.scene, cancelled=lambda: self._closing)
            with self._cond:
                self._warnings.extend(self.renderer.warnings)

    def _render(self, generation: int) -> bool:
        """Coarse passes of one sample, then full resolution; True when the sample target was reached."""
        r = self.renderer
        if not self._prepare(r, self._stopped):
            return False
        width, height = self._size
        for size in pixel_sizes(width, height, self.start_resolution):
            self._set_view(max(1, width // size), max(1, height // size))
            if size == 1:
                break
            report = r.render(None, self._stopped, samples=1)
            if report.cancelled:
                return False
            self._publish(size, generation)

        seconds_per_sample = None
        while r.film.samples < self._samples:
            # Passes of about REFINE_SECONDS each: the image refines REFINE_SECONDS⁻¹ times a second however
            # fast a sample is (the final render's 1, 1, 2, 4, ... passes would update a viewport ever slower).
            n = 1 if seconds_per_sample is None else int(np.clip(REFINE_SECONDS / seconds_per_sample, 1, 64))
            n = min(n, self._samples - r.film.samples)
            t0 = time.perf_counter()
            if r.render(None, self._stopped, samples=n).cancelled:
                return False
            seconds_per_sample = (time.perf_counter() - t0) / n
            self._publish(1, generation)
        return True

    def _set_view(self, width: int, height: int) -> None:
        s = self.renderer.scene.settings
        s.width, s.height = width, height
        self.renderer.set_camera(self._camera or self.renderer.scene.camera)

    def _publish(self, pixel_size: int, generation: int) -> None:
        frame = Frame(self.renderer.image(), pixel_size, self.renderer.film.samples, generation)
        with self._cond:
            self._frame = frame
            self.frames += 1
        self._on_frame()


class UiTimer:
    """The UI thread's time in each entry point (``view_update``, ``view_draw``): the viewport's budget is one
    frame of a 60 Hz display per call, whatever the scene's size."""

    def __init__(self):
        self.seconds: dict[str, list[float]] = {}

    @contextlib.contextmanager
    def measure(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds.setdefault(name, []).append(time.perf_counter() - t0)

    def worst_ms(self, name: str) -> float:
        return 1e3 * max(self.seconds.get(name, [0.0]))
