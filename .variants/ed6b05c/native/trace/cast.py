"""Batch ray casts through a SceneGeometry: the query tests and benchmarks compare with Embree and Warp."""

from __future__ import annotations

import numpy as np
import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from .traverse import STACK_SIZE, SceneGeometry, trace_function

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)


# Cast launches are persistent: a fixed number of threads walk the rays grid-stride, so each thread sets
# up its traversal stack once for several rays. Enough threads to fill every SM whatever the occupancy.
CAST_THREADS_PER_SM = 2048
CAST_BLOCK_DIM = 128


def capped_cast_kernel(max_registers: int):
    """The cast kernel compiled with at most ``max_registers`` registers per thread (CUDA; 0: no cap): more
    resident warps to hide incoherent rays' memory latency, at the price of spills."""
    trace_ray = trace_function()

    def cast_capped(geo: SceneGeometry, origins: wp.array(dtype=wp.vec3), directions: wp.array(dtype=wp.vec3),
                    t_min: float, t_max: float, any_hit: int, threads: int, t_out: wp.array(dtype=float),
                    instance_out: wp.array(dtype=int), triangle_out: wp.array(dtype=int)):
        stack = wp.zeros(shape=STACK_SIZE, dtype=int)
        for i in range(wp.tid(), origins.shape[0], threads):
            hit = trace_ray(geo, origins[i], directions[i], t_min, t_max, any_hit != 0, stack)
            t_out[i] = hit.t
            instance_out[i] = hit.instance
            triangle_out[i] = hit.triangle

    return wp.kernel(cast_capped, cuda_max_registers=max_registers if max_registers > 0 else None,
                     module="unique", enable_backward=False)


# 64 registers (80 uncapped): on the dragon (H100, BENCHMARKS.md) diffuse 988 vs 804 Mrays/s and camera 2328
# vs 2070, persistent 128-thread blocks both.
CAST_MAX_REGISTERS = 64
cast_rays_kernel = capped_cast_kernel(CAST_MAX_REGISTERS)


def cast_threads(n: int, device) -> int:
    """Threads of a persistent cast launch over n rays (the CPU backend runs threads one by one: n)."""
    if device.is_cpu:
        return max(n, 1)
    return max(1, min(n, device.sm_count * CAST_THREADS_PER_SM))


def make_count_kernel():
    trace_ray_counting = trace_function(counting=True)

    def count_traversal_steps(geo: SceneGeometry, origins: wp.array(dtype=wp.vec3),
                              directions: wp.array(dtype=wp.vec3), t_min: float, t_max: float, any_hit: int,
                              nodes_out: wp.array(dtype=int), triangles_out: wp.array(dtype=int)):
        i = wp.tid()
        stack = wp.zeros(shape=STACK_SIZE, dtype=int)
        hit = trace_ray_counting(geo, origins[i], directions[i], t_min, t_max, any_hit != 0, stack)
        nodes_out[i] = hit.nodes_visited
        triangles_out[i] = hit.triangles_tested

    return wp.kernel(count_traversal_steps, module="unique", enable_backward=False)


count_traversal_kernel = make_count_kernel()


def cast_rays(geo: SceneGeometry, origins: wp.array, directions: wp.array, t_min: float = 0.0,
              t_max: float = 1.0e30, any_hit: bool = False) -> tuple[wp.array, wp.array, wp.array]:
    """(t, instance, triangle) per ray on the rays' device; instance is -1 for a miss."""
    n = int(origins.shape[0])
    device = origins.device
    t = wp.empty(n, dtype=float, device=device)
    inst = wp.empty(n, dtype=int, device=device)
    tri = wp.empty(n, dtype=int, device=device)
    threads = cast_threads(n, device)
    wp.launch(cast_rays_kernel, dim=threads, block_dim=CAST_BLOCK_DIM, device=device,
              inputs=[geo, origins, directions, t_min, t_max, int(any_hit), threads, t, inst, tri])
    return t, inst, tri


def traversal_steps(geo: SceneGeometry, origins: wp.array, directions: wp.array, t_min: float = 0.0,
                    t_max: float = 1.0e30, any_hit: bool = False) -> tuple[float, float]:
    """Mean internal nodes visited and triangles tested per ray, by the same traversal ``cast_rays`` runs."""
    n = int(origins.shape[0])
    device = origins.device
    nodes = wp.empty(n, dtype=int, device=device)
    triangles = wp.empty(n, dtype=int, device=device)
    wp.launch(count_traversal_kernel, dim=n, device=device,
              inputs=[geo, origins, directions, t_min, t_max, int(any_hit), nodes, triangles])
    return float(nodes.numpy().mean()), float(triangles.numpy().mean())


def cast_rays_numpy(geo: SceneGeometry, origins: np.ndarray, directions: np.ndarray, device, **kw):
    """``cast_rays`` on numpy rays (keywords as ``cast_rays``'s), numpy results."""
    o = wp.array(origins.astype(np.float32), dtype=wp.vec3, device=device)
    d = wp.array(directions.astype(np.float32), dtype=wp.vec3, device=device)
    t, inst, tri = cast_rays(geo, o, d, **kw)
    return t.numpy(), inst.numpy(), tri.numpy()
