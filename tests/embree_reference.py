"""Embree (embreex) closest hits, the CPU ground truth for traversal tests and benchmarks."""

from __future__ import annotations

import numpy as np
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh


class EmbreeReference:
    """One Embree scene over world-space triangles (float32 positions, triangle index = primID)."""

    def __init__(self, positions: np.ndarray, triangles: np.ndarray):
        self.scene = rtcs.EmbreeScene()
        self.mesh = TriangleMesh(self.scene, positions.astype(np.float32), triangles.astype(np.int32))

    def closest(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(t, triangle) per ray; triangle -1 and t inf for a miss."""
        res = self.scene.run(origins.astype(np.float32), directions.astype(np.float32), output=1)
        tri = res["primID"].astype(np.int64)
        hit = res["geomID"] != -1
        tri = np.where(hit, tri, -1)
        t = np.where(hit, res["tfar"], np.inf)
        return t, tri


FLOAT32_ULP = 2.0 ** -23
EDGE_TOLERANCE_ULPS = 32  # float32 rounding band around an edge inside which either neighbour is a correct hit


def ray_triangle_f64(origins, directions, a, b, c):
    """Float64 plane distance t and how far (absolute, 0 if inside) the plane hit lies outside the triangle."""
    o, d = origins.astype(np.float64), directions.astype(np.float64)
    a, b, c = (x.astype(np.float64) for x in (a, b, c))
    n = np.cross(b - a, c - a)
    denom = np.einsum("ij,ij->i", n, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.einsum("ij,ij->i", n, a - o) / denom
    p = o + t[:, None] * d
    outside = np.zeros(len(t))
    for e0, e1 in ((a, b), (b, c), (c, a)):
        side = np.einsum("ij,ij->i", np.cross(e1 - e0, p - e0), n)
        seg = e1 - e0
        s = np.clip(np.einsum("ij,ij->i", p - e0, seg) / np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-300), 0, 1)
        dist = np.linalg.norm(p - (e0 + s[:, None] * seg), axis=1)
        outside = np.where(side < 0, np.maximum(outside, dist), outside)
    scale = np.max(np.abs(np.stack([a - o, b - o, c - o])), axis=(0, 2))
    tolerance = EDGE_TOLERANCE_ULPS * FLOAT32_ULP * scale
    t = np.where(np.isfinite(t) & (denom != 0), t, np.nan)
    return t, outside, tolerance


def compare_with_embree(positions, triangles, origins, directions, t, tri, rel_tol=1e-5):
    """Agreement with Embree; disagreements are judged in float64 and counted as
    ties (the ray passes within float32 rounding of both triangles, at the same t), Embree errors
    (float64 confirms our hit, or says Embree's triangle is missed or farther), or mismatches."""
    ref_t, ref_tri = EmbreeReference(positions, triangles).closest(origins, directions)
    hit, ref_hit = tri >= 0, ref_tri >= 0
    both = hit & ref_hit
    # Distances err by rounding of the coordinates, not of t: an absolute floor of a few ulps of the scene's
    # magnitude keeps rays that start on a surface (t ~ 1e-7) from counting as disagreements.
    abs_tol = EDGE_TOLERANCE_ULPS * FLOAT32_ULP * float(np.abs(positions).max())
    t_close = np.zeros(len(t), bool)
    t_close[both] = np.abs(t[both] - ref_t[both]) <= rel_tol * np.abs(ref_t[both]) + abs_tol
    agree = (~hit & ~ref_hit) | (both & (tri == ref_tri) & t_close)
    ties = np.zeros(len(t), bool)
    embree_wrong = np.zeros(len(t), bool)
    for i in np.flatnonzero(~agree):
        o, d = origins[i:i + 1], directions[i:i + 1]
        ours = theirs = None
        if hit[i]:
            tt, out, tol = ray_triangle_f64(o, d, *(positions[triangles[tri[i:i + 1], k]] for k in range(3)))
            ours = (tt[0], out[0] <= tol[0] and abs(tt[0] - t[i]) <= rel_tol * abs(tt[0]), out[0] == 0.0)
        if ref_hit[i]:
            tt, out, tol = ray_triangle_f64(o, d, *(positions[triangles[ref_tri[i:i + 1], k]] for k in range(3)))
            theirs = (tt[0], out[0] <= tol[0], out[0] == 0.0)
        if ours is not None and theirs is not None and ours[1] and theirs[1] and \
                abs(ours[0] - theirs[0]) <= rel_tol * abs(theirs[0]):
            ties[i] = True
        elif ours is not None and ours[1] and (theirs is None or not theirs[2] or theirs[0] >= ours[0]):
            embree_wrong[i] = True
        elif ours is None and theirs is not None and not theirs[2]:
            # We miss and float64 puts the ray outside Embree's triangle (a graze past an edge, within
            # float32 rounding of it): the miss is right.
            embree_wrong[i] = True
    mismatches = ~(agree | ties | embree_wrong)
    return {"rays": len(t), "agree": int(agree.sum()), "ties": int(ties.sum()),
            "embree_wrong": int(embree_wrong.sum()), "mismatches": int(mismatches.sum()),
            "hits": int(hit.sum()), "mismatch_index": np.flatnonzero(mismatches)[:10]}
