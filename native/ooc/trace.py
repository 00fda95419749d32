"""Closest-hit tracing through a paged mesh: rays walk the resident top tree and the resident pages; a ray that
needs an absent page records a request (one per page a round), parks with its whole traversal state (its
stack of references and entry distances, its best hit) and stops. The host then uploads the requested pages
(``cache.PageCache.upload``) and launches again; parked rays resume exactly where they stopped. The loop ends
when a round requests nothing.

Each round after the first runs only the rays that parked (their ids listed by the round that parked them), so
a small cache's many rounds cost in proportion to the rays still waiting, not to all of them. A round's walk
keeps its stack in the thread's own memory; the global copy is read when a parked ray resumes and written when
it parks. The host and the device meet once a round (``PagedTracer``: one read-back, then the upload's copies).

Why the state is kept, not restarted: a ray resumed from its own stack does the same box and triangle tests,
in the same order, as if every page had been resident, so a render through a cache of a handful of pages is
bit for bit the fully resident one, and no work is repeated.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..intrinsics import float_as_int, int_as_float, load_word_read_only
from ..trace.intersect import RayFrame, intersect_box, intersect_triangle, make_ray_frame
from .cache import PageCache
from .page_read import page_child, page_triangle_id, page_vertex, page_view
from .pages import CORNER_WORDS, MAX_DEFERRED, NO_CHILD, NODES_PER_PAGE_REF, STACK_DEPTH, TOP_WIDTH, PagedMesh

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

# device bytes a ray of a batch holds in the tracer: its parked stack (a reference and a distance an entry), its
# depth, best distance, triangle, barycentrics, status, id and two rounds' parked lists
TRACER_RAY_BYTES = 2 * 4 * STACK_DEPTH + 4 * 4 + 8 + 3 * 4
ACTIVE, PARKED, DONE = 0, 1, 2
DEFER_PAGES = 8  # absent pages a ray sets aside in a round before it parks (bench/bench_paged_render.py --defer)
REPORT_PAGES = 4096  # requested pages a round's one read-back carries (more come in a second)
# (MAX_DEFERRED, pages.py: the kernel's room for them, a ray's registers; the tracer clamps defer_pages to it)
deferred_refs = wp.types.vector(length=MAX_DEFERRED, dtype=wp.int32)
deferred_ts = wp.types.vector(length=MAX_DEFERRED, dtype=wp.float32)


@wp.func
def push(stack_ref: wp.array(dtype=int), stack_t: wp.array(dtype=float), overflow: wp.array(dtype=int), sp: int,
         ref: int, t: float) -> int:
    """Push a child the ray entered (``t`` >= 0) onto its stack; a full stack counts an overflow."""
    if t < 0.0:
        return sp
    if sp >= STACK_DEPTH:
        wp.atomic_add(overflow, 0, 1)
        return sp
    stack_ref[sp] = ref
    stack_t[sp] = t
    return sp + 1


@wp.func
def top_child(f: RayFrame, top_children: wp.array(dtype=int), top_lo: wp.array(dtype=wp.vec3),
              top_hi: wp.array(dtype=wp.vec3), at: int, t_min: float, t_max: float):
    """(reference, entry distance or -1) of a top node's child slot ``at`` (-1 for ``NO_CHILD``)."""
    child = top_children[at]
    if child == NO_CHILD:
        return child, -1.0
    return child, intersect_box(f, top_lo[at], top_hi[at], t_min, t_max)


@wp.func
def farther_first(ra: int, ta: float, rb: int, tb: float):
    if tb > ta:
        return rb, tb, ra, ta
    return ra, ta, rb, tb


@wp.func
def request_page(requested: wp.array(dtype=int), requests: wp.array(dtype=int), request_count: wp.array(dtype=int),
                 demand: wp.array(dtype=int), page: int):
    """Ask for ``page`` (listed once a round however many rays ask) and count one more ray waiting on it."""
    if wp.atomic_cas(requested, page, 0, 1) == 0:
        k = wp.atomic_add(request_count, 0, 1)
        if k < requests.shape[0]:
            requests[k] = page
    wp.atomic_add(demand, page, 1)


@wp.func
def just_above(t: float) -> float:
    """The next float above a positive ``t``: a triangle test's bound that admits a tie at ``t``."""
    if t >= 3.0e38:  # (the largest floats and infinity stay: one more would be infinity or a NaN)
        return t
    return int_as_float(float_as_int(t) + 1)


@wp.kernel
def start_rays(root: int, t_max: wp.array(dtype=float), stack_ref: wp.array2d(dtype=int),
               stack_t: wp.array2d(dtype=float), depth: wp.array(dtype=int), best_t: wp.array(dtype=float),
               best_triangle: wp.array(dtype=int), status: wp.array(dtype=int)):
    """Each ray of a batch at the root (entry distance 0), with no hit yet: the buffers hold the last batch's."""
    r = wp.tid()
    stack_ref[r, 0] = root
    stack_t[r, 0] = 0.0
    depth[r] = 1
    best_t[r] = t_max[r]
    best_triangle[r] = -1
    status[r] = ACTIVE


@wp.kernel
def trace_round(origins: wp.array(dtype=wp.vec3), directions: wp.array(dtype=wp.vec3), t_min: wp.array(dtype=float),
                top_children: wp.array(dtype=int), top_lo: wp.array(dtype=wp.vec3),
                top_hi: wp.array(dtype=wp.vec3), arena: wp.array(dtype=wp.uint32), page_words: int,
                page_table: wp.array(dtype=int), referenced: wp.array(dtype=int),
                stack_ref: wp.array2d(dtype=int), stack_t: wp.array2d(dtype=float), depth: wp.array(dtype=int),
                best_t: wp.array(dtype=float), best_triangle: wp.array(dtype=int), best_uv: wp.array(dtype=wp.vec2),
                status: wp.array(dtype=int), requested: wp.array(dtype=int), demand: wp.array(dtype=int),
                requests: wp.array(dtype=int), request_count: wp.array(dtype=int),
                overflow: wp.array(dtype=int), visits: wp.array(dtype=int), ray_ids: wp.array(dtype=int),
                parked_ids: wp.array(dtype=int), any_hit_rays: int, defer_pages: int):
    """One round over the rays ``ray_ids`` names (all of them first, then the parked ones); the first
    ``any_hit_rays`` of the batch end at the first triangle they hit (shadow rays), the others at the closest. A
    ray that meets an absent page requests it and sets it aside, walking on through the rest of its stack
    (``defer_pages`` of them; then, or when nothing else is left, it parks with them back on its stack): a small cache then serves a ray from whichever of its pages
    are resident, and a round asks for several pages a ray, so far fewer rounds. Pages are then entered out
    of near-to-far order, so equal distances go to the lower triangle id and boxes are culled only when
    strictly farther than the best hit: the result does not depend on which pages were resident when.
    The rays that park are listed in ``parked_ids`` (``request_count[1]`` of them: the next round's);
    ``request_count[0]`` counts the pages requested. ``visits``: [page nodes entered resident, absent pages
    met], summed once a ray a round."""
    r = ray_ids[wp.tid()]
    if status[r] == DONE:
        return
    any_hit = int(r < any_hit_rays)
    status[r] = ACTIVE
    f = make_ray_frame(origins[r], directions[r])
    ray_t_min = t_min[r]
    sp = depth[r]
    t_best = best_t[r]
    hit = best_triangle[r]
    uv = best_uv[r]
    entered = int(0)
    absent = int(0)
    deferred = int(0)
    held_refs = deferred_refs()
    held_ts = deferred_ts()
    # the walk's stack in the thread's own memory; the parked ray's copy (global) is read here and written back
    # only if it parks again: most rays of a round never touch it but for their first entry
    local_ref = wp.zeros(shape=STACK_DEPTH, dtype=int)
    local_t = wp.zeros(shape=STACK_DEPTH, dtype=float)
    for i in range(sp):
        local_ref[i] = stack_ref[r, i]
        local_t[i] = stack_t[r, i]
    while sp > 0:
        sp -= 1
        ref = local_ref[sp]
        entry = local_t[sp]
        if entry > t_best:
            continue
        if ref >= 0:  # a top node: its four children's boxes, pushed farthest first
            at = TOP_WIDTH * ref
            r0, t0 = top_child(f, top_children, top_lo, top_hi, at, ray_t_min, t_best)
            r1, t1 = top_child(f, top_children, top_lo, top_hi, at + 1, ray_t_min, t_best)
            r2, t2 = top_child(f, top_children, top_lo, top_hi, at + 2, ray_t_min, t_best)
            r3, t3 = top_child(f, top_children, top_lo, top_hi, at + 3, ray_t_min, t_best)
            # a sorting network, farthest first (a miss, -1, last: push drops it)
            r0, t0, r1, t1 = farther_first(r0, t0, r1, t1)
            r2, t2, r3, t3 = farther_first(r2, t2, r3, t3)
            r0, t0, r2, t2 = farther_first(r0, t0, r2, t2)
            r1, t1, r3, t3 = farther_first(r1, t1, r3, t3)
            r1, t1, r2, t2 = farther_first(r1, t1, r2, t2)
            sp = push(local_ref, local_t, overflow, sp, r0, t0)
            sp = push(local_ref, local_t, overflow, sp, r1, t1)
            sp = push(local_ref, local_t, overflow, sp, r2, t2)
            sp = push(local_ref, local_t, overflow, sp, r3, t3)
        else:
            code = -ref - 1
            page = code // NODES_PER_PAGE_REF
            local = code % NODES_PER_PAGE_REF
            slot = page_table[page]
            if slot < 0:  # absent: ask for it, and set it aside or park
                absent += 1
                request_page(requested, requests, request_count, demand, page)
                if deferred < defer_pages:
                    held_refs[deferred] = ref
                    held_ts[deferred] = entry
                    deferred += 1
                    continue
                sp += 1  # (the reference back on the stack)
                break
            referenced[slot] = 1
            view = page_view(arena, slot * page_words)
            # the page's subtree walked here, its view read once: the nearer child entered at once, the farther
            # pushed (a node index: nothing above ``floor`` outlives this loop), so a page costs one look-up
            floor = int(sp)
            node = int(local)
            while node >= 0:
                entered += 1
                near_node = int(-1)
                near_t = float(-1.0)
                far_node = int(-1)
                far_t = float(-1.0)
                for side in range(2):
                    lo, hi, child = page_child(arena, view, node, side)
                    if child == NO_CHILD:
                        continue
                    t_box = intersect_box(f, lo, hi, ray_t_min, t_best)
                    if t_box < 0.0:
                        continue
                    if child < 0:  # a leaf: its triangles now
                        leaf = ~child
                        first = leaf >> 4
                        count = (leaf & 15) + 1
                        for k in range(count):
                            corners = load_word_read_only(arena, view.tris_at + (first + k) * CORNER_WORDS)
                            a = page_vertex(arena, view, corners & 1023)
                            b = page_vertex(arena, view, (corners >> 10) & 1023)
                            c = page_vertex(arena, view, (corners >> 20) & 1023)
                            found, t, u, v = intersect_triangle(f, a, b, c, ray_t_min, just_above(t_best))
                            triangle = int(-1)
                            if found:  # (its id read only for a hit)
                                triangle = page_triangle_id(arena, view, first + k)
                            if found and (t < t_best or (hit >= 0 and triangle < hit)):
                                t_best = t
                                hit = triangle
                                uv = wp.vec2(u, v)
                                if any_hit != 0:  # a shadow ray: any hit will do
                                    break
                        if any_hit != 0 and hit >= 0:
                            break
                    elif side == 0:
                        near_node, near_t = child, t_box
                    else:
                        far_node, far_t = child, t_box
                if any_hit != 0 and hit >= 0:  # (its walk ends here, pages set aside too)
                    sp = 0
                    deferred = 0
                    break
                if near_t >= 0.0 and far_t >= 0.0 and far_t < near_t:
                    swap_node = near_node
                    swap_t = near_t
                    near_node, near_t = far_node, far_t
                    far_node, far_t = swap_node, swap_t
                sp = push(local_ref, local_t, overflow, sp, far_node, far_t)
                node = int(-1)
                if near_t >= 0.0 and near_t <= t_best:  # (a leaf beside it may have hit nearer)
                    node = near_node
                while node < 0 and sp > floor:  # else the page's next pushed node still in reach
                    sp -= 1
                    if local_t[sp] <= t_best:
                        node = local_ref[sp]
    if absent > 0:
        wp.atomic_add(visits, 1, absent)
    if entered > 0:
        wp.atomic_add(visits, 0, entered)
    for j in range(deferred):  # the pages set aside back on the stack, the nearest on top
        i = deferred - 1 - j
        if held_ts[i] <= t_best:
            sp = push(local_ref, local_t, overflow, sp, held_refs[i], held_ts[i])
    if sp > 0:
        status[r] = PARKED
        parked_ids[wp.atomic_add(request_count, 1, 1)] = r
        for i in range(sp):
            stack_ref[r, i] = local_ref[i]
            stack_t[r, i] = local_t[i]
    else:
        status[r] = DONE
    depth[r] = sp
    best_t[r] = t_best
    best_triangle[r] = hit
    best_uv[r] = uv


@wp.kernel
def gather_demand(pages: wp.array(dtype=int), demand: wp.array(dtype=int), out: wp.array(dtype=int)):
    out[wp.tid()] = demand[pages[wp.tid()]]


REPORT_HEADER = 5  # a round report's counts: pages requested, rays parked, page visits and faults, overflows


@wp.kernel
def report_round(requests: wp.array(dtype=int), demand: wp.array(dtype=int), request_count: wp.array(dtype=int),
                 visits: wp.array(dtype=int), overflow: wp.array(dtype=int), referenced: wp.array(dtype=int),
                 hand: int, window: int, capacity: int, report: wp.array(dtype=int)):
    """What the host needs of a round, in one block (``PagedTracer.trace``): the counts (``REPORT_HEADER``),
    the first ``capacity`` requested pages with the rays waiting on each, and the cache's referenced flags
    from its hand on (``PageCache.flag_window``)."""
    i = wp.tid()
    if i == 0:
        report[0] = request_count[0]
        report[1] = request_count[1]
        report[2] = visits[0]
        report[3] = visits[1]
        report[4] = overflow[0]
    if i < wp.min(request_count[0], capacity):
        page = requests[i]
        report[REPORT_HEADER + 2 * i] = page
        report[REPORT_HEADER + 1 + 2 * i] = demand[page]
    if i < window:
        report[REPORT_HEADER + 2 * capacity + i] = referenced[(hand + i) % referenced.shape[0]]


@wp.kernel
def clear_requests(pages: wp.array(dtype=int), requested: wp.array(dtype=int), demand: wp.array(dtype=int),
                   request_count: wp.array(dtype=int)):
    requested[pages[wp.tid()]] = 0
    demand[pages[wp.tid()]] = 0
    if wp.tid() == 0:
        request_count[0] = 0
        request_count[1] = 0


@dataclass
class PagedTraceStats:
    rounds: int = 0  # launches (1: every page it needed was resident)
    pages_requested: int = 0
    parked_rays: int = 0  # ray-rounds spent parked
    page_visits: int = 0  # page nodes the rays entered with their page resident
    page_faults: int = 0  # page nodes a ray found absent (and parked on)
    cancelled: bool = False

    @property
    def hit_rate(self) -> float:
        """Of the rays' steps into pages, the part that found the page resident."""
        return self.page_visits / max(self.page_visits + self.page_faults, 1)


class DevicePagedMesh:
    """A paged mesh's top tree on the device (always resident)."""

    def __init__(self, paged: PagedMesh, device):
        device = wp.get_device(device)
        n = max(len(paged.top_children), 1)
        children = np.full((n, TOP_WIDTH), NO_CHILD, np.int32)
        lo = np.zeros((n, TOP_WIDTH, 3), np.float32)
        hi = np.zeros((n, TOP_WIDTH, 3), np.float32)
        children[: len(paged.top_children)] = paged.top_children
        lo[: len(paged.top_children)] = paged.top_lo
        hi[: len(paged.top_children)] = paged.top_hi
        self.paged = paged
        self.top_children = wp.array(children.reshape(-1), dtype=int, device=device)
        self.top_lo = wp.array(lo.reshape(-1, 3), dtype=wp.vec3, device=device)
        self.top_hi = wp.array(hi.reshape(-1, 3), dtype=wp.vec3, device=device)
        self.root = paged.root


def most_wanted(demand: np.ndarray, count: int) -> np.ndarray:
    """Indices of the ``count`` largest demands, largest first, ties to the earlier (a stable sort's first
    ``count``, without sorting the rest: a round may ask for thousands of pages and load 35)."""
    if count >= len(demand):
        return np.argsort(-demand, kind="stable")
    keyed = -np.asarray(demand, np.int64) * len(demand) + np.arange(len(demand))  # (unique keys: ties by index)
    top = np.argpartition(keyed, count - 1)[:count]
    return top[np.argsort(keyed[top])]


class PagedTracer:
    """Closest hits through a page cache for batches of up to ``capacity`` rays (growing on demand), its
    buffers kept from batch to batch: a ray's stack, best hit so far and status, and the round's requests.

    A round crosses between host and device once each way: one read-back of the round's report (its counts,
    requests and the cache hand's flags, ``report_round``), and the upload's copies queued behind it. Its
    launches are recorded once a batch and only their changing arguments set (a launch of 27 arguments packs
    them each time, a Python cost a small cache's hundreds of rounds pay). ``profile``, a dict, collects the
    seconds of each part of a round (the device synchronized after each: for benchmarks only)."""

    def __init__(self, mesh: DevicePagedMesh, cache: PageCache):
        self.mesh, self.cache, self.device = mesh, cache, cache.device
        pages = mesh.paged.page_count
        zeros = lambda n, dtype: wp.zeros(n, dtype=dtype, device=self.device)
        self.requested, self.requests, self.request_count = zeros(pages, int), zeros(pages, int), zeros(2, int)
        self.demand, self.request_demand = zeros(pages, int), zeros(pages, int)  # rays parked on each page
        self.overflow, self.visits = zeros(1, int), zeros(2, int)
        self.report_pages = min(pages, REPORT_PAGES)
        self.window = cache.flag_window[1]
        size = REPORT_HEADER + 2 * self.report_pages + self.window
        self.report = zeros(size, int)
        self.host_report = wp.zeros(size, dtype=int, device="cpu", pinned=self.device.is_cuda)
        self.capacity = 0
        self.defer_pages = DEFER_PAGES
        self.profile: dict[str, float] | None = None
        self._clear_launch = wp.launch(clear_requests, dim=1, device=self.device, record_cmd=True,
                                       inputs=[self.requests, self.requested, self.demand, self.request_count])

    def _ensure(self, n: int) -> None:
        if n <= self.capacity:
            return
        d = self.device  # (grown to the batch, not doubled: a batch's rays cost TRACER_RAY_BYTES each)
        self.stack_ref = wp.zeros((n, STACK_DEPTH), dtype=int, device=d)
        self.stack_t = wp.zeros((n, STACK_DEPTH), dtype=float, device=d)
        self.depth = wp.zeros(n, dtype=int, device=d)
        self.best_t = wp.zeros(n, dtype=float, device=d)
        self.best_triangle = wp.zeros(n, dtype=int, device=d)
        self.best_uv = wp.zeros(n, dtype=wp.vec2, device=d)
        self.status = wp.zeros(n, dtype=int, device=d)
        self.all_rays = wp.array(np.arange(n, dtype=np.int32), dtype=int, device=d)
        self.parked = (wp.zeros(n, dtype=int, device=d), wp.zeros(n, dtype=int, device=d))  # two rounds' lists
        self.capacity = n

    @property
    def nbytes(self) -> int:
        held = [self.requested, self.requests, self.request_count, self.overflow, self.visits, self.demand,
                self.request_demand, self.report]
        if self.capacity:
            held += [self.stack_ref, self.stack_t, self.depth, self.best_t, self.best_triangle, self.best_uv,
                     self.status, self.all_rays, *self.parked]
        return sum(a.capacity for a in held)

    def _lap(self, part: str, start: float) -> float:
        """Profiling: the device's work so far and the host's since ``start`` charged to ``part``."""
        if self.profile is None:
            return start
        wp.synchronize_device(self.device)
        now = time.perf_counter()
        self.profile[part] = self.profile.get(part, 0.0) + now - start
        return now

    def trace(self, origins: wp.array, directions: wp.array, t_min: wp.array, t_max: wp.array, count: int,
              max_rounds: int = 100_000, on_upload=None, cancelled=None, any_hit_rays: int = 0) -> PagedTraceStats:
        """Closest hits of the first ``count`` rays within [t_min, t_max) each (any hit for the first
        ``any_hit_rays`` of them: shadow rays traced beside closest-hit ones), uploading pages as they ask:
        ``best_t`` (t_max where none), ``best_triangle`` (-1 where none) and ``best_uv`` (barycentrics of
        the second and third corners) hold them after. ``on_upload(pages, parked_pages)``, for tests: after
        each round's upload, the pages it loaded and the pages the parked rays wait on. ``cancelled()`` is
        asked between rounds: when it says so the loop stops and ``stats.cancelled`` is set; parked rays
        keep no state beyond the call (the cache keeps its pages, valid for the next render)."""
        stats = PagedTraceStats()
        if count == 0:
            return stats
        self._ensure(count)
        device, mesh, cache, paged = self.device, self.mesh, self.cache, self.mesh.paged
        clock = time.perf_counter() if self.profile is not None else 0.0
        wp.launch(start_rays, dim=count, device=device,
                  inputs=[mesh.root, t_max, self.stack_ref, self.stack_t, self.depth, self.best_t,
                          self.best_triangle, self.status])
        self.visits.zero_()
        self.request_count.zero_()
        round_launch = wp.launch(
            trace_round, dim=count, device=device, record_cmd=True,
            inputs=[origins, directions, t_min, mesh.top_children, mesh.top_lo, mesh.top_hi, cache.arena,
                    paged.page_words, cache.page_table, cache.referenced, self.stack_ref, self.stack_t, self.depth,
                    self.best_t, self.best_triangle, self.best_uv, self.status, self.requested, self.demand,
                    self.requests, self.request_count, self.overflow, self.visits, self.all_rays, self.parked[0],
                    int(any_hit_rays), min(max(int(self.defer_pages), 0), MAX_DEFERRED)])
        report_launch = wp.launch(
            report_round, dim=max(self.report_pages, self.window), device=device, record_cmd=True,
            inputs=[self.requests, self.demand, self.request_count, self.visits, self.overflow, cache.referenced, 0,
                    self.window, self.report_pages, self.report])
        host_report = self.host_report.numpy()
        parked = count
        while True:
            if stats.rounds:  # the next round runs the parked rays only
                round_launch.set_dim(parked)
                round_launch.set_param_by_name("ray_ids", self.parked[(stats.rounds - 1) % 2])
                round_launch.set_param_by_name("parked_ids", self.parked[stats.rounds % 2])
            round_launch.launch()
            stats.rounds += 1
            hand, _ = cache.flag_window
            report_launch.set_param_by_name("hand", hand)
            report_launch.launch()
            wp.copy(self.host_report, self.report)
            wp.synchronize_device(device)  # the round's one wait
            clock = self._lap("trace", clock)
            requests, parked = int(host_report[0]), int(host_report[1])
            if requests == 0:
                break
            if (cancelled is not None and cancelled()) or parked == 0:  # (parked 0: what it asked is not needed)
                stats.cancelled = parked > 0
                self._clear_requests(requests)
                break
            if stats.rounds >= max_rounds:
                self._clear_requests(requests)
                raise RuntimeError(f"paged tracing made no end after {max_rounds} rounds")
            if requests <= self.report_pages:
                pages = host_report[REPORT_HEADER:REPORT_HEADER + 2 * requests:2].astype(np.int64)
                demand = host_report[REPORT_HEADER + 1:REPORT_HEADER + 2 * requests:2]
            else:  # (more than a report holds: read them all)
                pages = self.requests[:requests].numpy().astype(np.int64)
                wp.launch(gather_demand, dim=requests, inputs=[self.requests, self.demand, self.request_demand],
                          device=device)
                demand = self.request_demand[:requests].numpy()
            if requests > cache.slot_count:  # more pages asked than slots: the ones most rays wait on first
                pages = pages[most_wanted(demand, cache.slot_count)]
            stats.pages_requested += requests
            stats.parked_rays += parked
            start = REPORT_HEADER + 2 * self.report_pages
            loaded = cache.upload(pages, flags=host_report[start:start + self.window])
            clock = self._lap("upload", clock)
            if on_upload is not None:
                waiting = self.status.numpy()[:count] == PARKED
                tops = self.stack_ref.numpy()[:count][waiting, self.depth.numpy()[:count][waiting] - 1]
                on_upload(pages[:loaded], np.unique((-tops - 1) // NODES_PER_PAGE_REF))
            self._clear_requests(requests)
            clock = self._lap("clear", clock)
        # (the last round's report holds the batch's visits and overflows: nothing more to read back)
        stats.page_visits, stats.page_faults, overflowed = (int(x) for x in host_report[2:5])
        if overflowed:
            self.overflow.zero_()
            raise RuntimeError(f"{overflowed} pushes overflowed the paged traversal's stack of {STACK_DEPTH}")
        return stats

    def _clear_requests(self, requests: int) -> None:
        self._clear_launch.set_dim(requests)
        self._clear_launch.launch()


def trace_paged(mesh: DevicePagedMesh, cache: PageCache, origins: wp.array, directions: wp.array,
                t_min: float = 0.0, t_max: float = 1.0e30, max_rounds: int = 100_000, on_upload=None,
                cancelled=None):
    """One batch of rays through a fresh ``PagedTracer`` (tests, benchmarks): (hit distances, triangle ids or
    -1, stats); the hits are incomplete when ``stats.cancelled``."""
    n = int(origins.shape[0])
    tracer = PagedTracer(mesh, cache)
    lo = wp.full(n, t_min, dtype=float, device=cache.device)
    hi = wp.full(n, t_max, dtype=float, device=cache.device)
    stats = tracer.trace(origins, directions, lo, hi, n, max_rounds, on_upload, cancelled)
    return tracer.best_t[:n], tracer.best_triangle[:n], stats
