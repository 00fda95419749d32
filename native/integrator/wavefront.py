"""Wavefront path tracing (Laine, Karras and Aila 2013, "Megakernels considered harmful"): a path's life split
into stages, each one kernel over a compacted queue of the paths (or shadow rays) that need it.

    generate -> [trace -> shade -> trace shadows -> resolve shadows (repeat while any pass through
                 transparent surfaces) -> finish] while any path is alive

- **generate** (``start_paths``) gives every pixel of the wave its first camera ray;
- **trace** finds each live path's closest hit; it is the one stage that reads geometry, so a tracer that must
  wait for absent pages (``native/ooc``) can park rays there without the other stages knowing;
- **shade** does everything ``pathtracer`` defines for a vertex: lights passed, emission with MIS, next-event
  estimation (its shadow rays queued, one slot each, not traced), the BSDF's sample and Russian roulette;
  it and the shadow stages are the ones that read textures: while texture tiles stream (``ooc.texture_cache``),
  a path or shadow slot whose lookups met an absent tile keeps its state, is queued, and is done again after a
  round of uploads (``run_wave``'s ``texture_stage``), so streaming changes no image;
- **shadow rays** are traced (any hit; closest hit through transparent surfaces, whose transparency tints
  them, hop by hop, each hop one more round of the two shadow stages); with the paged layer a vertex's shadow
  rays (their first hop) and its continuing paths' next rays cross the layer in one paged trace, before finish,
  so that their page rounds overlap and the pages they share move once;
- **finish** adds each vertex's direct light (its slots summed in order, then clamped, as Cycles does),
  retires a finished sample into the pixel's total and starts the pixel's next sample in the same path slot
  (regeneration keeps the wave full), or writes the pixel when its last sample is done; live paths are
  appended to the next queue (compaction).

Random numbers are drawn in the same order as one path per thread would, so the images equal the sequential
integrator's for the same seed. Every stage is specialised by the scene's ``SceneFeatures``; the stages of one
feature set share one module (one compile).
"""

from __future__ import annotations

import functools

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..texture.device_textures import TextureWork, for_work, requeue, work_missed
from ..trace import NO_HIT, SceneGeometry
from ..trace.traverse import STACK_SIZE, Hit
from .camera_rays import CameraParams, camera_ray
from .lights import Lights
from .pathtracer import RAY_T_MAX, ROULETTE_START_BOUNCE, PathSettings, SceneFeatures, Shading, \
    clamp_contribution, path_functions, power_heuristic, spawn_origin
from .sampling import hash_pixel, next_pair, next_sample, sample_cosine_hemisphere, sample_filter, sampler_init
from .surface import LABEL_DIFFUSE, LABEL_REFLECT, LABEL_SINGULAR, LABEL_TRANSPARENT, bsdf_sample
from .texturing import material_transparency
from .wave_state import BACKGROUND_VISIBLE, KEEP_BUT_BACKGROUND, KEEP_BUT_MIS_SKIP, MIS_SKIP, NO_DIRECT, \
    TERMINATE_AFTER, TERMINATE_NEXT, PathState, ShadowRays, Wave, WaveBuffers, feature_flags
from .world import world_pdf, world_radiance

CPU_CHUNK = 64  # queue entries per CPU thread (see the stages)


wp.set_module_options(KERNEL_OPTIONS)  # (the paged layer's kernels below)


@functools.lru_cache(maxsize=None)
def wavefront_kernels(features: SceneFeatures):
    """The stages for scenes with ``features`` (one module, compiled once per feature set)."""
    fn = path_functions(features)
    trace_ray, surface_at, light_sample = fn.trace_ray, fn.surface_at, fn.light_sample
    light_sample_count, lights_along = fn.light_sample_count, fn.lights_along
    emitter_mis_weight, vertex_bsdf = fn.emitter_mis_weight, fn.vertex_bsdf
    HAS_LIGHT_HITS = features.light_hits
    HAS_EMITTERS = features.emitters
    HAS_TEXTURES = features.textures
    HAS_WORLD_MAP = features.world_map
    READS_TEXTURES = HAS_TEXTURES or HAS_WORLD_MAP  # (the shading stage reads the world's map too)
    HAS_BSDF = not features.materials.diffuse_only
    HAS_TRANSPARENCY = features.materials.transparency
    module = wp.get_module(f"{__name__}.stages_" + "".join("1" if f else "0" for f in feature_flags(features)))
    module.options.update(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

    @wp.func
    def begin_sample(cam: CameraParams, filter_table: wp.array(dtype=float), wave: Wave, pixel: int, sample: int,
                     total: wp.vec3, total_transparency: float) -> PathState:
        p = PathState()
        px = pixel % wave.width
        py = pixel // wave.width  # row 0 is the bottom row, as in Blender's render buffers
        state = sampler_init(hash_pixel(wave.seed, pixel), wave.sample_start + sample)
        u_x, u_y, state = next_pair(state)
        fx = sample_filter(filter_table, u_x)
        fy = sample_filter(filter_table, u_y)
        u = 2.0 * (float(px) + 0.5 + fx) / float(wave.width) - 1.0
        v = 2.0 * (float(py) + 0.5 + fy) / float(wave.height) - 1.0
        o, d, t0, t1 = camera_ray(cam, u, v)
        p.origin = o
        p.direction = d
        p.t_min = t0
        p.t_max = t1
        p.throughput = wp.vec3(1.0)
        p.radiance = wp.vec3(0.0)
        p.pdf_bsdf = 0.0
        p.mis_t = 0.0
        p.cone = cam.pixel_width
        p.mis_origin = o
        p.bounce = 0
        p.diffuse = 0
        p.glossy = 0
        p.transmission = 0
        p.transparent = 0
        p.flags = MIS_SKIP | BACKGROUND_VISIBLE
        p.film_transparency = 0.0
        p.rng = state
        p.pixel = pixel
        p.sample = sample
        p.total = total
        p.total_transparency = total_transparency
        p.direct_weight = wp.vec3(0.0)
        p.direct_bounce = NO_DIRECT
        p.done = 0
        return p

    @wp.func
    def shade_vertex(geo: SceneGeometry, sh: Shading, lights: Lights, path: PathSettings, wave: Wave, p: PathState,
                     hit: Hit, index: int, shadows: ShadowRays) -> PathState:
        """The path's next state; its shadow rays written to its slots (``hops`` 0 where one is to be traced,
        -1 where the light's contribution is known: ``shade`` queues them once the work is kept)."""
        o = p.origin
        d = p.direction
        state = p.rng
        mis_skip = (p.flags & MIS_SKIP) != 0
        background_visible = (p.flags & BACKGROUND_VISIBLE) != 0
        escaped = hit.instance == NO_HIT
        if wp.static(HAS_LIGHT_HITS):
            found, lights_hit = lights_along(lights, o, d, p.t_min, wp.where(escaped, p.t_max, hit.t), escaped,
                                             background_visible, p.mis_origin, mis_skip, p.pdf_bsdf)
            if lights_hit > 0:
                p.radiance += clamp_contribution(wp.cw_mul(p.throughput, found), p.bounce, path)
                if not escaped:  # each light passed counts as a transparent bounce, as in Cycles
                    p.transparent += lights_hit
                    if p.transparent >= path.transparent_bounces:
                        p.done = 1
                        return p
        if escaped:
            if background_visible and path.film_transparent != 0:
                p.film_transparency = (p.throughput[0] + p.throughput[1] + p.throughput[2]) / 3.0
            else:
                sky = sh.world.color
                if wp.static(HAS_WORLD_MAP):
                    sky = world_radiance(sh.world, sh.textures, d)
                    if not mis_skip:
                        sky = sky * power_heuristic(p.pdf_bsdf, world_pdf(sh.world, d))
                p.radiance += clamp_contribution(wp.cw_mul(p.throughput, sky), p.bounce, path)
            p.done = 1
            return p
        p.mis_t += hit.t
        p.cone += wave.cone_spread * hit.t
        sp = surface_at(geo, sh, hit.instance, hit.triangle, hit.b1, hit.b2, d)
        wi = -d
        found_bsdf, b, albedo, emission, state = vertex_bsdf(geo, sh, sp, wi, p.cone, state)
        if not found_bsdf:  # a material without closures: black, as in Cycles
            p.rng = state
            p.done = 1
            return p
        if emission[0] > 0.0 or emission[1] > 0.0 or emission[2] > 0.0:
            weight = float(1.0)
            if wp.static(HAS_EMITTERS):
                if not mis_skip:
                    weight = emitter_mis_weight(lights, sh.emission[sp.material], sp.geometric_normal, d, p.mis_t,
                                                p.pdf_bsdf)
            p.radiance += clamp_contribution(wp.cw_mul(p.throughput, emission) * weight, p.bounce, path)
        if (p.flags & TERMINATE_NEXT) != 0:
            p.rng = state
            p.done = 1
            return p
        terminate_after = (p.flags & TERMINATE_AFTER) != 0
        if wp.static(not HAS_BSDF):
            if p.bounce > path.max_bounces or p.diffuse > path.diffuse_bounces:
                p.rng = state
                p.done = 1
                return p
        if wp.static(HAS_BSDF):
            if terminate_after:  # past the bounce limits only transparency passes the ray on
                if b.transparent_s <= 0.0:
                    p.rng = state
                    p.done = 1
                    return p
                b.diffuse_s = 0.0
                b.specular_s = 0.0
                b.metal_s = 0.0
                b.glass_s = 0.0
                b.coat_s = 0.0
        if not terminate_after:  # next-event estimation: its shadow rays queued, not traced
            counts = light_sample_count(lights)
            for k in range(counts[0]):
                origin, to_light, distance, unshadowed, needs_ray, state = light_sample(
                    geo, sh, lights, sp, b, albedo, wi, k, counts[1], counts[2], state)
                slot = index * wave.slots + k
                if needs_ray:
                    shadows.origin[slot] = origin
                    shadows.direction[slot] = to_light
                    shadows.t_max[slot] = distance
                    shadows.through[slot] = wp.vec3(1.0)
                    shadows.contribution[slot] = unshadowed
                    shadows.hops[slot] = 0
                    shadows.result[slot] = wp.vec3(0.0)
                else:
                    shadows.hops[slot] = -1
                    shadows.result[slot] = unshadowed
            p.direct_weight = p.throughput
            p.direct_bounce = p.bounce
        if wp.static(HAS_BSDF):
            u1, u2, state = next_pair(state)
            u_lobe, state = next_sample(state)
            wo, value, pdf, label = bsdf_sample(b, wi, u1, u2, u_lobe)
            if pdf <= 0.0:
                p.rng = state
                p.done = 1
                return p
            p.throughput = wp.cw_mul(p.throughput, value / pdf)
            if (label & LABEL_TRANSPARENT) != 0:
                p.transparent += 1
                if p.transparent >= path.transparent_bounces:
                    p.flags = p.flags | TERMINATE_NEXT
                p.origin = spawn_origin(sp, -sp.geometric_normal)
                p.t_min = 0.0
                p.t_max = RAY_T_MAX
                p.rng = state
                return p
            p.flags = p.flags & KEEP_BUT_BACKGROUND
            p.bounce += 1
            if (label & LABEL_REFLECT) != 0:
                if (label & LABEL_DIFFUSE) != 0:
                    p.diffuse += 1
                    terminate_after = terminate_after or p.diffuse > path.diffuse_bounces
                else:
                    p.glossy += 1
                    terminate_after = terminate_after or p.glossy > path.glossy_bounces
                p.origin = spawn_origin(sp, sp.geometric_normal)
            else:
                p.transmission += 1
                terminate_after = terminate_after or p.transmission > path.transmission_bounces
                p.origin = spawn_origin(sp, -sp.geometric_normal)
            terminate_after = terminate_after or p.bounce > path.max_bounces
            if terminate_after:
                p.flags = p.flags | TERMINATE_AFTER
            if (label & LABEL_SINGULAR) != 0:
                p.flags = p.flags | MIS_SKIP
            else:
                p.flags = p.flags & KEEP_BUT_MIS_SKIP
            p.mis_origin = sp.position
            p.pdf_bsdf = pdf
            p.direction = wo
        else:
            u1, u2, state = next_pair(state)
            d_next = sample_cosine_hemisphere(sp.shading_normal, u1, u2)
            if wp.dot(d_next, sp.geometric_normal) <= 0.0:
                p.rng = state
                p.done = 1
                return p
            p.direction = d_next
            p.flags = p.flags & KEEP_BUT_BACKGROUND & KEEP_BUT_MIS_SKIP
            p.mis_origin = sp.position
            p.pdf_bsdf = wp.max(wp.dot(d_next, sp.shading_normal), 0.0) / wp.pi
            p.throughput = wp.cw_mul(p.throughput, albedo)
            p.origin = spawn_origin(sp, sp.geometric_normal)
            p.bounce += 1
            p.diffuse += 1
        if p.bounce >= ROULETTE_START_BOUNCE:
            survive = wp.min(wp.max(p.throughput[0], wp.max(p.throughput[1], p.throughput[2])), 1.0)
            u_survive, state = next_sample(state)
            if survive <= 0.0 or u_survive >= survive:
                p.rng = state
                p.done = 1
                return p
            p.throughput = p.throughput / survive
        p.mis_t = 0.0
        p.t_min = 0.0
        p.t_max = RAY_T_MAX
        p.rng = state
        return p

    @wp.func
    def resolve_one(geo: SceneGeometry, sh: Shading, path: PathSettings, shadows: ShadowRays, slot: int, hit: Hit,
                    next_queue: wp.array(dtype=int), next_count: wp.array(dtype=int)):
        """Unblocked: the slot's result is its contribution (times the transparency passed); blocked by
        something opaque, or after ``transparent_bounces`` transparent surfaces: zero; else one more hop."""
        if hit.instance == NO_HIT:
            shadows.result[slot] = wp.cw_mul(shadows.contribution[slot], shadows.through[slot])
            return
        if wp.static(not HAS_TRANSPARENCY):
            shadows.result[slot] = wp.vec3(0.0)
            return
        d = shadows.direction[slot]
        sp = surface_at(geo, sh, hit.instance, hit.triangle, hit.b1, hit.b2, d)
        through = shadows.through[slot]
        if wp.static(HAS_TEXTURES):  # alpha maps: the transparency where the shadow ray crosses
            through = wp.cw_mul(through, material_transparency(sh.closures, sh.closure_textures, sh.textures,
                                                               sp.material, sp.uv, -1.0e6))
            if work_missed(sh.textures):  # (done again once its tiles are in: nothing written)
                return
        else:
            through = wp.cw_mul(through, sh.transparency[sp.material])
        hops = shadows.hops[slot] + 1
        if (through[0] <= 0.0 and through[1] <= 0.0 and through[2] <= 0.0) or hops > path.transparent_bounces:
            shadows.result[slot] = wp.vec3(0.0)
            return
        shadows.through[slot] = through
        shadows.hops[slot] = hops
        shadows.origin[slot] = spawn_origin(sp, -sp.geometric_normal)
        shadows.t_max[slot] = shadows.t_max[slot] - hit.t
        next_queue[wp.atomic_add(next_count, 0, 1)] = slot

    @wp.func
    def finish_one(cam: CameraParams, filter_table: wp.array(dtype=float), path: PathSettings, wave: Wave,
                   p: PathState, i: int, shadows: ShadowRays, film: wp.array(dtype=wp.vec3),
                   film_transparency: wp.array(dtype=float), next_active: wp.array(dtype=int),
                   next_count: wp.array(dtype=int), fresh: wp.array(dtype=int)) -> PathState:
        if p.direct_bounce != NO_DIRECT:
            direct = wp.vec3(0.0)
            for k in range(wave.slots):
                direct += shadows.result[i * wave.slots + k]
            p.radiance += clamp_contribution(wp.cw_mul(p.direct_weight, direct), p.direct_bounce, path)
            p.direct_bounce = NO_DIRECT
        if p.done != 0:
            total = p.total + p.radiance
            transparency = p.total_transparency + p.film_transparency
            if p.sample + 1 >= wave.samples:
                film[p.pixel] = film[p.pixel] + total
                if path.film_transparent != 0:
                    film_transparency[p.pixel] = film_transparency[p.pixel] + transparency
                return p
            p = begin_sample(cam, filter_table, wave, p.pixel, p.sample + 1, total, transparency)
            fresh[wp.atomic_add(next_count, 1, 1)] = i  # (its camera ray not traced yet: run_wave's paged flow)
        next_active[wp.atomic_add(next_count, 0, 1)] = i
        return p

    # Each thread takes ``chunk`` queue entries (1 on a GPU): Warp's CPU backend copies a launch's arguments
    # (the scene's structs, kilobytes) once per thread, which one entry a thread would pay per ray.
    def start_paths(cam: CameraParams, filter_table: wp.array(dtype=float), wave: Wave,
                    paths: wp.array(dtype=PathState), active: wp.array(dtype=int)):
        i = wp.tid()
        paths[i] = begin_sample(cam, filter_table, wave, wave.pixel_start + i, 0, wp.vec3(0.0), 0.0)
        active[i] = i

    def trace_paths(geo: SceneGeometry, paths: wp.array(dtype=PathState), active: wp.array(dtype=int),
                    hits: wp.array(dtype=Hit), count: int, chunk: int):
        first = wp.tid() * chunk
        stack = wp.zeros(shape=STACK_SIZE, dtype=int)
        for j in range(wp.min(chunk, count - first)):
            i = active[first + j]
            if paths[i].done != 0:  # (ended at its last vertex: run_wave's paged flow traces before finish)
                continue
            hits[i] = trace_ray(geo, paths[i].origin, paths[i].direction, paths[i].t_min, paths[i].t_max, False,
                                stack)

    def shade(geo: SceneGeometry, sh: Shading, lights: Lights, path: PathSettings, wave: Wave,
              paths: wp.array(dtype=PathState), active: wp.array(dtype=int), hits: wp.array(dtype=Hit),
              shadows: ShadowRays, shadow_queue: wp.array(dtype=int), shadow_count: wp.array(dtype=int),
              waits: TextureWork, count: int, chunk: int):
        """Each path's vertex; one that met an absent texture tile is kept as it was and queued in ``retry``."""
        first = wp.tid() * chunk
        s = sh
        for j in range(wp.min(chunk, count - first)):
            i = active[first + j]
            if wp.static(READS_TEXTURES):
                s.textures = for_work(sh.textures, waits, wp.tid(), i)
            p = shade_vertex(geo, s, lights, path, wave, paths[i], hits[i], i, shadows)
            if wp.static(READS_TEXTURES):
                if work_missed(s.textures):
                    requeue(waits, i)
                    continue
            paths[i] = p
            if p.direct_bounce != NO_DIRECT:
                for k in range(wave.slots):
                    if shadows.hops[i * wave.slots + k] == 0:
                        shadow_queue[wp.atomic_add(shadow_count, 0, 1)] = i * wave.slots + k

    def trace_shadows(geo: SceneGeometry, shadows: ShadowRays, queue: wp.array(dtype=int),
                      hits: wp.array(dtype=Hit), keep_hits: int, count: int, chunk: int):
        """Opaque scenes resolve here (any hit: blocked or not) unless ``keep_hits`` (the paged layer has
        its say first); through transparent surfaces the closest hit goes on to ``resolve_shadows``."""
        first = wp.tid() * chunk
        stack = wp.zeros(shape=STACK_SIZE, dtype=int)
        for j in range(wp.min(chunk, count - first)):
            slot = queue[first + j]
            hit = trace_ray(geo, shadows.origin[slot], shadows.direction[slot], 0.0, shadows.t_max[slot],
                            wp.static(not HAS_TRANSPARENCY), stack)
            if wp.static(HAS_TRANSPARENCY) or keep_hits != 0:
                hits[slot] = hit
            elif hit.instance == NO_HIT:
                shadows.result[slot] = shadows.contribution[slot]

    def resolve_shadows(geo: SceneGeometry, sh: Shading, path: PathSettings, shadows: ShadowRays,
                        queue: wp.array(dtype=int), hits: wp.array(dtype=Hit), next_queue: wp.array(dtype=int),
                        next_count: wp.array(dtype=int), waits: TextureWork, count: int, chunk: int):
        first = wp.tid() * chunk
        s = sh
        for j in range(wp.min(chunk, count - first)):
            slot = queue[first + j]
            if wp.static(HAS_TEXTURES):
                s.textures = for_work(sh.textures, waits, wp.tid(), slot)
            resolve_one(geo, s, path, shadows, slot, hits[slot], next_queue, next_count)
            if wp.static(HAS_TEXTURES):
                if work_missed(s.textures):
                    requeue(waits, slot)

    def finish(cam: CameraParams, filter_table: wp.array(dtype=float), path: PathSettings, wave: Wave,
               paths: wp.array(dtype=PathState), active: wp.array(dtype=int), shadows: ShadowRays,
               film: wp.array(dtype=wp.vec3), film_transparency: wp.array(dtype=float),
               next_active: wp.array(dtype=int), next_count: wp.array(dtype=int), fresh: wp.array(dtype=int),
               count: int, chunk: int):
        """``next_count``: [live paths, the regenerated among them, listed in ``fresh``]."""
        first = wp.tid() * chunk
        for j in range(wp.min(chunk, count - first)):
            i = active[first + j]
            paths[i] = finish_one(cam, filter_table, path, wave, paths[i], i, shadows, film, film_transparency,
                                  next_active, next_count, fresh)

    make = functools.partial(wp.kernel, enable_backward=False, module=module)
    return {f.__name__: make(f) for f in (start_paths, trace_paths, shade, trace_shadows, resolve_shadows, finish)}


@wp.func
def layer_hit(hit: Hit, t: float, triangle: int, uv: wp.vec2, instance_first: wp.array(dtype=int),
              instance_id: wp.array(dtype=int), instances: int) -> Hit:
    """The paged layer's hit, nearer than ``hit`` by construction (its rays end there), named as the
    resident traversal names hits: the instance (found by bisection over the layer's instance ranges) and the
    triangle within its mesh."""
    if triangle < 0:
        return hit
    lo = int(0)
    hi = instances - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if instance_first[mid] <= triangle:
            lo = mid
        else:
            hi = mid - 1
    h = Hit()
    h.t = t
    h.instance = instance_id[lo]
    h.triangle = triangle - instance_first[lo]
    h.b1 = uv[0]
    h.b2 = uv[1]
    return h


@wp.kernel
def gather_path_rays(paths: wp.array(dtype=PathState), active: wp.array(dtype=int), hits: wp.array(dtype=Hit),
                     origins: wp.array(dtype=wp.vec3), directions: wp.array(dtype=wp.vec3),
                     t_min: wp.array(dtype=float), t_max: wp.array(dtype=float)):
    """The live paths' rays for the paged layer, each ending at its resident hit (an ended path's: none)."""
    j = wp.tid()
    i = active[j]
    origins[j] = paths[i].origin
    directions[j] = paths[i].direction
    t_min[j] = wp.where(paths[i].done != 0, 1.0, paths[i].t_min)
    t_max[j] = wp.where(paths[i].done != 0, 0.0, wp.where(hits[i].instance == NO_HIT, paths[i].t_max, hits[i].t))


@wp.kernel
def merge_layer_hits(queue: wp.array(dtype=int), hits: wp.array(dtype=Hit), best_t: wp.array(dtype=float),
                     best_triangle: wp.array(dtype=int), best_uv: wp.array(dtype=wp.vec2),
                     instance_first: wp.array(dtype=int), instance_id: wp.array(dtype=int), instances: int):
    """The layer's hits of a gathered batch into ``hits`` at the queue's indices (path slots or shadow slots)."""
    j = wp.tid()
    k = queue[j]
    hits[k] = layer_hit(hits[k], best_t[j], best_triangle[j], best_uv[j], instance_first, instance_id, instances)


@wp.kernel
def gather_shadow_rays(shadows: ShadowRays, queue: wp.array(dtype=int), hits: wp.array(dtype=Hit), any_hit: int,
                       origins: wp.array(dtype=wp.vec3), directions: wp.array(dtype=wp.vec3),
                       t_min: wp.array(dtype=float), t_max: wp.array(dtype=float)):
    """Queued shadow rays for the paged layer: up to their resident hit (closest hit), or none at all for an
    opaque scene's rays already blocked."""
    j = wp.tid()
    slot = queue[j]
    origins[j] = shadows.origin[slot]
    directions[j] = shadows.direction[slot]
    t_min[j] = 0.0
    blocked = hits[slot].instance != NO_HIT
    t_max[j] = wp.where(blocked, wp.where(any_hit != 0, 0.0, hits[slot].t), shadows.t_max[slot])


def run_wave(features: SceneFeatures, buffers: WaveBuffers, geo: SceneGeometry, sh: Shading, lights: Lights,
             cam: CameraParams, filter_table: wp.array, path: PathSettings, wave: Wave, count: int,
             film: wp.array, film_transparency: wp.array, layer=None, cancelled=None, textures=None) -> bool:
    """Render ``wave.samples`` samples of ``count`` pixels from ``wave.pixel_start`` into the film, tracing
    the paged layer (``render.paged_layer.PagedLayer``, if any) after the resident geometry and loading the
    texture tiles (``textures``: the ``ooc.texture_cache.TextureCache`` behind ``sh.textures``) that shading
    asks for. False when ``cancelled()`` stopped it between page rounds (the film then holds part of the
    wave)."""
    k = wavefront_kernels(features)
    buffers.ensure(count, wave.slots)
    b, device = buffers, buffers.device
    chunk = 1 if device.is_cuda else CPU_CHUNK
    transparency = features.materials.transparency

    def stage(name: str, n: int, *inputs) -> None:
        wp.launch(k[name], dim=(n + chunk - 1) // chunk, inputs=[*inputs, n, chunk], device=device)

    def texture_stage(name: str, n: int, queue, inputs) -> bool:
        """``stage`` over ``queue`` (its inputs around it), with the texture cache's rounds for work that
        waited on tiles. False when cancelled between rounds."""
        launch = lambda q, count, work: stage(name, count, *inputs(q), work)
        if textures is None:
            launch(queue, n, b.texture_queues.work(0))
            return True
        return textures.with_rounds(launch, queue, n, b.texture_queues, cancelled)

    def through_layer(n: int, batches) -> bool:
        """One paged trace of the layer's rays: ``batches`` of (count, gather kernel, its inputs, queue, hits),
        gathered one after another into the layer's ray arrays (a batch of shadow rays first: the any-hit ones,
        in an opaque scene) and merged back into each batch's hits. False when cancelled between rounds."""
        origins, directions, t_min, t_max = layer.rays(n)
        at = 0
        for count, gather, gather_inputs, _, _ in batches:
            if count:
                wp.launch(gather, dim=count, device=device, inputs=[*gather_inputs, origins[at:], directions[at:],
                                                                      t_min[at:], t_max[at:]])
            at += count
        any_hit = batches[0][0] if batches[0][1] is gather_shadow_rays and not transparency else 0
        if layer.trace(n, cancelled, any_hit).cancelled:
            return False
        tracer, at = layer.tracer, 0
        for count, _, _, queue, hits in batches:
            if count:
                wp.launch(merge_layer_hits, dim=count, device=device,
                          inputs=[queue, hits, tracer.best_t[at:], tracer.best_triangle[at:], tracer.best_uv[at:],
                                  layer.instance_first, layer.instance_id, layer.instance_count])
            at += count
        return True

    def path_batch(n: int, queue):
        return n, gather_path_rays, [b.paths, queue, b.hits], queue, b.hits

    def shadow_batch(n: int):
        return n, gather_shadow_rays, [b.shadows, b.shadow_queue, b.shadow_hits, int(not transparency)], \
            b.shadow_queue, b.shadow_hits

    def resolve(shadows: int) -> int:
        """The traced shadow rays' results (or their next hops through transparent surfaces): how many hop on,
        -1 when cancelled between texture rounds."""
        b.shadow_count.zero_()
        if not texture_stage("resolve_shadows", shadows, b.shadow_queue, lambda queue: [
                geo, sh, path, b.shadows, queue, b.shadow_hits, b.next_shadow_queue, b.shadow_count]):
            return -1
        b.shadow_queue, b.next_shadow_queue = b.next_shadow_queue, b.shadow_queue
        return int(b.shadow_count.numpy()[0])

    wp.launch(k["start_paths"], dim=count, inputs=[cam, filter_table, wave, b.paths, b.active], device=device)
    live = count
    # Paths whose next rays still need tracing: all of them at first. With the paged layer, a vertex's shadow
    # rays and its continuing paths' next rays cross the layer in one paged trace (their rounds overlap, and
    # they start from the same surfaces, so from the same pages), leaving only the regenerated paths' camera
    # rays (``fresh``) for the next vertex's trace.
    untraced, untraced_queue = live, b.active
    while live > 0:
        if untraced:
            stage("trace_paths", untraced, geo, b.paths, untraced_queue, b.hits)
            if layer is not None and not through_layer(untraced, [path_batch(untraced, untraced_queue)]):
                return False
        b.shadow_count.zero_()
        if not texture_stage("shade", live, b.active, lambda queue: [
                geo, sh, lights, path, wave, b.paths, queue, b.hits, b.shadows, b.shadow_queue, b.shadow_count]):
            return False
        shadows = int(b.shadow_count.numpy()[0])
        if layer is not None:  # the shadow rays' first hop and the paths' next rays, through the layer at once
            if shadows:
                stage("trace_shadows", shadows, geo, b.shadows, b.shadow_queue, b.shadow_hits, 1)
            stage("trace_paths", live, geo, b.paths, b.active, b.hits)
            if not through_layer(shadows + live, [shadow_batch(shadows), path_batch(live, b.active)]):
                return False
            shadows = resolve(shadows) if shadows else 0
            if shadows < 0:
                return False
        while shadows > 0:  # (hops through transparent surfaces; without the layer, every shadow ray)
            stage("trace_shadows", shadows, geo, b.shadows, b.shadow_queue, b.shadow_hits, int(layer is not None))
            if layer is not None and not through_layer(shadows, [shadow_batch(shadows)]):
                return False
            if not transparency and layer is None:
                break
            shadows = resolve(shadows)
            if shadows < 0:
                return False
        b.path_counts.zero_()
        stage("finish", live, cam, filter_table, path, wave, b.paths, b.active, b.shadows, film, film_transparency,
              b.next_active, b.path_counts, b.fresh)
        b.active, b.next_active = b.next_active, b.active
        live, regenerated = (int(x) for x in b.path_counts.numpy())
        untraced, untraced_queue = (regenerated, b.fresh) if layer is not None else (live, b.active)
    return True
