"""Camera rays in Blender's conventions (``scene.camera.screen_window`` sets the window) with the pixel's ray
cone, and the kernel for a scene that has no geometry under an environment map."""

from __future__ import annotations

import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..texture.device_textures import TextureWork, Textures, for_work, requeue, work_missed
from .sampling import hash_pixel, next_pair, sample_filter, sampler_init
from .world import World, world_radiance

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)


@wp.struct
class CameraParams:
    to_world: wp.mat44  # rotation orthonormal
    half_x: float
    half_y: float
    center_x: float
    center_y: float
    orthographic: int
    clip_start: float
    clip_end: float
    pixel_spread: float  # the angle a pixel subtends (perspective), the ray cone's spread
    pixel_width: float  # a pixel's width in world units (orthographic), the ray cone's starting width


@wp.func
def camera_ray(cam: CameraParams, u: float, v: float):
    """World origin, unit direction and the clipping range along it for screen point (u, v) in [-1, 1]."""
    x = cam.center_x + u * cam.half_x
    y = cam.center_y + v * cam.half_y
    if cam.orthographic != 0:
        o = wp.transform_point(cam.to_world, wp.vec3(x, y, 0.0))
        d = wp.transform_vector(cam.to_world, wp.vec3(0.0, 0.0, -1.0))
        return o, wp.normalize(d), cam.clip_start, cam.clip_end
    d_cam = wp.vec3(x, y, -1.0)
    scale = wp.length(d_cam)
    o = wp.transform_point(cam.to_world, wp.vec3(0.0))
    d = wp.transform_vector(cam.to_world, d_cam / scale)
    return o, wp.normalize(d), cam.clip_start * scale, cam.clip_end * scale


@wp.kernel
def trace_background(world: World, textures: Textures, cam: CameraParams, filter_table: wp.array(dtype=float),
                     width: int, height: int, sample_start: int, samples: int, seed: int,
                     film: wp.array(dtype=wp.vec3), pixels: wp.array(dtype=int), waits: TextureWork):
    """A scene without geometry under an environment map: each camera ray of ``pixels`` sees the map; a
    pixel whose texels were not all resident adds nothing and is queued in ``retry`` (device_textures)."""
    pixel = pixels[wp.tid()]
    t = for_work(textures, waits, wp.tid(), pixel)
    px = pixel % width
    py = pixel // width
    pixel_seed = hash_pixel(seed, pixel)
    total = wp.vec3(0.0)
    for s in range(samples):
        state = sampler_init(pixel_seed, sample_start + s)
        u_x, u_y, state = next_pair(state)
        fx = sample_filter(filter_table, u_x)
        fy = sample_filter(filter_table, u_y)
        o, d, t0, t1 = camera_ray(cam, 2.0 * (float(px) + 0.5 + fx) / float(width) - 1.0,
                                  2.0 * (float(py) + 0.5 + fy) / float(height) - 1.0)
        total += world_radiance(world, t, d)
    if work_missed(t):
        requeue(waits, pixel)
        return
    film[pixel] = film[pixel] + total
