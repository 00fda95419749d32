"""Rendering through the GPU cache (render/paged_layer.py): a budget below the scene's trees pages its largest
static mesh, and the image is the fully resident render's, bit for bit with float pages and within a stated
relMSE with quantized ones (the renderer's), however few page slots the cache has;
the layer and its pages live across unchanged frames; a cancelled render leaves no parked rays or requests;
a budget that cannot hold what must stay resident is a clear error."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from native.errors import BudgetError
from native.ooc.pages import ID_IMPLICIT
from native.render.paged_layer import MIN_CACHE_PAGES, minimum_cache_bytes, tree_bytes
from native.render.renderer import Renderer
from native.scene import ChangeKind, MeshArrays
from native.scene.procedural import cornell_box, displaced_grid, material_box
from tests.conftest import devices

PAGE_BYTES = 4096  # small pages: many of them on the test's terrain


def terrain_scene(budget_mb: float, samples: int = 2, size: int = 32, transforms=None, base=material_box):
    """The material box (glass, cut-out, metal, area light) with a displaced terrain of 24K triangles in it:
    the one mesh large enough to page. ``transforms``: the terrain's instances (default one, identity);
    ``base``: the scene around it (the Cornell box: every surface opaque, shadow rays any-hit)."""
    scene = base(size, size, samples)
    p, t = displaced_grid(110, seed=3)
    p = ((p - p.mean(0)) / np.ptp(p, 0).max() * 1.2 + np.array([0.0, 0.3, 0.8])).astype(np.float32)
    # per-triangle materials in bands of the mesh's order and smooth corner normals: the renumbered copy the
    # renderer reads (the layer's page order) must carry them with its triangles, or the image changes
    face = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    normals = np.zeros_like(p)
    for corner in range(3):
        np.add.at(normals, t[:, corner], face)
    normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True))[t].astype(np.float32)
    terrain = MeshArrays("terrain", p, t, ((np.arange(len(t)) // 97) % 3).astype(np.int32), corner_normals=normals)
    if transforms is None:
        transforms = [np.eye(4, dtype=np.float32)[:3]]
    n = len(scene.meshes)
    scene = scene.replace(meshes=list(scene.meshes) + [terrain],
                          instance_to_world=np.concatenate([scene.instance_to_world, np.asarray(transforms,
                                                                                                np.float32)]),
                          instance_mesh=np.concatenate([scene.instance_mesh, [n] * len(transforms)]).astype(np.int32))
    scene.settings = dataclasses.replace(scene.settings, gpu_cache_budget_mb=budget_mb)
    return scene


def render(device, scene, quantize: bool = True, **kw):
    r = Renderer(device)
    r.page_bytes = PAGE_BYTES
    r.quantize_pages = quantize
    stats = r.update(scene)
    r.render(**kw)
    return r, stats, r.image()


def every_page_budget_mb(base=material_box) -> float:
    """Just below the scene's trees: the terrain is paged, and its cache holds every page (the pages are
    smaller than the resident tree they replace)."""
    return (sum(tree_bytes(m.triangle_count) for m in terrain_scene(0.0, base=base).meshes) - 1) / 2**20


def slots_budget_mb(pages: int, base=material_box) -> float:
    """A budget that pages the terrain and leaves its cache about ``pages`` slots (at least the minimum)."""
    scene = terrain_scene(0.0, base=base)
    others = sum(tree_bytes(m.triangle_count) for m in scene.meshes if m.key != "terrain")
    top = minimum_cache_bytes(scene.meshes[-1].triangle_count, PAGE_BYTES) - MIN_CACHE_PAGES * PAGE_BYTES
    return (others + top + max(pages, MIN_CACHE_PAGES) * PAGE_BYTES) / 2**20


# Quantized pages against the resident render (relMSE, Cycles' weighting): their triangles are the snapped ones,
# within half a grid step (about 1e-6 of the terrain's size) of the float ones. Measured at 32x32 x 2 samples:
# 1.1e-6 (transparent) and 1e-8 (opaque) at 64x64 x 16; the Monte Carlo noise of these images is above 1e-2.
QUANTIZED_NOISE_SHARE = 0.01  # quantized pages' relMSE to the resident image, at most this share of the noise's


def relmse(a, b) -> float:
    a, b = a[..., :3].astype(np.float64), b[..., :3].astype(np.float64)
    return float(np.mean((a - b) ** 2 / (b ** 2 + 1e-2)))


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("base", [material_box, cornell_box], ids=["transparent", "opaque"])
@pytest.mark.parametrize("quantize", [False, True], ids=["float", "quantized"])
def test_a_handful_of_page_slots_renders_the_resident_image(device, base, quantize):
    """Float pages: the resident image bit for bit; quantized pages: within QUANTIZED_NOISE_SHARE of the noise (the
    resident image's relMSE to the same render with the next seed). Either way few slots render what every slot
    renders, bit for bit (the same hits, the same paths)."""
    no_paging = 0.0 if device == "cpu" else 1.0e6
    r, _, resident = render(device, terrain_scene(no_paging, base=base))
    assert r.layer is None
    r.release()
    images, lines = [], []
    for budget in (slots_budget_mb(MIN_CACHE_PAGES, base), every_page_budget_mb(base)):
        r, stats, image = render(device, terrain_scene(budget, base=base), quantize=quantize)
        assert r.layer.paged.quantized == quantize
        assert (r.layer.paged.pages[:, 7] == ID_IMPLICIT).mean() > 0.9  # (one instance: renumbered, no ids)
        assert stats.paged == ["terrain"] and r.layer is not None
        assert (r.layer.cache.slot_count < r.layer.paged.page_count / 2) == (not images)  # (23 of 66 quantized)
        paging = r.last_paging
        assert paging.pages == r.layer.paged.page_count and 0.0 < paging.hit_rate <= 1.0
        lines.append(paging.line())
        images.append(image)
        r.release()
    assert np.array_equal(images[0], images[1])  # few slots or all: the same hits, the same paths
    if quantize:
        scene = terrain_scene(no_paging, base=base)
        scene.settings = dataclasses.replace(scene.settings, seed=scene.settings.seed + 1)
        r, _, other_seed = render(device, scene)
        r.release()
        noise = relmse(other_seed, resident)
        assert 0.0 < relmse(images[0], resident) < QUANTIZED_NOISE_SHARE * noise, (relmse(images[0], resident), noise)
    else:
        assert np.array_equal(images[0], resident)  # (one identity instance: world space is object space)
    assert "pages resident" in lines[0] and "hit rate" in lines[0]


@pytest.mark.parametrize("device", devices())
def test_paged_instances_are_named_as_resident_ones(device):
    """Two transformed instances of the paged terrain: their hits map back to the right instance and
    triangle (the image matches the resident render up to float rounding of the baked transforms)."""
    a = np.eye(4, dtype=np.float32)[:3].copy()
    b = np.array([[0.0, -1.0, 0.0, 0.2], [1.0, 0.0, 0.0, 0.1], [0.0, 0.0, 1.0, 0.5]], np.float32)
    r, _, resident = render(device, terrain_scene(0.0 if device == "cpu" else 1.0e6, samples=8, transforms=[a, b]))
    r.release()
    r, stats, paged = render(device, terrain_scene(slots_budget_mb(MIN_CACHE_PAGES), samples=8, transforms=[a, b]))
    assert stats.paged == ["terrain"] and r.layer.instance_count == 2
    assert not (r.layer.paged.pages[:, 7] == ID_IMPLICIT).any()  # (two instances: the mesh's own order)
    r.release()
    rel = np.abs(paged[..., :3] - resident[..., :3]).mean() / resident[..., :3].mean()
    assert rel < 0.02, rel


@pytest.mark.parametrize("device", devices())
def test_the_layer_and_its_pages_stay_across_unchanged_frames(device):
    scene = terrain_scene(every_page_budget_mb())
    r, _, first = render(device, scene)
    layer, uploaded = r.layer, r.last_paging.pages_uploaded
    assert uploaded > 0
    for m in scene.meshes:
        m.change = ChangeKind.UNCHANGED
    r.update(scene)
    r.render()
    assert r.layer is layer and r.last_paging.pages_uploaded == 0  # every page it needs is still resident
    assert r.last_paging.resident_fraction > 0
    assert np.array_equal(r.image(), first)
    r.release()


def test_paths_regenerated_within_a_pass_trace_their_camera_rays_through_the_layer():
    """A pass of two samples a pixel starts each pixel's second sample in its path slot (finish regenerates it):
    that camera ray is traced through the layer on its own, after the merged shadow and path trace, and the image
    is the resident one bit for bit (float pages)."""
    r, _, resident = render("cpu", terrain_scene(0.0, samples=4, base=cornell_box))
    r.release()
    r, _, paged = render("cpu", terrain_scene(slots_budget_mb(MIN_CACHE_PAGES, cornell_box), samples=4,
                                              base=cornell_box), quantize=False)
    assert r.layer is not None and r.layer.streaming
    r.release()
    assert np.array_equal(paged, resident)


def test_a_streaming_pass_is_one_launch_on_every_cpu_worker_count():
    """While a cache streams, a pass is one launch (each launch would stream its own pages again), however many
    CPU workers the renderer keeps: the waves were once sized for all of them, so two workers made two launches."""
    for workers in (1, 2):
        r = Renderer("cpu", cpu_threads=workers)
        r.page_bytes = PAGE_BYTES
        r.update(terrain_scene(slots_budget_mb(MIN_CACHE_PAGES), samples=1))
        assert r.layer.streaming
        report = r.render()
        assert report.launches == 1, (workers, report.launches)
        r.release()


def test_a_kept_layer_takes_budgets_down_to_its_real_top_tree_and_the_least_cache():
    """Before the pages exist the cache's floor is an estimate (conservative: its top tree is 2-3 times the real
    one); once a layer is built, a budget down to its real top tree and MIN_CACHE_PAGES slots keeps it, and
    one byte less pages more meshes."""
    scene = terrain_scene(every_page_budget_mb())
    r, _, _ = render("cpu", scene)
    layer = r.layer
    others = sum(tree_bytes(m.triangle_count) for m in scene.meshes if m.key != "terrain")
    least = others + layer.paged.top_bytes + MIN_CACHE_PAGES * PAGE_BYTES
    assert least < others + minimum_cache_bytes(layer.triangle_count, PAGE_BYTES)  # (below the estimate)
    for m in scene.meshes:
        m.change = ChangeKind.UNCHANGED
    scene.settings = dataclasses.replace(scene.settings, gpu_cache_budget_mb=least / 2**20)
    r.update(scene)
    r.render()
    assert r.layer is layer and r.layer.cache.slot_count == MIN_CACHE_PAGES
    scene.settings = dataclasses.replace(scene.settings, gpu_cache_budget_mb=(least - 1) / 2**20)
    r.update(scene)  # (one byte less: the terrain's layer no longer fits beside the other trees; more are paged)
    assert r.layer is not layer and "terrain" in r.layer.keys and len(r.layer.keys) > 1
    r.release()


@pytest.mark.parametrize("device", devices())
def test_a_moved_paged_instance_renders_its_new_page_order(device):
    """The terrain's one instance moves while the mesh stays: the layer is built again, its new tree orders the
    triangles anew, and the geometry the renderer shades from follows (the image is a fresh render's)."""
    turned = np.array([[0.0, -1.0, 0.0, 0.1], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]], np.float32)
    budget = slots_budget_mb(MIN_CACHE_PAGES)
    r, _, _ = render(device, terrain_scene(budget))
    first = r.layer
    scene = terrain_scene(budget, transforms=[turned])
    for m in scene.meshes:
        m.change = ChangeKind.UNCHANGED
    r.update(scene)
    assert r.layer is not first
    r.render()
    moved = r.image()
    r.release()
    _, _, fresh = render(device, terrain_scene(budget, transforms=[turned]))
    assert np.array_equal(moved, fresh)


@pytest.mark.parametrize("device", devices())
def test_a_cancelled_render_leaves_no_parked_rays_or_requests(device):
    r = Renderer(device)
    r.page_bytes = PAGE_BYTES
    r.update(terrain_scene(slots_budget_mb(MIN_CACHE_PAGES)))
    asked = iter(range(1000))
    report = r.render(should_stop=lambda: next(asked) >= 2)
    assert report.cancelled
    tracer = r.layer.tracer
    assert int(tracer.request_count.numpy()[0]) == 0 and not tracer.requested.numpy().any()
    r.set_camera(r.scene.camera)
    r.render()  # the same renderer renders on, from a clean film
    again = r.image()
    r.release()
    _, _, fresh = render(device, terrain_scene(slots_budget_mb(MIN_CACHE_PAGES)))
    assert np.array_equal(again, fresh)


@pytest.mark.parametrize("reported, stopped_at", [("building the tree", "reading the tree"),
                                                   ("packing the pages", "writing the pages")])
def test_paging_reports_its_stages_and_a_cancel_between_them_keeps_nothing(reported, stopped_at):
    """A huge scene's pages take minutes to build: each stage is reported, Esc between two stops the update
    with Cancelled and leaves no device memory, and the next update pages and renders as if none had run."""
    from native.errors import Cancelled

    alive = warp_bytes_alive()
    lines = []
    r = Renderer("cpu")
    r.page_bytes = PAGE_BYTES
    with pytest.raises(Cancelled, match=f"while {stopped_at}"):  # (asked as each stage begins)
        r.update(terrain_scene(slots_budget_mb(MIN_CACHE_PAGES)), lines.append,
                 lambda: bool(lines) and lines[-1].endswith(reported))
    assert r.layer is None and r.device_bytes == 0 and warp_bytes_alive() <= alive
    assert [line.split(": ")[-1] for line in lines][:2] == ["baking the instances", "building the tree"]
    assert all(line.startswith("Lantern | GPU cache: paging 23,762 triangles: ") for line in lines)  # (the terrain)
    lines.clear()
    r.update(terrain_scene(slots_budget_mb(MIN_CACHE_PAGES)), lines.append, lambda: False)
    assert lines[-1].endswith("renumbering the meshes' triangles")
    r.render()
    again = r.image()
    r.release()
    _, _, fresh = render("cpu", terrain_scene(slots_budget_mb(MIN_CACHE_PAGES)))
    assert np.array_equal(again, fresh)


def warp_bytes_alive() -> int:
    """Bytes of the Warp arrays alive now (the garbage collector's view): what a stopped update must not leave."""
    import gc

    import warp as wp

    gc.collect()
    return sum(getattr(a, "capacity", 0) or 0 for a in gc.get_objects() if isinstance(a, wp.array))


def test_a_budget_without_room_for_the_deforming_meshes_names_one():
    scene = terrain_scene(0.01)
    scene.meshes[-1].change = ChangeKind.POSITIONS  # the terrain deforms: it cannot be paged
    r = Renderer("cpu")
    with pytest.raises(BudgetError, match="terrain"):
        r.update(scene)
    assert r.layer is None and r.device_bytes == 0


def test_an_automatic_budget_leaves_the_paged_rays_beside_the_cache():
    """The paged trace's rays (the tracer's stacks and the batch) are render memory, not cache: the automatic
    budget's reserve grows with the shadow rays a path may add (a light each), and the layer's bytes that a
    budget counts as its own (``cache_nbytes``) leave them out."""
    from native.render.paged_layer import RAY_BYTES
    from native.render.renderer import render_reserve_bytes
    from native.scene import Light, LightType

    scene = cornell_box(width=64, height=48, samples=1)
    one = render_reserve_bytes(scene)
    scene.lights = list(scene.lights) + [Light(f"extra{i}", LightType.POINT, (1.0, 1.0, 1.0), position=(0, 0, 1))
                                         for i in range(3)]
    assert render_reserve_bytes(scene) - one == 3 * 64 * 48 * RAY_BYTES
    r, _, _ = render("cpu", terrain_scene(slots_budget_mb(MIN_CACHE_PAGES, cornell_box), samples=1,
                                          base=cornell_box), samples=1)
    layer = r.layer
    assert layer is not None and layer.nbytes - layer.cache_nbytes >= layer.tracer.capacity * 2 * 4 * 64
    assert layer.cache_nbytes >= layer.cache.nbytes
    r.release()
