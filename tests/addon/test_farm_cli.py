"""``build.py farm`` on a .blend (issue 24): the animation exported frame by frame and rendered on a LocalCluster
of two processes; a re-run renders nothing; a missing .blend, a frame range outside the scene and an unreachable
scheduler are each one clear line, with no frame lost."""

from __future__ import annotations

from pathlib import Path

import pytest

from .conftest import bpy, use_lantern

pytest.importorskip("distributed")
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def blend(lantern_addon, tmp_path_factory):
    from blend_scenes.scenes import build_demo

    scene = build_demo(frames=3, width=16, height=16, samples=2)
    use_lantern(scene, 16, 16, 2)
    path = tmp_path_factory.mktemp("farm_blend") / "demo.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def farm(*args):
    import build

    return build.farm([str(a) for a in args])


def test_the_farm_renders_a_blend_and_a_rerun_renders_nothing(blend, tmp_path, capsys):
    out = tmp_path / "farm"
    assert farm(blend, "--frames", "1-3", "--workers", "2", "--out", out) == 0
    assert sorted(p.name for p in (out / "frames").iterdir()) == [f"frame_0000{i}.exr" for i in (1, 2, 3)]
    printed = capsys.readouterr().out
    assert "Dask dashboard" in printed and "3 frames rendered" in printed
    assert farm(blend, "--frames", "1-3", "--out", out) == 0
    assert "0 frames rendered, 3 already on disk" in capsys.readouterr().out


def test_bad_input_is_one_clear_line(blend, tmp_path, capsys):
    assert farm(tmp_path / "nowhere.blend", "--out", tmp_path / "a") == 2
    assert "no such .blend file" in capsys.readouterr().err
    assert farm(blend, "--frames", "2-40", "--out", tmp_path / "b") == 2
    assert "outside its scene's range 1-3" in capsys.readouterr().err
    assert farm(blend, "--frames", "1-1", "--scheduler", "tcp://127.0.0.1:9", "--out", tmp_path / "c") == 2
    err = capsys.readouterr().err
    assert err.startswith("farm:") and len(err.strip().splitlines()) == 1


def test_blender_fed_workers_render_what_the_scene_files_render(blend, tmp_path):
    """The other feeding mode: each worker opens the .blend in headless Blender and exports as it renders; the
    same exporter and renderer, so the same frames as the scene files'."""
    import numpy as np

    from native.imageio import read_image

    files, fed = tmp_path / "files", tmp_path / "fed"
    assert farm(blend, "--frames", "1-3", "--workers", "2", "--out", files) == 0
    assert farm(blend, "--frames", "1-3", "--workers", "2", "--feed", "blender", "--out", fed) == 0
    for i in (1, 2, 3):
        name = f"frame_0000{i}.exr"
        assert np.array_equal(read_image(str(files / "frames" / name)), read_image(str(fed / "frames" / name)))


def test_gpu_asked_on_a_worker_without_one_is_a_clear_failure(blend, tmp_path, capsys):
    from native.device import pick_device

    try:
        pick_device("cuda")
        pytest.skip("this machine has a GPU")
    except RuntimeError:
        pass
    assert farm(blend, "--frames", "1-1", "--device", "GPU", "--workers", "1", "--out", tmp_path / "gpu") == 1
    err = capsys.readouterr().err
    assert "no CUDA GPU" in err and len(err.strip().splitlines()) == 1


def test_an_existing_scheduler_renders_the_frames(blend, tmp_path, capsys):
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        assert farm(blend, "--frames", "2-3", "--scheduler", cluster.scheduler_address, "--out", tmp_path / "s") == 0
    assert sorted(p.name for p in (tmp_path / "s" / "frames").iterdir()) == ["frame_00002.exr", "frame_00003.exr"]
