"""Textures through the GPU cache (ooc/texture_cache.py): with a budget that holds a fraction of the tiles,
the image is the fully resident render's bit for bit (a shading point that met an absent tile is done again
once its tiles are in, and tiles hold the chains' texels unchanged), from the first pass and across frames; the
world seen with no geometry streams too; a cancelled render leaves no requests behind; a budget below the
cache's minimum is a clear error."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from native.errors import BudgetError
from native.ooc.texture_cache import MIN_TEXTURE_SLOTS
from native.render.budget import scene_tree_bytes
from native.render.renderer import MIN_TEXTURE_LAUNCH_PIXELS, TEXTURE_ROUNDS_PER_LAUNCH, Renderer, next_texture_launch
from native.scene import SceneArrays
from native.scene.procedural import textured_box
from tests.conftest import devices

pytest.importorskip("OpenImageIO")  # (the images are converted through it: absent on the GPU machine)

SIDE = 8  # texels a tile's side: 128 x 128 textures are 256 tiles at level 0
TILE_BYTES = SIDE * SIDE * 8


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LANTERN_TEXTURE_CACHE", str(tmp_path / "cache"))


def with_budget(scene: SceneArrays, tiles: int | None) -> SceneArrays:
    """The scene with a budget that keeps its trees resident and leaves its textures ``tiles`` slots."""
    mb = 0.0 if tiles is None else (scene_tree_bytes(scene) + tiles * TILE_BYTES) / 2**20
    return scene.replace(settings=dataclasses.replace(scene.settings, gpu_cache_budget_mb=mb))


def render(device, scene, tiles: int | None, **kw):
    r = Renderer(device)
    r.texture_tile_side = SIDE
    r.update(with_budget(scene, tiles))
    r.render(**kw)
    return r, r.image()


@pytest.mark.parametrize("device", devices())
def test_a_cache_of_few_tiles_renders_the_resident_image(device):
    scene = textured_box(20, 20, 3)
    resident, expected = render(device, scene, None)
    assert resident.last_texture_paging is None  # every tile fits: nothing streams
    r, image = render(device, scene, MIN_TEXTURE_SLOTS)
    stats = r.last_texture_paging
    cache = r._textures.cache
    assert cache.streaming and cache.cache.slot_count == MIN_TEXTURE_SLOTS < cache.tiled.page_count // 4
    assert stats.rounds > 0 and stats.tiles_uploaded > MIN_TEXTURE_SLOTS  # tiles were evicted and came back
    assert np.array_equal(image, expected)
    # the next frame, the same scene: the cache is kept and the image is again the resident one
    r.update(with_budget(scene, MIN_TEXTURE_SLOTS))
    assert r._textures.cache is cache
    r.render()
    assert np.array_equal(r.image(), expected)


@pytest.mark.parametrize("device", devices())
def test_the_world_alone_streams_too(device):
    scene = textured_box(16, 16, 2, texture_size=256)
    only_world = scene.replace(meshes=[], instance_mesh=np.zeros(0, np.int32),
                               instance_to_world=np.zeros((0, 3, 4), np.float32), lights=[])
    _, expected = render(device, only_world, None)
    r, image = render(device, only_world, MIN_TEXTURE_SLOTS)
    assert r._textures.cache.streaming and r.last_texture_paging.rounds > 0
    assert np.array_equal(image, expected)


def test_a_cancelled_render_leaves_no_requests():
    scene = textured_box(16, 16, 2)
    r = Renderer("cpu")
    r.texture_tile_side = SIDE
    r.update(with_budget(scene, MIN_TEXTURE_SLOTS))
    asked = []
    report = r.render(should_stop=lambda: asked.append(1) or len(asked) > 2)
    assert report.cancelled
    t = r._textures.cache.textures
    assert int(t.request_count.numpy()[0]) == 0 and (t.requested.numpy() == np.iinfo(np.int32).max).all()
    _, expected = render("cpu", scene, None)
    r.render()
    assert np.array_equal(r.image(), expected)


def test_a_budget_below_the_texture_cache_minimum_is_a_clear_error():
    scene = textured_box(8, 8, 1)
    small = scene.replace(settings=dataclasses.replace(scene.settings,
                                                       gpu_cache_budget_mb=MIN_TEXTURE_SLOTS // 2 * TILE_BYTES / 2**20))
    r = Renderer("cpu")
    r.texture_tile_side = SIDE
    with pytest.raises(BudgetError, match=f"cannot hold a texture cache of {MIN_TEXTURE_SLOTS} tiles"):
        r.update(small)


def test_launches_shrink_while_they_wait_on_many_texture_rounds_and_grow_back():
    limit = 1 << 30  # none yet: the first launch takes what the wave allows
    limit = next_texture_launch(limit, 786_432, TEXTURE_ROUNDS_PER_LAUNCH + 1)
    assert limit == 393_216
    limit = next_texture_launch(limit, 393_216, 50)
    assert limit == 196_608
    assert next_texture_launch(limit, 10_000, TEXTURE_ROUNDS_PER_LAUNCH) == limit  # a short last launch: kept
    assert next_texture_launch(limit, 10_000, 0) == 2 * limit
    assert next_texture_launch(MIN_TEXTURE_LAUNCH_PIXELS, MIN_TEXTURE_LAUNCH_PIXELS, 99) == MIN_TEXTURE_LAUNCH_PIXELS
