"""Each shading feature's scene (``blend_scenes/materials.py``) rendered by Lantern through the add-on at a low
sample count against a converged Cycles reference (``references/``, ``blend_scenes/render_references.py``),
judged by statistics derived from the noise, not by tuned thresholds.

Two Lantern renders a and b with different seeds and the reference r per pixel and channel. With a and b
independent and unbiased, E[(a - r)(b - r)] = bias^2 + var(r): the cross term isolates bias from Lantern's own
noise (fireflies in a alone leave it untouched, where (a - r)^2 would double count them). So the relMSE
excess d = (a - r)(b - r) / (r^2 + eps), averaged over the P pixel values, must stay below four of its own
standard errors (std(d) / sqrt(P), alpha ~ 3e-5 one-sided) plus the reference's variance: at REFERENCE_SAMPLES
against SAMPLES that is the Lantern noise term (a - b)^2 / 2 / (r^2 + eps) scaled by SAMPLES / REFERENCE_SAMPLES,
times a per-sample noise ratio between the renderers of at most NOISE_RATIO. The image means, whose standard
error is that of P independent pixels (filter importance sampling: each sample lands in one pixel), must agree
within four standard errors plus a bias tolerance of MEAN_TOLERANCE (the energy tables are integrated
independently of Cycles': they agree to ~1e-3). On failure the images go to out/test_materials/ as EXR.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from native.imageio import read_image, write_image

from .conftest import bpy

ROOT = Path(__file__).resolve().parents[2]
REFERENCES = Path(__file__).resolve().parent / "references"
OUT = ROOT / "out" / "test_materials"
SAMPLES = 64
EPSILON = 0.01  # relMSE's denominator floor, as everywhere in the tests
Z = 4.0
NOISE_RATIO = 4.0
MEAN_TOLERANCE = 2.0e-3



def reference_names() -> list[str]:
    index = REFERENCES / "references.json"
    return sorted(json.loads(index.read_text())) if index.exists() else []


def render_lantern(name: str, seed: int, path: Path) -> np.ndarray:
    from blend_scenes import materials

    scene = materials.build(name)
    materials.configure_lantern(scene, SAMPLES, seed)
    settings = scene.render.image_settings
    settings.file_format, settings.color_depth, settings.color_mode = "OPEN_EXR", "32", "RGB"
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return read_image(path)[..., :3].astype(np.float64)


def compare(a: np.ndarray, b: np.ndarray, r: np.ndarray, reference_samples: int) -> dict:
    """The statistics of the module docstring for two Lantern renders and a reference."""
    denominator = r * r + EPSILON
    d = ((a - r) * (b - r) / denominator).ravel()
    noise = ((a - b) ** 2 / 2 / denominator).ravel()
    reference_variance = float(noise.mean()) * SAMPLES / reference_samples * NOISE_RATIO
    excess_limit = Z * float(d.std()) / np.sqrt(d.size) + reference_variance
    pixel_variance = ((a - b) ** 2 / 2).ravel()
    mean_se = np.sqrt(pixel_variance.sum() / 2 * (1.0 + NOISE_RATIO * SAMPLES / reference_samples)) / d.size
    mean_gap = abs(float((a + b).mean() / 2 - r.mean()))
    mean_limit = Z * mean_se + MEAN_TOLERANCE * float(r.mean())
    return {"excess": float(d.mean()), "excess_limit": excess_limit, "relmse": float(noise.mean()),
            "mean_gap": mean_gap, "mean_limit": mean_limit, "means": (float((a + b).mean() / 2), float(r.mean()))}


@pytest.mark.parametrize("name", reference_names())
def test_scene_matches_its_cycles_reference(lantern_addon, tmp_path, name):
    index = json.loads((REFERENCES / "references.json").read_text())[name]
    r = read_image(REFERENCES / f"{name}.exr")[..., :3].astype(np.float64)
    a, b = (render_lantern(name, seed, tmp_path / f"{name}{seed}.exr") for seed in (0, 1))
    assert np.isfinite(a).all() and np.isfinite(b).all(), f"{name}: non-finite pixels"
    stats = compare(a, b, r, index["samples"])
    summary = (f"{name}: relMSE excess {stats['excess']:.2e} (limit {stats['excess_limit']:.2e}, noise relMSE "
               f"{stats['relmse']:.2e}); means {stats['means'][0]:.5f} against {stats['means'][1]:.5f} (gap "
               f"{stats['mean_gap']:.2e}, limit {stats['mean_limit']:.2e})")
    print(summary)
    ok = stats["excess"] <= stats["excess_limit"] and stats["mean_gap"] <= stats["mean_limit"]
    if not ok:
        for label, img in (("lantern", a), ("cycles", r), ("error", np.abs(a - r))):
            write_image(OUT / f"{name}_{label}.exr", np.concatenate([img[::-1], np.ones_like(img[..., :1])],
                                                                   -1).astype(np.float32))
    assert ok, summary


def test_the_statistics_catch_a_one_percent_bias():
    """The judge itself: renders of pure noise around the reference pass; the same with 1% more light fail."""
    rng = np.random.default_rng(3)
    r = rng.uniform(0.05, 1.0, (128, 128, 3))
    noisy = lambda: r * rng.gamma(8.0, 1.0 / 8.0, r.shape)  # positive, heavy-ish noise of a low sample count
    fair = compare(noisy(), noisy(), r, 4096)
    assert fair["excess"] <= fair["excess_limit"] and fair["mean_gap"] <= fair["mean_limit"], fair
    biased = compare(1.01 * noisy(), 1.01 * noisy(), r, 4096)
    assert biased["mean_gap"] > biased["mean_limit"], biased
