"""A CPU reference builder of our own for BVH quality: top-down binned SAH in float64 over centroids
(32 bins per axis at every node, all three axes), leaves of one primitive; returns its SAH cost with the
same constants as ``native.bvh.layout.sah_cost``."""

from __future__ import annotations

import numpy as np

from native.bvh.layout import SAH_INTERSECTION_COST, SAH_TRAVERSAL_COST, surface_area

BINS = 32


def binned_sah_reference_cost(lo: np.ndarray, hi: np.ndarray) -> float:
    root_area = surface_area(lo.min(0), hi.max(0))
    total = 0.0
    stack = [np.arange(len(lo))]
    while stack:
        idx = stack.pop()
        box_area = surface_area(lo[idx].min(0), hi[idx].max(0))
        if len(idx) == 1:
            total += SAH_INTERSECTION_COST * box_area
            continue
        total += SAH_TRAVERSAL_COST * box_area
        left = _best_split(lo[idx], hi[idx])
        stack += [idx[left], idx[~left]]
    return total / root_area


def _best_split(lo, hi) -> np.ndarray:
    c = 0.5 * (lo + hi)
    best, best_mask = np.inf, None
    for axis in range(3):
        cmin, cmax = c[:, axis].min(), c[:, axis].max()
        if cmax <= cmin:
            continue
        b = np.minimum(((c[:, axis] - cmin) / (cmax - cmin) * BINS).astype(int), BINS - 1)
        for k in range(1, BINS):
            mask = b < k
            nl = int(mask.sum())
            if nl == 0 or nl == len(b):
                continue
            cost = (surface_area(lo[mask].min(0), hi[mask].max(0)) * nl
                    + surface_area(lo[~mask].min(0), hi[~mask].max(0)) * (len(b) - nl))
            if cost < best:
                best, best_mask = cost, mask
    if best_mask is None:  # all centroids equal: halve
        best_mask = np.arange(len(lo)) < len(lo) // 2
    return best_mask
