"""The wavefront's state between its stages (integrator/wavefront.py): a path slot (``PathState``), the shadow
slots of its light samples (``ShadowRays``), what a launch covers (``Wave``), and the device buffers that hold
them for one wave (``WaveBuffers``, about 0.5 KB a path). Kept apart from the stages, which are compiled per
feature set, so the renderer sizes and owns the buffers without them."""

from __future__ import annotations

import functools

import warp as wp

from ..texture.device_textures import WorkQueues
from ..trace.traverse import Hit
from .lights import Lights
from .pathtracer import SceneFeatures

MIS_SKIP = 1  # the last scatter was singular (or the camera): emitters hit are not MIS-weighted
TERMINATE_AFTER = 2  # no more scattering: only the next surface's emission (and transparency)
TERMINATE_NEXT = 4  # stop after the next surface's emission
BACKGROUND_VISIBLE = 8  # only transparent surfaces between the camera and here
KEEP_BUT_MIS_SKIP = 15 ^ MIS_SKIP  # masks that clear one flag
KEEP_BUT_BACKGROUND = 15 ^ BACKGROUND_VISIBLE
NO_DIRECT = -1  # a vertex without shadow rays out


@wp.struct
class PathState:
    origin: wp.vec3
    direction: wp.vec3
    t_min: float
    t_max: float
    throughput: wp.vec3
    radiance: wp.vec3  # this sample's so far
    pdf_bsdf: float  # of the last scatter, for MIS against light sampling
    mis_t: float  # distance since the last scatter (through transparent surfaces), for the light pdf
    cone: float  # the ray cone's width (texture filtering)
    mis_origin: wp.vec3  # the last scattering point: where light sampling would have started
    bounce: int
    diffuse: int
    glossy: int
    transmission: int
    transparent: int
    flags: int
    film_transparency: float
    rng: wp.vec3ui
    pixel: int
    sample: int  # of this wave's samples
    total: wp.vec3  # the finished samples' radiance
    total_transparency: float
    direct_weight: wp.vec3  # the throughput at the vertex whose shadow rays are out
    direct_bounce: int  # that vertex's bounce (the clamp's), or NO_DIRECT
    done: int  # this sample's path has ended


@wp.struct
class ShadowRays:
    """One slot per (path, light sample): a ray, what it brings if nothing blocks it, and its result."""

    origin: wp.array(dtype=wp.vec3)
    direction: wp.array(dtype=wp.vec3)
    t_max: wp.array(dtype=float)
    through: wp.array(dtype=wp.vec3)  # the transparency it has passed so far
    contribution: wp.array(dtype=wp.vec3)
    hops: wp.array(dtype=int)
    result: wp.array(dtype=wp.vec3)


@wp.struct
class Wave:
    """What every stage needs to know of the launch: the pixels it covers and their samples."""

    width: int
    height: int
    pixel_start: int
    sample_start: int
    samples: int
    seed: int
    slots: int  # shadow rays per path vertex
    cone_spread: float


class WaveBuffers:
    """One wave's device state: path slots, their hits and queues, and ``slots`` shadow slots per path.
    Grows to the largest wave asked of it; ``release`` frees it."""

    def __init__(self, device):
        self.device = device
        self.capacity = 0
        self.slots = 0

    def ensure(self, paths: int, slots: int) -> None:
        if paths <= self.capacity and slots == self.slots:
            return
        n = max(paths, self.capacity)
        m = n * slots
        zeros = functools.partial(wp.zeros, device=self.device)
        self.paths = zeros(n, dtype=PathState)
        self.hits = zeros(n, dtype=Hit)
        self.active, self.next_active = zeros(n, dtype=int), zeros(n, dtype=int)
        self.fresh = zeros(n, dtype=int)  # paths finish regenerated: their camera rays not traced yet
        s = ShadowRays()
        s.origin, s.direction, s.through = zeros(m, dtype=wp.vec3), zeros(m, dtype=wp.vec3), zeros(m, dtype=wp.vec3)
        s.contribution, s.result = zeros(m, dtype=wp.vec3), zeros(m, dtype=wp.vec3)
        s.t_max, s.hops = zeros(m, dtype=float), zeros(m, dtype=int)
        self.shadows = s
        self.shadow_hits = zeros(m, dtype=Hit)
        self.shadow_queue, self.next_shadow_queue = zeros(m, dtype=int), zeros(m, dtype=int)
        self.shadow_count = zeros(1, dtype=int)  # next shadow rays (shade's and the shadow stages')
        self.path_counts = zeros(2, dtype=int)  # [next paths, regenerated paths] (finish's)
        self.texture_queues = WorkQueues(max(n, m), self.device)  # paths or shadow slots that wait on tiles
        self.capacity, self.slots = n, slots

    @property
    def nbytes(self) -> int:
        if not self.capacity:
            return 0
        arrays = [self.paths, self.hits, self.active, self.next_active, self.fresh, self.shadow_hits,
                  self.shadow_queue, self.next_shadow_queue, self.shadow_count, self.path_counts,
                  *self.texture_queues.arrays]
        s = self.shadows
        arrays += [s.origin, s.direction, s.through, s.contribution, s.result, s.t_max, s.hops]
        return sum(a.capacity for a in arrays)

    def release(self) -> None:
        for name in ("paths", "hits", "active", "next_active", "fresh", "shadows", "shadow_hits", "shadow_queue",
                     "next_shadow_queue", "shadow_count", "path_counts", "texture_queues"):
            self.__dict__.pop(name, None)
        self.capacity = self.slots = 0


def shadow_slots(lights: Lights, features: SceneFeatures) -> int:
    """Shadow rays per path vertex (``light_sample_count``'s first value, on the host)."""
    analytic = 0
    if features.lights:
        analytic = lights.shapes.count if lights.shapes.sample_all else 1
    return analytic + int(features.emitters) + int(features.world_map)


def feature_flags(features: SceneFeatures) -> tuple[bool, ...]:
    m = features.materials
    return (features.lights, features.light_hits, features.emitters, features.smooth_normals, m.glossy,
            m.transmission, m.transparency, m.mixed, features.textures, features.world_map)
