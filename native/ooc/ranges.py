"""numpy over many ranges at once: the page builder's and writer's one idiom (a range a treelet, a page, a
leaf), where a Python loop over 100M triangles' ranges would take minutes."""

from __future__ import annotations

import numpy as np


def spans(starts: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The indices of the ranges [starts, starts + lengths) one after another, and where each range begins in
    that list (numpy's concatenated aranges)."""
    lengths = np.asarray(lengths, np.int64)
    offsets = np.cumsum(lengths) - lengths
    index = np.arange(int(lengths.sum()), dtype=np.int64) - np.repeat(offsets - np.asarray(starts, np.int64), lengths)
    return index, offsets


def id_range(ids: np.ndarray, start, count):
    """The lowest and highest of ``ids`` in each range [start, start + count) (counts above 0)."""
    index, offsets = spans(start, count)
    picked = ids[index]
    return np.minimum.reduceat(picked, offsets), np.maximum.reduceat(picked, offsets)
