"""Shared fixtures: Warp devices to run on, the shared scene folder, Embree references."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from native.device import init_warp

init_warp()
import warp as wp  # noqa: E402

SHARED_SCENES = Path(__file__).resolve().parents[1].parent / "shared" / "scenes"
HAS_CUDA = wp.is_cuda_available()


def devices() -> list:
    """cpu always; cuda too where Warp sees a GPU (those cases carry the gpu mark)."""
    out = [pytest.param("cpu", id="cpu")]
    if HAS_CUDA:
        out.append(pytest.param("cuda:0", id="cuda", marks=pytest.mark.gpu))
    return out


def shared_scene(name: str) -> Path:
    path = Path(os.environ.get("LANTERN_SHARED_SCENES", SHARED_SCENES)) / name
    if not path.exists():
        pytest.skip(f"{path} is not available")
    return path


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def pytest_collection_modifyitems(config, items):
    if HAS_CUDA:
        return
    skip = pytest.mark.skip(reason="no CUDA GPU visible to Warp")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)
