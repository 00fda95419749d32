"""How many consecutive frames a farm task renders.

A task pays a start-up once (its process importing the core, loading kernels, the first frame's export and full
BVH builds: ``startup_s``) and then ``frame_s`` a frame, with the frame-to-frame reuse that makes Lantern fast on
animation. Longer chunks amortise the start-up; shorter ones balance the workers and lose less when a worker dies
(its chunk is retried from its first unfinished frame, so a loss costs at most that chunk's start-up again plus the
frame in flight). The makespan of ``frames`` over ``workers``, chunks of ``k``:

    T(k) = ceil(ceil(frames / k) / workers) * (startup_s + k * frame_s)

``chunk_size`` takes the k with the least T, the shortest among ties (more, smaller tasks: better balance and
cheaper retries at no cost in the model).
"""

from __future__ import annotations

import math


def makespan(frames: int, workers: int, k: int, startup_s: float, frame_s: float) -> float:
    chunks = math.ceil(frames / k)
    return math.ceil(chunks / max(workers, 1)) * (startup_s + k * frame_s)


def chunk_size(frames: int, workers: int, startup_s: float, frame_s: float) -> int:
    if frames <= 0:
        raise ValueError("no frames to render")
    return min(range(1, frames + 1), key=lambda k: (makespan(frames, workers, k, startup_s, frame_s), k))


def chunks(first: int, last: int, size: int) -> list[tuple[int, int]]:
    """Inclusive frame ranges of ``size`` frames (the last shorter) covering first..last."""
    return [(a, min(a + size - 1, last)) for a in range(first, last + 1, size)]
