"""The extension zip: built and validated by Blender's extension tool, installed into headless bpy as a
user would (in a scratch user folder), then used to render."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import bpy  # noqa: F401  (skips without bpy)

ROOT = Path(__file__).resolve().parents[2]


def test_extension_installs_and_renders(tmp_path):
    from packaging_tools.extension import build_extensions

    dist = tmp_path / "dist"
    try:
        build_extensions(ROOT, dist, [])
    except subprocess.CalledProcessError as e:
        pytest.fail(f"building the extension failed: {e}")
    linux_zip = next(dist.glob("lantern-*-linux_x64.zip"))
    assert next(dist.glob("lantern-*-windows_x64.zip"), None) is not None
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"), PYTHONPATH="")
    out = subprocess.run([sys.executable, str(Path(__file__).with_name("install_and_render.py")), str(linux_zip),
                          str(tmp_path / "frame.exr")], env=env, capture_output=True, text=True, timeout=900,
                         cwd=tmp_path)
    line = next((l for l in out.stdout.splitlines() if l.startswith("LANTERN_MEAN")), None)
    assert out.returncode == 0 and line is not None, out.stdout[-3000:] + out.stderr[-3000:]
    _, mean, native_file = line.split()
    assert float(mean) > 0.0
    assert str(tmp_path / "user") in native_file, "the render used the installed extension's core"
