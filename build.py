#!/usr/bin/env python3
"""Lantern's one entry point.

    python3 build.py setup     create .venv with the pinned packages (requirements.txt)
    python3 build.py demo      set up, then render the bundled animated scene through the add-on into out/
    python3 build.py test      set up, then run the test suite (CPU; GPU tests run where Warp sees CUDA)
    python3 build.py bench     the benchmarks BENCHMARKS.md shows (bench/suite.py; --gpu on CUDA), tables + JSON
    python3 build.py package   Blender extension zips per platform under dist/
    python3 build.py farm scene.blend --frames 1-240 [--scheduler tcp://host:8786] [--workers N] [--device GPU|CPU]
                               render an animation on Dask in chunks of frames (native/farm/cli.py)

Every command but setup re-executes itself inside .venv, so it works from a fresh clone.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
VENV_PYTHON = VENV / "bin" / "python"
REQUIREMENTS = ROOT / "requirements.txt"
STAMP = VENV / ".requirements"
PYTHON_VERSION = (3, 11)


def setup() -> None:
    """Create .venv (Python 3.11, as Blender ships) and install the pinned requirements once."""
    if not VENV_PYTHON.exists():
        python = shutil.which("python3.11") or sys.executable
        if sys.version_info[:2] != PYTHON_VERSION and python == sys.executable:
            sys.exit(f"Lantern needs Python {PYTHON_VERSION[0]}.{PYTHON_VERSION[1]} (as Blender ships); "
                     f"found {sys.version.split()[0]} and no python3.11 on PATH")
        print(f"creating {VENV} with {python}", flush=True)
        subprocess.check_call([python, "-m", "venv", str(VENV)])
    wanted = REQUIREMENTS.read_text()
    if STAMP.exists() and STAMP.read_text() == wanted:
        return
    print("installing pinned packages (bpy is large: this takes a few minutes once)", flush=True)
    subprocess.check_call([str(VENV_PYTHON), "-m", "pip", "install", "-q", "--disable-pip-version-check",
                           "-r", str(REQUIREMENTS)])
    STAMP.write_text(wanted)


def in_venv() -> bool:
    return Path(sys.prefix).resolve() == VENV.resolve()


def rerun_in_venv(argv: list[str]) -> None:
    setup()
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    sys.exit(subprocess.call([str(VENV_PYTHON), str(ROOT / "build.py"), *argv], env=env))


def demo(args: list[str]) -> int:
    from blend_scenes.demo import run_demo

    return run_demo(ROOT / "out", args)


def test(args: list[str]) -> int:
    import pytest

    code = pytest.main(["-q", "-rs", str(ROOT / "tests"), *args])
    return 0 if code == pytest.ExitCode.NO_TESTS_COLLECTED else int(code)


def bench(args: list[str]) -> int:
    from bench.suite import main as bench_main

    return bench_main(args)


def package(args: list[str]) -> int:
    from packaging_tools.extension import build_extensions

    return build_extensions(ROOT, ROOT / "dist", args)


class _Blender:
    """The farm's Blender side (bpy imported only when a .blend is given)."""

    @staticmethod
    def export_frames(*args):
        from addon.export_frames import export_frames

        return export_frames(*args)

    @staticmethod
    def blend_range(*args):
        from addon.export_frames import blend_range

        return blend_range(*args)

    @staticmethod
    def render_blend_chunk(*args):
        import re

        if "bpy" not in sys.modules:
            # A farm worker inherits its parent's sys.path, with Blender's script folders once the parent had
            # imported bpy: their ``bpy`` package would shadow the bpy module (Blender adds them back itself).
            sys.path[:] = [p for p in sys.path if not re.search(r"bpy[/\\][0-9]+\.[0-9]+[/\\]scripts", p)]
        from addon.farm_worker import render_blend_chunk

        return render_blend_chunk(*args)


def farm(args: list[str]) -> int:
    from native.farm.cli import main as farm_main

    return farm_main(args, ROOT, _Blender)


COMMANDS = {"demo": demo, "test": test, "bench": bench, "package": package, "farm": farm}


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    command, rest = argv[0], argv[1:]
    if command == "setup":
        setup()
        return 0
    if command not in COMMANDS:
        print(f"unknown command '{command}'\n{__doc__}", file=sys.stderr)
        return 2
    if not in_venv():
        rerun_in_venv(argv)
    sys.path.insert(0, str(ROOT))
    return COMMANDS[command](rest)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
