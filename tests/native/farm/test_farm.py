"""The render farm on Dask (native/farm): a LocalCluster of two worker processes renders a short animation in
chunks, frame for frame what one process renders; a worker killed mid-chunk has its frames finished elsewhere,
none written twice or left half-written; a re-run renders only the missing frames; the chunk-size model."""

from __future__ import annotations

import os

import numpy as np
import pytest

pytest.importorskip("distributed")

from native.farm.chunk import image_path, render_chunk, scene_path  # noqa: E402
from native.farm.plan import chunk_size, chunks, makespan  # noqa: E402
from native.farm.run import render_farm  # noqa: E402
from native.imageio import read_image  # noqa: E402
from native.scene import MeshArrays, save_scene  # noqa: E402
from native.scene.procedural import cornell_box, displaced_grid  # noqa: E402

FRAMES = 6


def export_animation(folder):
    """A Cornell box whose block turns and whose floor sheet ripples: rigid and deforming frames."""
    p, t = displaced_grid(12, seed=1)
    folder.mkdir(parents=True, exist_ok=True)
    for frame in range(1, FRAMES + 1):
        scene = cornell_box(24, 24, 4)
        sheet = p.copy()
        sheet[:, 2] = 0.05 + 0.04 * np.sin(4.0 * sheet[:, 0] + 0.7 * frame)
        sheet[:, :2] *= 0.6
        n = len(scene.meshes)
        turn = np.eye(4)
        c, s = np.cos(0.2 * frame), np.sin(0.2 * frame)
        turn[:2, :2] = [[c, -s], [s, c]]
        transforms = np.array(scene.instance_to_world, np.float64)
        transforms[2] = (turn @ np.vstack([transforms[2], [0, 0, 0, 1]]))[:3]  # the tall block turns
        scene = scene.replace(
            meshes=list(scene.meshes) + [MeshArrays("sheet", sheet.astype(np.float32), t, np.zeros(len(t), np.int32))],
            instance_to_world=np.concatenate([transforms, np.eye(4)[None, :3]]).astype(np.float32),
            instance_mesh=np.concatenate([scene.instance_mesh, [n]]).astype(np.int32))
        save_scene(scene, scene_path(folder, frame))


@pytest.fixture(scope="module")
def animation(tmp_path_factory):
    root = tmp_path_factory.mktemp("farm")
    export_animation(root / "scenes")
    reference = root / "reference"
    render_chunk(str(root / "scenes"), str(reference), 1, FRAMES)  # one process, one renderer, every frame
    return root


def frames_equal(a, b):
    return all(np.array_equal(read_image(str(image_path(a, f))), read_image(str(image_path(b, f))))
               for f in range(1, FRAMES + 1))


@pytest.fixture(scope="module")
def cluster():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as c, \
            Client(c) as client:
        yield client


def test_two_workers_render_the_single_process_frames(animation, cluster):
    out = animation / "two_workers"
    report = render_farm(str(animation / "scenes"), str(out), 1, FRAMES, chunk=2, progress=False, client=cluster)
    assert report.frames == list(range(1, FRAMES + 1)) and report.skipped == []
    assert len({row["worker"] for row in report.rows}) == 2  # both workers took chunks
    assert frames_equal(out, animation / "reference")


def test_a_rerun_renders_only_the_missing_frames(animation, cluster):
    out = animation / "rerun"
    render_farm(str(animation / "scenes"), str(out), 1, FRAMES, chunk=3, progress=False, client=cluster)
    for frame in (2, 5):
        image_path(out, frame).unlink()
    report = render_farm(str(animation / "scenes"), str(out), 1, FRAMES, chunk=3, progress=False, client=cluster)
    assert report.frames == [2, 5] and report.skipped == [1, 3, 4, 6]
    assert frames_equal(out, animation / "reference")


def die_at(frame_to_die: int, marker: str):
    """Patch, in a worker, the renderer's image write so that the process dies (once) before the frame."""
    import native.farm.chunk as chunk

    original = chunk.write_atomically

    def write(path, image):
        if path.name == f"frame_{frame_to_die:05d}.exr" and not os.path.exists(marker):
            open(marker, "w").close()
            os._exit(1)  # the worker process dies mid-chunk, the frame unwritten
        original(path, image)

    chunk.write_atomically = write


def test_a_killed_worker_s_chunk_is_finished_elsewhere(animation, cluster):
    out = animation / "killed"
    marker = str(animation / "died")
    cluster.run(die_at, 3, marker)  # every worker, so whichever takes frame 3 dies there
    report = render_farm(str(animation / "scenes"), str(out), 1, FRAMES, chunk=FRAMES, progress=False,
                         client=cluster)
    assert os.path.exists(marker)  # a worker did die
    assert report.frames == [3, 4, 5, 6]  # the retry resumed at the first unfinished frame: 1 and 2 were on disk
    assert not [p for p in out.iterdir() if "partial" in p.name]
    assert frames_equal(out, animation / "reference")


def test_the_chunk_size_balances_start_up_against_frames():
    assert chunk_size(240, 4, 30.0, 1.0) == 60  # a costly start-up: one chunk a worker
    assert chunk_size(240, 4, 0.5, 1.0) <= 60 and makespan(240, 4, chunk_size(240, 4, 0.5, 1.0), 0.5, 1.0) <= 60.5
    assert chunks(1, 10, 4) == [(1, 4), (5, 8), (9, 10)]
    with pytest.raises(ValueError):
        chunk_size(0, 2, 1.0, 1.0)


def test_a_missing_scene_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="frame 1"):
        render_farm(str(tmp_path / "none"), str(tmp_path / "out"), 1, 2, progress=False)


def disk_full_at(frame_full: int):
    """Patch, in a worker, the image write so that the disk is full from frame ``frame_full`` on."""
    import errno

    import native.farm.chunk as chunk

    original = chunk.write_atomically

    def write(path, image):
        if int(path.stem.split("_")[1]) >= frame_full:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        original(path, image)

    chunk.write_atomically = write


def test_a_full_disk_is_a_clear_failure_that_keeps_the_finished_frames(animation):
    from distributed import Client, LocalCluster

    out = animation / "full"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as c, \
            Client(c) as client:
        client.run(disk_full_at, 4)
        with pytest.raises(RuntimeError, match="No space left on device"):
            render_farm(str(animation / "scenes"), str(out), 1, FRAMES, chunk=FRAMES, progress=False, client=client)
    assert sorted(p.name for p in out.iterdir()) == [f"frame_0000{i}.exr" for i in (1, 2, 3)]
