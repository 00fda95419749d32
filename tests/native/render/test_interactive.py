"""The interactive renderer behind the viewport (render/interactive.py): submitting returns at once whatever the
worker is doing; the image refines coarse to fine and ends as the plain renderer's (to float rounding); storms of
resizes and camera moves fold into few restarts and leave memory where one render leaves it; a bad scene is a
message, not a dead worker; closing stops a render in progress."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from native.render.interactive import InteractiveRender, pixel_sizes
from native.render.renderer import Renderer
from native.scene import MeshArrays
from native.scene.procedural import cornell_box, displaced_grid, look_at
from tests.conftest import devices


def scene(width=48, height=32, samples=4):
    return cornell_box(width, height, samples)


def moved_camera(base, dx: float):
    eye = np.asarray(base.camera.to_world)[:3, 3] + np.array([dx, 0.0, 0.0])
    return dataclasses.replace(base.camera, to_world=look_at(eye, (0.0, 0.0, 1.0)))


def test_pixel_sizes_halve_from_the_start_resolution_to_one():
    assert pixel_sizes(1920, 1080) == [32, 16, 8, 4, 2, 1]
    assert pixel_sizes(64, 40) == [1]
    assert pixel_sizes(65, 10) == [2, 1]


@pytest.mark.parametrize("device", devices())
def test_the_refined_image_is_the_plain_renderers_after_coarse_passes(device):
    base = scene()
    plain = Renderer(device)
    plain.update(base)
    plain.render()
    sizes = []
    live = InteractiveRender(Renderer(device), start_resolution=12,
                             on_frame=lambda: sizes.append(live.latest().pixel_size))
    try:
        live.submit(scene=base, camera=base.camera, size=(48, 32), samples=4)
        assert live.wait() and not live.take_errors()
        frame = live.latest()
        assert frame.pixel_size == 1 and frame.samples == 4 and frame.pixels.shape == (32, 48, 4)
        # (the same samples, grouped into other passes: float sums in another order)
        assert np.allclose(frame.pixels, plain.image(), rtol=1e-5, atol=1e-6)
        assert sizes[:3] == [4, 2, 1] and set(sizes[3:]) == {1}  # coarse first, then every full pass
    finally:
        live.close()
        live.renderer.release()
        plain.release()


def test_submit_returns_at_once_while_the_worker_builds_and_renders():
    p, t = displaced_grid(400, seed=1)  # 320K triangles: the worker's tree build takes a while on this CPU
    big = scene(64, 64, 64)
    big = big.replace(meshes=list(big.meshes) + [MeshArrays("terrain", p.astype(np.float32) * 0.01, t,
                                                               np.zeros(len(t), np.int32))],
                      instance_mesh=np.append(big.instance_mesh, len(big.meshes)).astype(np.int32),
                      instance_to_world=np.concatenate([big.instance_to_world, np.eye(4, dtype=np.float32)[None, :3]]))
    live = InteractiveRender(Renderer("cpu"))
    try:
        worst = 0.0
        for i in range(50):
            t0 = time.perf_counter()
            live.submit(scene=big if i in (0, 25) else None, camera=moved_camera(big, 0.01 * i), size=(64, 64),
                        samples=64)
            worst = max(worst, time.perf_counter() - t0)
            time.sleep(0.002)
        assert worst < 0.005, f"submit took {worst * 1e3:.2f} ms"
        assert live.restarts < 50  # the submissions that arrived while it built were folded into one
        assert live.wait(120) and not live.take_errors()
        assert live.latest().generation == 50
    finally:
        live.close()
        live.renderer.release()


def device_memory_in_use(device) -> int:
    """Bytes Warp's CUDA memory pool holds now (0 on the CPU, where Renderer.device_bytes says it)."""
    import gc

    import warp as wp

    gc.collect()
    return int(wp.get_mempool_used_mem_current(device)) if wp.get_device(device).is_cuda else 0


@pytest.mark.parametrize("device", devices())
def test_a_resize_and_camera_storm_ends_at_one_renders_memory(device):
    base = scene(32, 32, 2)
    before = device_memory_in_use(device)
    live = InteractiveRender(Renderer(device))
    try:
        live.submit(scene=base, camera=base.camera, size=(32, 32), samples=2)
        assert live.wait()
        calm = live.renderer.device_bytes
        rng = np.random.default_rng(7)
        for i in range(300):
            w, h = (int(x) for x in rng.integers(8, 160, 2))
            live.submit(camera=moved_camera(base, float(rng.uniform(-0.5, 0.5))), size=(w, h))
        live.submit(camera=base.camera, size=(32, 32))
        assert live.wait() and not live.take_errors()
        assert live.restarts < 300
        frame = live.latest()
        assert frame.pixels.shape == (32, 32, 4) and frame.generation == 302
        assert live.renderer.device_bytes <= calm + 160 * 160 * 16 * 4  # a pass's wave buffers may stay grown
    finally:
        live.close()
        live.renderer.release()
    assert live.renderer.device_bytes == 0
    del live
    assert device_memory_in_use(device) <= before  # (on a GPU: the pool holds no more than before the storm)


def test_a_bad_scene_is_a_message_naming_the_mesh_and_the_next_one_renders():
    base = scene(16, 16, 1)
    bad_positions = base.meshes[0].positions.copy()
    bad_positions[0, 1] = np.nan
    bad = base.replace(meshes=[dataclasses.replace(base.meshes[0], positions=bad_positions)] + list(base.meshes[1:]))
    live = InteractiveRender(Renderer("cpu"))
    try:
        live.submit(scene=bad, camera=base.camera, size=(16, 16), samples=1)
        assert live.wait()
        errors = live.take_errors()
        assert len(errors) == 1 and base.meshes[0].key in errors[0] and live.latest() is None
        live.submit(scene=base)
        assert live.wait() and not live.take_errors() and live.latest().samples == 1
    finally:
        live.close()
        live.renderer.release()


def test_close_stops_a_long_render_promptly():
    base = scene(96, 96, 1 << 20)
    live = InteractiveRender(Renderer("cpu"))
    live.submit(scene=base, camera=base.camera, size=(96, 96), samples=1 << 20)
    deadline = time.perf_counter() + 60
    while (live.latest() is None or live.latest().pixel_size > 1) and time.perf_counter() < deadline:
        time.sleep(0.01)
    t0 = time.perf_counter()
    live.close()
    assert time.perf_counter() - t0 < 2.0
    assert live.latest().samples < 1 << 20
    live.submit(size=(8, 8))  # after close: ignored, no thread to wake
    live.renderer.release()


def test_a_replaced_frame_passes_its_changes_on():
    from native.render.interactive import carried_changes
    from native.scene import ChangeKind

    base = scene(8, 8, 1)
    keys = [m.key for m in base.meshes]
    older = base.replace(meshes=[dataclasses.replace(m, change=kind) for m, kind in
                                 zip(base.meshes, [ChangeKind.POSITIONS, ChangeKind.ADDED] +
                                     [ChangeKind.UNCHANGED] * (len(keys) - 2))])
    newer = base.replace(meshes=[dataclasses.replace(m, change=kind) for m, kind in
                                 zip(base.meshes, [ChangeKind.UNCHANGED, ChangeKind.POSITIONS, ChangeKind.SHADING] +
                                     [ChangeKind.UNCHANGED] * (len(keys) - 3))])
    merged = [m.change for m in carried_changes(older, newer).meshes]
    assert merged[:3] == [ChangeKind.POSITIONS, ChangeKind.ADDED, ChangeKind.SHADING]
    assert all(c == ChangeKind.UNCHANGED for c in merged[3:])


def test_closing_stops_a_paged_layer_build_between_its_stages(monkeypatch):
    """A scene that pages takes minutes to cut into pages at 100M triangles: closing the viewport stops the
    worker at the build's next stage (errors.Cancelled, no message), not at its end, and keeps nothing."""
    import native.render.paged_layer as paged_layer
    from tests.native.render.test_paged_render import MIN_CACHE_PAGES, slots_budget_mb, terrain_scene

    stages = []
    real = paged_layer.build_pages

    def slow_build(*args, on_step, **kw):  # a build whose stages each take a second
        def step(what):
            stages.append(what)
            time.sleep(1.0)
            on_step(what)
        return real(*args, on_step=step, **kw)

    monkeypatch.setattr(paged_layer, "build_pages", slow_build)
    live = InteractiveRender(Renderer("cpu"))
    live.renderer.page_bytes = 4096
    try:
        base = terrain_scene(slots_budget_mb(MIN_CACHE_PAGES), size=24)
        live.submit(scene=base, camera=base.camera, size=(24, 24), samples=2)
        deadline = time.perf_counter() + 60.0
        while not stages and time.perf_counter() < deadline:
            time.sleep(0.01)
        assert stages, "the worker never began paging"
        t0 = time.perf_counter()
        live.close()
        assert time.perf_counter() - t0 < 2.5 and len(stages) < 4  # (four stages: at least four seconds)
        assert not live._thread.is_alive() and not live.take_errors()
        assert live.renderer.layer is None and live.renderer.device_bytes == 0
    finally:
        live.close()
        live.renderer.release()
