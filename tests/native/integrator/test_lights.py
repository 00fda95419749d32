"""Blender's lights (``light_shapes``, ``lights``) against float64 quadrature of their shapes.

For each light kind, the irradiance at a point is estimated three ways: by ``sample_light`` (next-event
estimation), by cosine-sampled directions that find the light with ``intersect_light`` (what a scattered ray
sees), and by numpy quadrature over the light's surface from Cycles' definitions. They must agree; and for
every sampled direction ``light_pdf`` must return the pdf ``sample_light`` drew it with, and the ray must find
the light where the sample put it. Units are checked against the power they must emit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

from native.integrator.light_shapes import FAR, LightShapes, intersect_light, light_pdf, sample_light
from native.integrator.lights import SAMPLE_ALL_LIGHTS, build_lights, light_rows
from native.integrator.sampling import sample_cosine_hemisphere
from native.scene import AreaShape, Light, LightType, SceneArrays
from tests.conftest import devices

SAMPLES = 1 << 17
P = np.array([0.2, -0.1, 0.0])  # the receiving point, facing +Z
N = np.array([0.0, 0.0, 1.0])
Z = 5.0

LIGHTS = {
    "point_disk": Light("point_disk", LightType.POINT, (40.0, 30.0, 20.0), position=(0.5, 0.3, 1.2), radius=0.4),
    "point_sphere": Light("point_sphere", LightType.POINT, (40.0,) * 3, position=(-0.4, 0.2, 1.0), radius=0.5,
                          soft_falloff=False),
    "spot_disk": Light("spot_disk", LightType.SPOT, (60.0,) * 3, position=(0.9, 0.0, 1.5), radius=0.3,
                       direction=(-0.3, 0.0, -1.0), spot_size=0.9, spot_blend=0.4),
    "area_rectangle": Light("area_rectangle", LightType.AREA, (25.0,) * 3, position=(0.0, 0.4, 1.3),
                            direction=(0.2, 0.0, -1.0), shape=AreaShape.RECTANGLE, size_u=1.2, size_v=0.5,
                            axis_u=(1.0, 0.0, 0.2), axis_v=(0.0, 1.0, 0.0)),
    "area_disk_spread": Light("area_disk_spread", LightType.AREA, (25.0,) * 3, position=(0.3, 0.0, 1.0),
                              direction=(0.0, 0.0, -1.0), shape=AreaShape.DISK, size_u=1.5, spread=1.2),
    "area_ellipse": Light("area_ellipse", LightType.AREA, (25.0,) * 3, position=(-0.2, 0.0, 0.9),
                          direction=(0.0, 0.0, -1.0), shape=AreaShape.ELLIPSE, size_u=1.4, size_v=0.6),
    "sun_disk": Light("sun_disk", LightType.SUN, (3.0,) * 3, direction=(0.3, 0.2, -1.0), angle=0.5),
}


@wp.kernel
def estimate(shapes: LightShapes, k: int, p: wp.vec3, n: wp.vec3, seed: int, nee: wp.array(dtype=float),
             found: wp.array(dtype=float), pdf_gap: wp.array(dtype=float), hit_gap: wp.array(dtype=float)):
    i = wp.tid()
    state = wp.rand_init(seed, i)
    u1 = wp.randf(state)
    u2 = wp.randf(state)
    d, t, value, pdf, delta = sample_light(shapes, k, p, u1, u2)
    if pdf > 0.0:
        nee[i] = value[1] * wp.max(wp.dot(n, d), 0.0)
        if not delta:
            pdf_gap[i] = wp.abs(light_pdf(shapes, k, p, d, t) / pdf - 1.0)
            hit, th, radiance = intersect_light(shapes, k, p, d, FAR)
            if hit:
                hit_gap[i] = wp.abs(th - t) / t + wp.abs(radiance[1] / pdf - value[1]) / wp.max(value[1], 1.0e-6)
            else:
                hit_gap[i] = 1.0
    d2 = sample_cosine_hemisphere(n, wp.randf(state), wp.randf(state))
    hit2, t2, radiance2 = intersect_light(shapes, k, p, d2, FAR)
    if hit2:
        found[i] = radiance2[1] * wp.pi  # cos / pdf of cosine sampling is pi


def scene_of(lights) -> SceneArrays:
    return SceneArrays([], np.zeros(0, np.int32), np.zeros((0, 3, 4), np.float32), [], list(lights))


def quadrature_irradiance(light: Light, cells: int = 600) -> float:
    """Green-channel irradiance at P from Cycles' definitions, by midpoint quadrature over the light."""
    row = {k: v[0] for k, v in light_rows(scene_of([light])).items()}
    L = row["strength"][1] * row["eval_fac"]
    if light.type == LightType.SUN:  # a uniform disk in the sky: its cosine-weighted solid angle is exact
        half = light.angle / 2
        return L * math.pi * math.sin(half) ** 2 * float(-row["direction"] @ N)
    if light.type in (LightType.POINT, LightType.SPOT) and row["is_sphere"]:
        d = row["position"] - P
        dist = np.linalg.norm(d)
        return L * math.pi * (row["radius"] / dist) ** 2 * float(d @ N / dist)
    s = (np.arange(cells) + 0.5) / cells
    if light.type == LightType.AREA:
        centre, front, u, v = row["position"], row["direction"], row["axis_u"], row["axis_v"]
        a, b = np.meshgrid(s - 0.5, s - 0.5)
        inside = (a * a + b * b <= 0.25) if row["ellipse"] else np.ones_like(a, bool)
        q = centre + a[..., None] * row["len_u"] * u + b[..., None] * row["len_v"] * v
        cell = row["len_u"] * row["len_v"] / cells ** 2
    else:  # a disk of the light's radius facing P
        centre = row["position"]
        front = (P - centre) / np.linalg.norm(P - centre)
        u = np.cross(front, [1.0, 0, 0] if abs(front[0]) < 0.9 else [0, 1.0, 0])
        u /= np.linalg.norm(u)
        v = np.cross(front, u)
        a, b = np.meshgrid(2 * s - 1, 2 * s - 1)
        inside = a * a + b * b <= 1.0
        q = centre + row["radius"] * (a[..., None] * u + b[..., None] * v)
        cell = (2 * row["radius"] / cells) ** 2
    w = q - P
    r = np.linalg.norm(w, axis=-1)
    d = w / r[..., None]
    cos_p = np.maximum(d @ N, 0.0)
    cos_l = np.maximum(-(d @ front), 0.0)
    weight = np.ones_like(r)
    if light.type == LightType.SPOT:
        t = np.clip((-(d @ row["direction"]) - row["spot_cos_half"]) * row["spot_smooth"], 0, 1)
        weight = t * t * (3 - 2 * t)
    if light.type == LightType.AREA and light.spread < math.pi:
        cos_a = cos_l
        tan_a = np.sqrt(np.maximum(0.0, 1 - cos_a ** 2)) / np.maximum(cos_a, 1e-12)
        weight = np.maximum((row["tan_half_spread"] - tan_a) * row["normalize_spread"], 0.0)
    return float((L * weight * cos_p * cos_l / r ** 2 * inside).sum() * cell)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("name", sorted(LIGHTS))
def test_sampled_found_and_integrated_irradiance_agree(device, name):
    light = LIGHTS[name]
    lights, features = build_lights(scene_of([light]), device)
    assert features.lights and features.light_hits
    out = {key: wp.zeros(SAMPLES, dtype=float, device=device) for key in ("nee", "found", "pdf_gap", "hit_gap")}
    wp.launch(estimate, dim=SAMPLES, device=device, inputs=[lights.shapes, 0, wp.vec3(*P), wp.vec3(*N), 7,
                                                            out["nee"], out["found"], out["pdf_gap"], out["hit_gap"]])
    nee, found, pdf_gap, hit_gap = (out[k].numpy().astype(np.float64) for k in ("nee", "found", "pdf_gap", "hit_gap"))
    expected = quadrature_irradiance(light)
    assert expected > 0
    for label, values in (("light sampling", nee), ("found by rays", found)):
        se = values.std() / math.sqrt(SAMPLES)
        assert abs(values.mean() - expected) <= Z * se + 2e-3 * expected, \
            f"{name}: {label} gives {values.mean():.5f} +- {se:.5f}, quadrature {expected:.5f}"
    assert pdf_gap.max() < 2e-3, f"{name}: light_pdf disagrees with the sampled pdf by {pdf_gap.max():.2e}"
    assert hit_gap.max() < 2e-3, f"{name}: a sampled direction does not find the light where it was sampled"


@pytest.mark.parametrize("device", devices())
def test_delta_lights_match_their_closed_forms(device):
    """Radius 0 and angle 0: a point of intensity P / 4pi fading by smoothstep off a spot's axis, a sun of
    irradiance S; no ray finds them."""
    point = Light("p", LightType.POINT, (10.0,) * 3, position=(0.0, 0.0, 2.0))
    to_p = (P - (1.0, 0.0, 2.0)) / np.linalg.norm(P - (1.0, 0.0, 2.0))
    c, s = math.cos(0.4), math.sin(0.4)  # the axis 0.4 rad off the direction to P: inside the blend
    axis = (c * to_p[0] + s * to_p[2], to_p[1], -s * to_p[0] + c * to_p[2])
    spot = Light("s", LightType.SPOT, (10.0,) * 3, position=(1.0, 0.0, 2.0), direction=axis, spot_size=1.0,
                 spot_blend=0.5)
    sun = Light("sun", LightType.SUN, (2.0,) * 3, direction=(0.6, 0.0, -0.8))
    lights, features = build_lights(scene_of([point, spot, sun]), device)
    assert features.lights and not features.light_hits
    for k, light in enumerate((point, spot, sun)):
        out = {key: wp.zeros(64, dtype=float, device=device) for key in ("nee", "found", "pdf_gap", "hit_gap")}
        wp.launch(estimate, dim=64, device=device, inputs=[lights.shapes, k, wp.vec3(*P), wp.vec3(*N), 1,
                                                           out["nee"], out["found"], out["pdf_gap"], out["hit_gap"]])
        if light.type == LightType.SUN:
            expected = 2.0 * 0.8
        else:
            w = np.asarray(light.position) - P
            dist = np.linalg.norm(w)
            expected = 10.0 / (4 * math.pi) * (w @ N / dist) / dist ** 2
            if light.type == LightType.SPOT:
                axis = np.asarray(light.direction) / np.linalg.norm(light.direction)
                cos_half = math.cos(0.5)
                x = np.clip((-(w / dist) @ axis - cos_half) / ((1 - cos_half) * 0.5), 0, 1)
                expected *= x * x * (3 - 2 * x)
                assert 0 < x < 1  # the point lies in the blend, where the fade is tested
        assert np.allclose(out["nee"].numpy(), expected, rtol=1e-4), light.name
        assert not out["found"].numpy().any(), f"{light.name}: a delta light was hit by a ray"


def test_units_emit_the_power_blender_gives():
    """An area light's radiance times pi times its area is its power; a sized point light's radiance over a
    sphere of its radius, pi 4 pi r^2 L, is its power (Cycles' definition); a sun disk's radiance times its
    solid angle's cosine-weighted measure is its strength."""
    rows = light_rows(scene_of([LIGHTS["area_rectangle"], LIGHTS["area_ellipse"], LIGHTS["point_disk"],
                                LIGHTS["sun_disk"]]))
    assert rows["eval_fac"][0] * math.pi * 1.2 * 0.5 == pytest.approx(1.0)
    assert rows["eval_fac"][1] * math.pi * (math.pi / 4 * 1.4 * 0.6) == pytest.approx(1.0)
    assert rows["eval_fac"][2] * math.pi * 4 * math.pi * 0.4 ** 2 == pytest.approx(1.0)
    assert rows["eval_fac"][3] * math.pi * math.sin(0.25) ** 2 == pytest.approx(1.0)


def test_many_lights_are_drawn_by_power():
    """Up to SAMPLE_ALL_LIGHTS every light gets a shadow ray; beyond, one is drawn with probability by power."""
    few = [Light(f"p{i}", LightType.POINT, (1.0,) * 3) for i in range(SAMPLE_ALL_LIGHTS)]
    lights, _ = build_lights(scene_of(few), "cpu")
    assert lights.shapes.sample_all == 1 and np.allclose(lights.shapes.select_pmf.numpy(), 1.0)
    many = [Light(f"p{i}", LightType.POINT, (float(i + 1),) * 3) for i in range(SAMPLE_ALL_LIGHTS + 2)]
    lights, _ = build_lights(scene_of(many), "cpu")
    pmf = lights.shapes.select_pmf.numpy()
    assert lights.shapes.sample_all == 0 and pmf.sum() == pytest.approx(1.0)
    assert np.allclose(pmf, np.arange(1, len(many) + 1) / np.arange(1, len(many) + 1).sum(), rtol=1e-6)
    assert lights.shapes.select_cdf.numpy()[-1] == 1.0


def test_an_area_light_renders_like_the_emissive_quad_it_stands_for():
    """A rectangle light and an emission-only quad of its radiance, over a glossy sphere on a floor open to
    a black sky: every path estimator (shadow rays, rays that find the light on their way to the sky or to a
    surface, their MIS weights, at every bounce) must give the same image as the emitter path does."""
    from native.render.renderer import Renderer
    from native.scene import Camera, Closure, ClosureKind, Material, MeshArrays, RenderSettings
    from native.scene.procedural import look_at, quad, uv_sphere

    power, size_u, size_v, height = 300.0, 1.6, 0.5, 2.5
    floor_p, floor_t = quad(np.array([-3.0, -3.0, 0.0]), np.array([6.0, 0, 0]), np.array([0, 6.0, 0]))
    ball_p, ball_t = uv_sphere(24, 48, 0.8)
    positions = np.concatenate([floor_p, ball_p + np.float32([0, 0, 0.8])]).astype(np.float32)
    triangles = np.concatenate([floor_t, ball_t + len(floor_p)]).astype(np.uint32)
    stage = MeshArrays("stage", positions, triangles, np.zeros(len(triangles), np.int32))
    plastic = Material("plastic", closures=[Closure(base_color=(0.6, 0.2, 0.1), roughness=0.25)])
    camera = Camera(to_world=look_at((0, -4, 1.5), (0, 0.8, 0)))
    settings = RenderSettings(40, 40, 256, max_bounces=4, seed=3)
    light = Light("area", LightType.AREA, (power,) * 3, position=(0, 0, height), direction=(0, 0, -1),
                  shape=AreaShape.RECTANGLE, size_u=size_u, size_v=size_v, axis_u=(1, 0, 0), axis_v=(0, 1, 0))
    radiance = power / (math.pi * size_u * size_v)
    panel_p, panel_t = quad(np.array([-size_u / 2, -size_v / 2, height]), np.array([0, size_v, 0]),
                            np.array([size_u, 0, 0]))
    panel = MeshArrays("panel", panel_p, panel_t, np.ones(2, np.int32))
    glow = Material("glow", closures=[Closure(ClosureKind.EMISSION, base_color=(0, 0, 0), emission=(radiance,) * 3)])
    one = np.eye(4, dtype=np.float32)[None, :3]
    lit = SceneArrays([stage], np.zeros(1, np.int32), one, [plastic], [light], camera, (0, 0, 0), settings)
    glowing = SceneArrays([stage, panel], np.arange(2, dtype=np.int32), np.repeat(one, 2, axis=0),
                          [plastic, glow], [], camera, (0, 0, 0), settings)
    images = []
    for scene in (lit, glowing):
        r = Renderer("cpu", "hlbvh2")
        r.update(scene)
        r.render()
        images.append(r.image()[..., :3].astype(np.float64))
    a, b = images
    assert a.mean() == pytest.approx(b.mean(), rel=0.01), (a.mean(), b.mean())
