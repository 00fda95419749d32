"""BVH build time against closest-hit trace speed: Lantern's builders and traversal next to Warp's own
``wp.Mesh`` (constructors lbvh and sah) with ``wp.mesh_query_ray``, and Embree on the CPU; plus the viewport's
first-pass latency after a camera move. Every figure comes with the rays' agreement with a reference (Warp's
SAH tree on the GPU, Embree where it runs), the tree's SAH cost and nodes and triangles visited per ray.

    python3 build.py bench --sections build [--gpu] [--scenes dragon,grid10m]
"""

from __future__ import annotations

import os
import statistics
import time
from pathlib import Path

import numpy as np

from native.device import describe

REPEATS = 5
EMBREE_CHUNK = 1 << 16  # rays per embreex call when tracing from a thread pool
# Builders, one row each: the mesh builders (bvh/builders.py; grid_sah with its splits) and lbvh, the top
# level's and the tests' reference.
LANTERN_BUILDERS = ("lbvh", "hlbvh2", "grid_sah")
CAMERA_WIDTH, CAMERA_HEIGHT = 1920, 1080
DIFFUSE_RAYS = 1 << 21  # about a 1080p frame's worth
SHARED = Path(os.environ.get("LANTERN_SHARED_SCENES", Path(__file__).resolve().parents[2] / "shared" / "scenes"))
SCENES = {
    "bunny": lambda: _load("stanford-bunny.obj"),
    "teapot": lambda: _load("teapot.obj"),
    "dragon200k": lambda: _load("dragon_vrip_res2.ply.gz"),
    "dragon": lambda: _load("dragon_vrip.ply.gz", "dragon_vrip_binary.ply"),
    "grid1m": lambda: _grid(708),
    "grid10m": lambda: _grid(2300),
    "grid12m": lambda: _grid(2520),  # 12.69M triangles: the size of the HLBVH paper's Power Plant (12.7M)
    "rooms": lambda: _rooms(6, 300),  # big slanted walls among small boxes: what triangle splitting is for
    "rooms100k": lambda: _rooms(20, 8000),
    "rooms12m": lambda: _rooms(100, 1_050_000),  # 12.72M triangles, the splits' row of the largest size
}


def _load(*names):
    from native.meshio import load_mesh

    for name in names:
        if (SHARED / name).exists():
            return load_mesh(SHARED / name)
    raise FileNotFoundError(f"none of {names} in {SHARED}")


def _rooms(rooms, clutter):
    from native.scene.procedural import rotated_rooms

    return rotated_rooms(rooms, clutter)


def _grid(n):
    from native.scene.procedural import displaced_grid

    return displaced_grid(n)


def timed(fn, device, repeats=REPEATS):
    """Median wall time of fn() in seconds, synchronised, after one warm-up run (compiles kernels); a
    function slower than a second is timed twice only."""
    import warp as wp

    fn()
    wp.synchronize_device(device)
    times = []
    while len(times) < (repeats if not times or times[0] <= 1.0 else 2):
        t0 = time.perf_counter()
        fn()
        wp.synchronize_device(device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def camera_rays(positions):
    """A 1080p pinhole camera looking at the broad side of the mesh's bounding box (along its thinnest
    axis, a little from the side and above, the longest axis across the frame), the frame fitted to the
    projected box: a frame mostly of background would time misses, not traversal."""
    lo, hi = positions.min(0).astype(np.float64), positions.max(0).astype(np.float64)
    center, radius = 0.5 * (lo + hi), 0.5 * np.linalg.norm(hi - lo)
    thin, middle, long = np.argsort(hi - lo)
    axes = np.eye(3)
    view = axes[thin] + 0.35 * axes[long] + 0.25 * axes[middle]  # from the eye's side towards the centre
    eye = center - 2.5 * radius * view / np.linalg.norm(view)
    forward = center - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, axes[middle])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = positions.astype(np.float64) - eye  # the frame: the vertices' projected extent, 2% margin
    px, py = rel @ right / (rel @ forward), rel @ up / (rel @ forward)
    mid_x, mid_y = 0.5 * (px.min() + px.max()), 0.5 * (py.min() + py.max())
    aspect = CAMERA_WIDTH / CAMERA_HEIGHT
    half_h = 1.02 * max(0.5 * (py.max() - py.min()), 0.5 * (px.max() - px.min()) / aspect)
    x = (np.arange(CAMERA_WIDTH) + 0.5) / CAMERA_WIDTH * 2 - 1
    y = (np.arange(CAMERA_HEIGHT) + 0.5) / CAMERA_HEIGHT * 2 - 1
    xx, yy = np.meshgrid(mid_x + x * half_h * aspect, mid_y + y * half_h)
    d = forward + xx.reshape(-1, 1) * right + yy.reshape(-1, 1) * up
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.tile(eye, (len(d), 1)).astype(np.float32), d.astype(np.float32)


def diffuse_rays(positions, triangles, o, d, t, tri, seed=7, count=DIFFUSE_RAYS):
    """``count`` one-bounce rays from the camera rays' hit points (each point in turn, so every point
    sends count / hits of them), cosine-distributed about the geometric normal: enough rays to fill the
    GPU, as a path tracer's bounce of a full frame does."""
    rng = np.random.default_rng(seed)
    hits = np.flatnonzero(tri >= 0)
    if len(hits) == 0:
        raise ValueError("the camera sees nothing of the mesh: no diffuse rays to make")
    ray = hits[np.arange(count) % len(hits)]
    p = o[ray] + t[ray, None] * d[ray]
    a, b, c = (positions[triangles[tri[ray], k]].astype(np.float64) for k in range(3))
    n = np.cross(b - a, c - a)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    n = np.where((n * d[ray]).sum(1, keepdims=True) > 0, -n, n)
    u1, u2 = rng.random(len(p)), rng.random(len(p))
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    helper = np.where(np.abs(n[:, :1]) > 0.9, [[0, 1.0, 0]], [[1.0, 0, 0]])
    tx = np.cross(helper, n)
    tx /= np.linalg.norm(tx, axis=1, keepdims=True)
    ty = np.cross(n, tx)
    w = tx * (r * np.cos(phi))[:, None] + ty * (r * np.sin(phi))[:, None] + n * np.sqrt(1 - u1)[:, None]
    scale = np.abs(p).max(1, keepdims=True)
    origin = p + n * (1e-4 * np.maximum(scale, 1e-3))
    return origin.astype(np.float32), (w / np.linalg.norm(w, axis=1, keepdims=True)).astype(np.float32)


def lantern_side(device, positions, triangles, builder):
    """Build and wide-collapse seconds, the geometry pool, the binary tree's SAH of ``builder``."""
    import warp as wp

    from native.bvh import build_triangle_bvh, sah_cost
    from native.bvh.wide import collapse_to_wide
    from native.render.geometry import GeometryPool
    from native.scene.procedural import single_mesh_scene

    pos = wp.array(positions, dtype=wp.vec3, device=device)
    tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
    build_s = timed(lambda: build_triangle_bvh(pos, tri, builder), device)
    tree = build_triangle_bvh(pos, tri, builder)
    collapse_s = timed(lambda: collapse_to_wide(tree), device)
    pool = GeometryPool(device, builder)
    pool.update(single_mesh_scene(positions, triangles))
    return build_s, collapse_s, pool, sah_cost(tree.to_host())


def hlbvh2_memory(device, positions, triangles):
    """Peak temporary and finished-tree megabytes of one HLBVH2 build, as the paper's Table 1 reports them."""
    import warp as wp

    from native.bvh import triangle_bounds
    from native.bvh.hlbvh2 import build_hlbvh2

    pos = wp.array(positions, dtype=wp.vec3, device=device)
    tri = wp.array(triangles.astype(np.int32), dtype=wp.int32, device=device)
    report = []
    build_hlbvh2(*triangle_bounds(pos, tri), report=report)
    return {"hlbvh2_peak_temp_mb": report[0].peak_temporary_bytes / 1e6, "hlbvh2_tree_mb": report[0].tree_bytes / 1e6}


def trace_lantern(device, pool, o, d):
    import warp as wp

    from native.trace.cast import cast_rays, traversal_steps

    wo = wp.array(o, dtype=wp.vec3, device=device)
    wd = wp.array(d, dtype=wp.vec3, device=device)
    seconds = timed(lambda: cast_rays(pool.geometry, wo, wd), device)
    t, inst, tri = cast_rays(pool.geometry, wo, wd)
    return seconds, t.numpy(), np.where(inst.numpy() >= 0, tri.numpy(), -1), traversal_steps(pool.geometry, wo, wd)


def warp_mesh_side(device, positions, triangles, constructor):
    import warp as wp

    pos = wp.array(positions, dtype=wp.vec3, device=device)
    idx = wp.array(triangles.astype(np.int32).reshape(-1), dtype=wp.int32, device=device)
    holder = {}

    def build():
        holder["mesh"] = wp.Mesh(points=pos, indices=idx, bvh_constructor=constructor)

    seconds = timed(build, device)
    return seconds, holder["mesh"]


def _warp_trace_kernel():
    import warp as wp

    @wp.kernel
    def warp_trace(mesh: wp.uint64, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
                   t_out: wp.array(dtype=float), f_out: wp.array(dtype=int)):
        i = wp.tid()
        q = wp.mesh_query_ray(mesh, o[i], d[i], 1.0e30)
        if q.result:
            t_out[i] = q.t
            f_out[i] = q.face
        else:
            t_out[i] = 1.0e30
            f_out[i] = -1

    return warp_trace


def trace_warp(device, mesh, o, d, kernel):
    import warp as wp

    wo = wp.array(o, dtype=wp.vec3, device=device)
    wd = wp.array(d, dtype=wp.vec3, device=device)
    t = wp.empty(len(o), dtype=float, device=device)
    f = wp.empty(len(o), dtype=int, device=device)
    launch = lambda: wp.launch(kernel, dim=len(o), inputs=[mesh.id, wo, wd, t, f], device=device)
    seconds = timed(launch, device)
    launch()
    return seconds, t.numpy(), f.numpy()


def disagreement(t, tri, ref_t, ref_tri, rel=1e-4):
    """Fraction of rays whose hit/miss differs or whose distance differs by more than rel."""
    hit, ref = tri >= 0, ref_tri >= 0
    bad = hit != ref
    both = hit & ref
    bad[both] |= np.abs(t[both] - ref_t[both]) > rel * np.abs(ref_t[both])
    return float(bad.mean())


def viewport_latency(device, positions, triangles):
    """Milliseconds from a camera move to the first finished 1-sample pass at 1280x720 (the core's API
    path the rendered viewport takes), median of REPEATS moves."""
    from native.render.renderer import Renderer
    from native.scene import Camera, Light, LightType, RenderSettings
    from native.scene.procedural import look_at, single_mesh_scene

    scene = single_mesh_scene(positions, triangles)
    lo, hi = positions.min(0), positions.max(0)
    center, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    scene.lights = [Light("sun", LightType.SUN, (3.0, 3.0, 3.0), direction=(0.3, 0.2, -1.0))]
    scene.settings = RenderSettings(1280, 720, 1, max_bounces=2)
    scene.camera = Camera(to_world=look_at(center + radius * np.array([0, -2.5, 0.8]), center))
    r = Renderer(device)
    r.update(scene)
    r.render(samples=1)
    times = []
    for k in range(REPEATS):
        angle = 0.3 * (k + 1)
        eye = center + radius * np.array([2.5 * np.sin(angle), -2.5 * np.cos(angle), 0.8])
        t0 = time.perf_counter()
        r.set_camera(Camera(to_world=look_at(eye, center)))
        r.render(samples=1)
        times.append(time.perf_counter() - t0)
    r.release()
    return 1e3 * statistics.median(times)


def embree_side(positions, triangles, ray_sets):
    """Embree (embreex) build and closest-hit traces; rays are cast in chunks from a pool of one thread per
    CPU core (embreex casts one chunk per call on the calling thread)."""
    from concurrent.futures import ThreadPoolExecutor

    from embreex import rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh

    t0 = time.perf_counter()
    scene = rtcs.EmbreeScene()
    TriangleMesh(scene, positions, triangles.astype(np.int32))
    scene.run(ray_sets["camera"][0][:1], ray_sets["camera"][1][:1])  # Embree builds lazily on first query
    build = time.perf_counter() - t0
    out = {"build_s": build, "threads": os.cpu_count() or 1}
    with ThreadPoolExecutor(out["threads"]) as pool:
        for name, (o, d) in ray_sets.items():
            chunks = [slice(a, a + EMBREE_CHUNK) for a in range(0, len(o), EMBREE_CHUNK)]
            t0 = time.perf_counter()
            parts = list(pool.map(lambda c: scene.run(o[c], d[c], output=1), chunks))
            seconds = time.perf_counter() - t0
            geom = np.concatenate([p["geomID"] for p in parts])
            prim = np.concatenate([p["primID"] for p in parts])
            tfar = np.concatenate([p["tfar"] for p in parts])
            tri = np.where(geom != -1, prim, -1)
            out[name] = (seconds, np.where(tri >= 0, tfar, 1e30), tri)
    return out


def bench_scene(name, device, with_embree):
    positions, triangles = SCENES[name]()
    row = {"scene": name, "triangles": int(len(triangles)), "device": describe(device)}
    o, d = camera_rays(positions)
    ours, ray_sets = {}, None
    kernel = _warp_trace_kernel()
    for builder in LANTERN_BUILDERS:
        build_s, collapse_s, pool, sah = lantern_side(device, positions, triangles, builder)
        row[f"lantern_{builder}_build_ms"], row[f"lantern_{builder}_sah"] = 1e3 * build_s, sah
        row[f"lantern_{builder}_wide_collapse_ms"] = 1e3 * collapse_s
        if builder == "hlbvh2":
            row.update(hlbvh2_memory(device, positions, triangles))
        cam = trace_lantern(device, pool, o, d)
        if ray_sets is None:
            ray_sets = {"camera": (o, d), "diffuse": diffuse_rays(positions, triangles, o, d, cam[1], cam[2])}
            row["camera_hit_fraction"] = float((cam[2] >= 0).mean())
            row["diffuse_rays"] = len(ray_sets["diffuse"][0])
        ours[builder] = {"camera": cam, "diffuse": trace_lantern(device, pool, *ray_sets["diffuse"])}
        pool.release()
    reference = None
    for constructor in ("lbvh", "sah"):
        seconds, mesh = warp_mesh_side(device, positions, triangles, constructor)
        row[f"warp_{constructor}_build_ms"] = 1e3 * seconds
        for rays, (ro, rd) in ray_sets.items():
            s, t, f = trace_warp(device, mesh, ro, rd, kernel)
            row[f"warp_{constructor}_{rays}_mrays"] = len(ro) / s / 1e6
            if constructor == "sah":
                reference = reference or {}
                reference[rays] = (t, f)
    if with_embree:
        emb = embree_side(positions, triangles, ray_sets)
        row["embree_build_ms"] = 1e3 * emb["build_s"]
        row["embree_threads"] = emb["threads"]
        for rays in ray_sets:
            row[f"embree_{rays}_mrays"] = len(ray_sets[rays][0]) / emb[rays][0] / 1e6
            reference[rays] = emb[rays][1:]
    for builder, results in ours.items():
        for rays, (s, t, tri, (nodes, tris)) in results.items():
            row[f"lantern_{builder}_{rays}_mrays"] = len(ray_sets[rays][0]) / s / 1e6
            row[f"lantern_{builder}_{rays}_nodes_per_ray"] = nodes
            row[f"lantern_{builder}_{rays}_triangles_per_ray"] = tris
            row[f"lantern_{builder}_{rays}_disagree"] = disagreement(t, tri, *reference[rays])
            row[f"{rays}_rays"] = int(len(ray_sets[rays][0]))
    row["reference"] = "embree" if with_embree else "warp sah"
    if name in os.environ.get("LANTERN_VIEWPORT_SCENES", "grid1m,dragon").split(","):
        row["viewport_first_pass_ms"] = viewport_latency(device, positions, triangles)
    return row


def print_build_vs_trace(rows):
    """The issue's table: per scene and builder, build time against closest-hit trace speed."""
    print("\nscene | triangles | builder | build ms | SAH | camera Mrays/s | diffuse Mrays/s | diffuse nodes / "
          "triangles per ray | rays disagreeing with the reference")
    for r in rows:
        lead = f"{r['scene']} | {r['triangles']:,}"
        for b in LANTERN_BUILDERS:
            if f"lantern_{b}_build_ms" not in r:
                continue
            p = f"lantern_{b}_"
            disagree = max(r.get(p + "camera_disagree", 0.0), r.get(p + "diffuse_disagree", 0.0))
            print(f"{lead} | {b} | {r[p + 'build_ms']:.2f} | {r[p + 'sah']:.1f} | {r[p + 'camera_mrays']:.4g} | "
                  f"{r[p + 'diffuse_mrays']:.4g} | {r[p + 'diffuse_nodes_per_ray']:.1f} / "
                  f"{r[p + 'diffuse_triangles_per_ray']:.2f} | {disagree:.1e}")
        for c in ("lbvh", "sah"):
            if f"warp_{c}_build_ms" in r:
                print(f"{lead} | warp wp.Mesh {c} | {r[f'warp_{c}_build_ms']:.2f} | - | "
                      f"{r[f'warp_{c}_camera_mrays']:.4g} | {r[f'warp_{c}_diffuse_mrays']:.4g} | - | -")
        if "embree_build_ms" in r:
            print(f"{lead} | embree ({r['embree_threads']} CPU threads) | {r['embree_build_ms']:.0f} | - | "
                  f"{r['embree_camera_mrays']:.4g} | {r['embree_diffuse_mrays']:.4g} | - | reference")

    for r in rows:
        extras = [f"{k} {r[k]:.1f}" for k in ("hlbvh2_peak_temp_mb", "hlbvh2_tree_mb", "viewport_first_pass_ms")
                  if k in r]
        if extras:
            print(f"{r['scene']}: " + ", ".join(extras))
