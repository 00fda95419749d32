"""The farm's scheduler side on Dask distributed: a ``LocalCluster`` of worker processes on this machine, or an
existing cluster (``scheduler``), fed one task a chunk of consecutive frames (``plan``). A task that fails or whose
worker is lost is retried elsewhere (Dask's ``retries``) and resumes at its first unfinished frame (``chunk``);
frames already on disk are never rendered again, so re-running after an interruption renders only the missing
ones. Progress is a tqdm bar with the ETA, a line a frame as it lands, and a summary.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from .chunk import image_path, render_chunk, scene_path
from .plan import chunk_size, chunks

RETRIES = 3  # a chunk's tries beyond the first (a lost worker's chunk starts again elsewhere)
# The chunk-size model's defaults (this CPU, the demo-sized scenes: a task's start-up against a frame).
STARTUP_S, FRAME_S = 3.0, 1.0


@dataclass
class FarmReport:
    frames: list[int] = field(default_factory=list)  # rendered this run
    skipped: list[int] = field(default_factory=list)  # already on disk
    chunk: int = 0
    seconds: float = 0.0
    dashboard: str = ""
    rows: list[dict] = field(default_factory=list)


def missing_frames(images: Path, first: int, last: int) -> list[int]:
    return [f for f in range(first, last + 1) if not image_path(images, f).exists()]


def render_farm(scenes: str, images: str, first: int, last: int, workers: int = 2, scheduler: str | None = None,
                device: str = "cpu", builder: str = "hlbvh2", chunk: int | None = None, progress: bool = True,
                client=None, on_start=None, task=None) -> FarmReport:
    """Render frames first..last of the exported animation in ``scenes`` into ``images``. ``on_start(link)``
    is told the Dask dashboard's address once the cluster is up. ``task``: what renders a chunk, called as
    ``render_chunk`` is (default: ``render_chunk`` over scene files; the add-on's ``render_blend_chunk``
    exports from a .blend in each worker, ``scenes`` then being the .blend)."""
    from distributed import Client, LocalCluster, as_completed

    scenes, images = Path(scenes), Path(images)
    if task is None:
        task = render_chunk
        for frame in range(first, last + 1):
            if not scene_path(scenes, frame).exists():
                raise FileNotFoundError(f"frame {frame}: no scene file {scene_path(scenes, frame)} (export it first)")
    report = FarmReport()
    todo = missing_frames(images, first, last)
    report.skipped = [f for f in range(first, last + 1) if f not in todo]
    if not todo:
        return report
    start = time.perf_counter()
    own = client is None
    cluster = None
    if own:
        if scheduler is None:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0")
            client = Client(cluster)
        else:
            client = Client(scheduler, timeout="10s")
    try:
        report.dashboard = client.dashboard_link or ""
        if on_start is not None:
            on_start(report.dashboard)
        workers_now = max(1, len(client.scheduler_info()["workers"]))
        report.chunk = chunk or chunk_size(len(todo), workers_now, STARTUP_S, FRAME_S)
        ranges = _ranges(todo, report.chunk)
        # Worker processes of one machine share its cores: a LocalCluster's each take their share.
        threads = max(1, (os.cpu_count() or 1) // workers_now) if cluster is not None else None
        futures = [client.submit(task, str(scenes), str(images), a, b, device, builder, threads,
                                 retries=RETRIES, key=f"lantern-frames-{a}-{b}", pure=False) for a, b in ranges]
        bar = _bar(len(todo), progress)
        for future in as_completed(futures):
            try:
                rows = future.result()
            except Exception as e:  # its tries used up; the frames other chunks finished stay on disk
                raise RuntimeError(f"frames {future.key.split('-', 2)[-1]}: {type(e).__name__}: {e}") from None
            for row in rows:
                report.rows.append(row)
                report.frames.append(row["frame"])
                if bar is not None:
                    bar.write(f"Lantern frame {row['frame']}: {row['modes']}, {row['samples']} samples, "
                              f"{row['seconds']:.2f} s (worker {row['worker']})")
                    bar.update(1)
        if bar is not None:
            bar.close()
    finally:
        if own:
            client.close()
            if cluster is not None:
                cluster.close()
    report.frames.sort()
    report.seconds = time.perf_counter() - start
    return report


def _ranges(frames: list[int], size: int) -> list[tuple[int, int]]:
    """Chunks of consecutive missing frames (a gap starts a new chunk)."""
    runs, start = [], frames[0]
    for a, b in zip(frames, frames[1:] + [None]):
        if b != a + 1:
            runs.append((start, a))
            start = b
    return [r for a, b in runs for r in chunks(a, b, size)]


def _bar(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc="Lantern farm")
