"""The renderer: light units against closed forms, determinism, per-frame updates, cancellation,
degenerate scenes and the memory it keeps."""

from __future__ import annotations

import numpy as np
import pytest

from native.render.registry import RendererRegistry
from native.render.renderer import Renderer, progressive_pass_sizes
from native.scene import Camera, CameraType, ChangeKind, Light, LightType, Material, MeshArrays, RenderSettings, \
    SceneArrays
from native.scene.procedural import box_mesh, cornell_box, displaced_grid, look_at, quad, uv_sphere
from tests.conftest import devices

ALBEDO = 0.5


def plane_scene(lights, width=9, height=9, samples=4, bounces=0, world=(0.0, 0.0, 0.0)) -> SceneArrays:
    """A 2 km ground plane seen straight down by an orthographic camera covering [-1, 1]^2 at z=0."""
    p, t = quad(np.array([-1000.0, -1000.0, 0.0]), np.array([2000.0, 0.0, 0.0]), np.array([0.0, 2000.0, 0.0]))
    mesh = MeshArrays("ground", p, t, np.zeros(2, np.int32))
    camera = Camera(to_world=look_at((0.0, 0.0, 5.0), (0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0)),
                    type=CameraType.ORTHOGRAPHIC, ortho_scale=2.0)
    settings = RenderSettings(width=width, height=height, samples=samples, max_bounces=bounces, filter_width=0.01)
    return SceneArrays([mesh], np.zeros(1, np.int32), np.eye(4, dtype=np.float32)[None, :3],
                       [Material("grey", (ALBEDO,) * 3)], lights, camera, world, settings)


def pixel_positions(width, height):
    x = (np.arange(width) + 0.5) / width * 2 - 1
    y = (np.arange(height) + 0.5) / height * 2 - 1
    return np.meshgrid(x, y)  # row 0 at the bottom: y = -1 side


@pytest.mark.parametrize("device", devices())
def test_point_light_on_a_plane_matches_the_closed_form(device):
    """L = albedo/pi * P/(4 pi) * cos / d^2 (Cycles' point light: intensity P / 4pi)."""
    power, h = 100.0, 1.5
    scene = plane_scene([Light("p", LightType.POINT, (power,) * 3, position=(0.3, -0.2, h))])
    r = Renderer(device)
    r.update(scene)
    r.render()
    x, y = pixel_positions(9, 9)
    d2 = (x - 0.3) ** 2 + (y + 0.2) ** 2 + h * h
    expected = ALBEDO / np.pi * power / (4 * np.pi) * (h / np.sqrt(d2)) / d2
    assert np.allclose(r.image()[..., 1], expected, rtol=2e-3)


@pytest.mark.parametrize("device", devices())
def test_sun_and_world_on_a_plane_match_the_closed_form(device):
    """A sun of strength S at angle theta gives albedo*S*cos(theta)/pi; a constant world W adds albedo*W
    at one bounce of an infinite plane (the upper hemisphere sees only the world)."""
    strength, world = 3.0, 0.25
    direction = np.array([0.6, 0.0, -0.8])
    scene = plane_scene([Light("sun", LightType.SUN, (strength,) * 3, direction=tuple(direction))],
                        samples=256, bounces=1, world=(world,) * 3)
    r = Renderer(device)
    r.update(scene)
    r.render()
    expected = ALBEDO * strength * 0.8 / np.pi + ALBEDO * world
    image = r.image()[..., 0]
    assert image.mean() == pytest.approx(expected, rel=0.01)


@pytest.mark.parametrize("device", devices())
def test_same_seed_same_image_whatever_the_passes(device):
    scene = cornell_box(16, 12, 6)
    a, b = Renderer(device), Renderer(device)
    a.update(scene)
    a.render()
    b.update(scene)
    b._pixels_per_launch = 37  # other launch boundaries: bit-identical
    b.render()
    assert np.array_equal(a.image(), b.image())
    b.set_camera(scene.camera)
    b.render(samples=2)  # other pass sizes: the same samples, summed in another order
    b.render(samples=4)
    assert np.allclose(a.image(), b.image(), rtol=1e-5, atol=1e-7)
    c = Renderer(device)
    c.update(scene.replace(settings=RenderSettings(16, 12, 6, 8, seed=1)))
    c.render()
    assert not np.array_equal(a.image(), c.image())


def test_progressive_pass_sizes():
    assert progressive_pass_sizes(1) == [1]
    assert progressive_pass_sizes(10) == [1, 1, 2, 4, 2]
    assert sum(progressive_pass_sizes(1000)) == 1000 and max(progressive_pass_sizes(1000)) == 64


@pytest.mark.parametrize("device", devices())
def test_one_by_one_pixel(device):
    r = Renderer(device)
    r.update(cornell_box(1, 1, 4))
    r.render()
    assert r.image().shape == (1, 1, 4) and np.isfinite(r.image()).all()


@pytest.mark.parametrize("device", devices())
def test_no_camera_no_lights_no_meshes(device):
    scene = cornell_box(6, 5, 2).replace(lights=[], camera=None)
    r = Renderer(device)
    r.update(scene)  # default camera, emitter still lights the box
    r.render()
    assert np.isfinite(r.image()).all()
    empty = SceneArrays(world_color=(0.1, 0.2, 0.3), settings=RenderSettings(4, 3, 2))
    r.update(empty)
    r.render()
    assert np.allclose(r.image()[..., :3], (0.1, 0.2, 0.3))


@pytest.mark.parametrize("device", devices())
def test_cancel_in_the_middle_of_a_frame(device):
    scene = cornell_box(64, 64, 64)
    r = Renderer(device)
    r.update(scene)
    r._pixels_per_launch = 256
    calls = []

    def stop_after_three():
        calls.append(1)
        return len(calls) >= 3

    report = r.render(should_stop=stop_after_three)
    assert report.cancelled and report.launches == 3 and r.film.samples < 64
    # A cancelled pass leaves no partial samples: the film holds exactly its completed passes.
    reference = Renderer(device)
    reference.update(scene)
    reference.render(samples=r.film.samples)
    assert np.allclose(r.image(), reference.image(), rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("device", devices())
def test_a_million_instances_of_one_mesh(device):
    n = 1000
    side = np.arange(1_000_000) % n, np.arange(1_000_000) // n
    xf = np.zeros((1_000_000, 3, 4), np.float32)
    xf[:, 0, 0] = xf[:, 1, 1] = xf[:, 2, 2] = 0.004
    xf[:, 0, 3], xf[:, 1, 3] = side[0] * 0.01 - 5.0, side[1] * 0.01 - 5.0
    p, t = box_mesh(np.ones(3))
    scene = SceneArrays([MeshArrays("cube", p, t, np.zeros(12, np.int32))], np.zeros(1_000_000, np.int32), xf,
                        [Material("m")], [Light("sun", LightType.SUN, (2.0,) * 3, direction=(0.1, 0.2, -1.0))],
                        Camera(to_world=look_at((0, -2, 3), (0, 0, 0))), (0.1, 0.1, 0.1), RenderSettings(24, 16, 1))
    r = Renderer(device)
    stats = r.update(scene)
    assert stats.instances == 1_000_000 and stats.triangles == 12_000_000
    r.render()
    image = r.image()
    assert np.isfinite(image).all() and image[..., :3].max() > 0.1


def animated_grid(frame: int) -> SceneArrays:
    p, t = displaced_grid(24)
    p = p.copy()
    p[:, 2] += 0.02 * frame * np.sin(3 * p[:, 0] + frame)
    scene = cornell_box(8, 8, 1)
    mesh = MeshArrays("grid", p, t, np.zeros(len(t), np.int32),
                      change=ChangeKind.ADDED if frame == 0 else ChangeKind.POSITIONS)
    return scene.replace(meshes=scene.meshes + [mesh],
                         instance_mesh=np.r_[scene.instance_mesh, 3].astype(np.int32),
                         instance_to_world=np.concatenate([scene.instance_to_world,
                                                           np.eye(4, dtype=np.float32)[None, :3]]))


@pytest.mark.parametrize("device", devices())
def test_frames_refit_moved_meshes_and_keep_memory_flat(device):
    r = Renderer(device)
    r.pool.forced_mode = "refit"  # (the policy would rebuild this small grid now and then: trees change size)
    first = r.update(animated_grid(0))
    assert sorted(first.built) == ["block", "emitter", "grid", "walls"]
    sizes = []
    for frame in range(1, 21):
        scene = animated_grid(frame)
        for m in scene.meshes[:3]:
            m.change = ChangeKind.UNCHANGED
        stats = r.update(scene)
        assert stats.refit == ["grid"] and stats.built == [] and sorted(stats.unchanged) == ["block", "emitter",
                                                                                              "walls"]
        r.render()
        sizes.append(r.device_bytes)
    assert len(set(sizes)) == 1, f"device memory changed over frames: {sizes}"


@pytest.mark.parametrize("device", devices())
def test_refit_degradation_triggers_a_rebuild(device):
    p, t = uv_sphere(16, 32)
    scene = SceneArrays([MeshArrays("s", p, t, np.zeros(len(t), np.int32))], np.zeros(1, np.int32),
                        np.eye(4, dtype=np.float32)[None, :3])
    r = Renderer(device)
    r.update(scene)
    scrambled = np.random.default_rng(0).permutation(p)  # same topology, vertices far from their neighbours
    scene.meshes[0] = MeshArrays("s", scrambled, t, np.zeros(len(t), np.int32), change=ChangeKind.POSITIONS)
    assert r.update(scene).built == ["s"]


@pytest.mark.parametrize("device", devices())
def test_topology_change_rebuilds_and_removed_meshes_go(device):
    r = Renderer(device)
    scene = cornell_box(4, 4, 1)
    r.update(scene)
    p, t = box_mesh(np.ones(3))
    scene.meshes[2] = MeshArrays("block", np.concatenate([p, p + 3]), np.concatenate([t, t + 8]),
                                 np.zeros(24, np.int32), change=ChangeKind.TOPOLOGY)
    for m in scene.meshes[:2]:
        m.change = ChangeKind.UNCHANGED
    assert r.update(scene).built == ["block"]
    smaller = scene.replace(meshes=scene.meshes[:2], instance_mesh=scene.instance_mesh[:2],
                            instance_to_world=scene.instance_to_world[:2])
    assert r.update(smaller).removed == ["block"]


def test_registry_acquires_once_and_empties():
    registry = RendererRegistry()
    made = []
    first = registry.acquire("a", lambda: made.append(1) or Renderer("cpu"))
    assert registry.acquire("a", lambda: made.append(1) or Renderer("cpu")) is first and len(made) == 1
    first.update(cornell_box(4, 4, 1))
    registry.release_all()
    assert registry.keys() == [] and first.pool.geometry is None and first.film is None


@pytest.mark.gpu
def test_release_after_a_cancelled_render_returns_device_memory():
    """Bad input and Esc must not leave GPU memory behind: mempool use returns to its baseline.

    The baseline is taken after one such render released: Warp keeps its radix sort's temporary buffer per
    stream for the process, grown to the largest sort so far and never freed (``g_temp_cache`` in Warp's
    native/sort.cu), so the first render of a process that sorts more keys than any before it leaves that
    buffer behind; run alone, this test saw 393,744 such bytes (H200, session 9). Every later renderer must
    return all it took."""
    import gc

    import warp as wp

    from native import SceneError

    device = wp.get_device("cuda:0")

    def cancelled_render_then_bad_input() -> None:
        r = Renderer("cuda:0")
        r.update(cornell_box(256, 256, 64))
        r.render(should_stop=lambda: True)
        broken = cornell_box(8, 8, 1)
        broken.meshes[0].positions[0, 0] = np.nan
        with pytest.raises(SceneError):
            r.update(broken)
        assert wp.get_mempool_used_mem_current(device) > baseline
        r.release()
        gc.collect()
        wp.synchronize_device(device)

    baseline = 0
    cancelled_render_then_bad_input()  # Warp's own process-long caches sized (see above)
    baseline = wp.get_mempool_used_mem_current(device)
    cancelled_render_then_bad_input()
    assert wp.get_mempool_used_mem_current(device) == baseline


@pytest.mark.parametrize("device", devices())
def test_the_refit_policy_decides_each_mesh_on_its_own(device):
    """Three meshes refit in one frame, their SAH sums read back together: only the scrambled one (the
    middle one, so a mix-up of sums or root boxes between meshes shows) is rebuilt, in whole or in part; the
    others keep their trees."""
    p, t = uv_sphere(16, 32)
    sizes = [1.0, 2.0, 3.0]  # root boxes of different areas, so a mix-up of boxes between meshes shows too
    meshes = [MeshArrays(k, p * sizes[i] + 8.0 * i, t, np.zeros(len(t), np.int32)) for i, k in enumerate("abc")]
    xf = np.repeat(np.eye(4, dtype=np.float32)[None, :3], 3, axis=0)
    scene = SceneArrays(meshes, np.arange(3, dtype=np.int32), xf)
    r = Renderer(device)
    r.update(scene)
    scrambled = np.random.default_rng(0).permutation(p) * 2.0 + 8.0
    scene.meshes = [MeshArrays("a", p * 1.01, t, np.zeros(len(t), np.int32), change=ChangeKind.POSITIONS),
                    MeshArrays("b", scrambled, t, np.zeros(len(t), np.int32), change=ChangeKind.POSITIONS),
                    MeshArrays("c", p * 3.03 + 16.0, t, np.zeros(len(t), np.int32), change=ChangeKind.POSITIONS)]
    stats = r.update(scene)
    kept = sorted(stats.refit + stats.restructured)  # (the same tree, perhaps rotated)
    rebuilt = stats.built + stats.local + stats.clustered  # (wholly or its exploded subtrees: the model's pick)
    assert rebuilt == ["b"] and kept == ["a", "c"], [d.line() for d in stats.decisions]


@pytest.mark.parametrize("device", devices())
def test_extreme_materials_render_finite_pixels(device):
    """The Cornell box in materials at their limits (IOR 0 and 1, roughness 0 and 1, emission 1e6, alpha 0,
    colors out of range): every pixel finite and non-negative."""
    from native.scene import Closure, ClosureKind

    base = cornell_box(16, 16, 16)
    extremes = [
        Material("ior0", closures=[Closure(base_color=(0.8, 0.8, 0.8), ior=0.0, transmission=1.0, roughness=0.0)]),
        Material("ior1", closures=[Closure(ClosureKind.GLASS, base_color=(1, 1, 1), ior=1.0, roughness=0.3)]),
        Material("mirror", closures=[Closure(base_color=(1, 1, 1), metallic=1.0, roughness=0.0)]),
        Material("sun", closures=[Closure(ClosureKind.EMISSION, base_color=(0, 0, 0), emission=(1e6, 1e6, 1e6))]),
        Material("ghost", closures=[Closure(base_color=(-2.0, 5.0, 0.5), alpha=0.0, roughness=1.0, coat_weight=1.0,
                                            coat_ior=0.0)]),
    ]
    scene = base.replace(materials=extremes)
    r = Renderer(device)
    r.update(scene)
    r.render()
    image = r.image()
    assert np.isfinite(image).all() and (image >= 0).all()
