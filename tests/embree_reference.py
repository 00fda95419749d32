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


def ray_triangle_t_f64(origins, directions, a, b, c):
    """Float64 Moeller-Trumbore distances (nan when the line misses the triangle), to judge ties."""
    o, d = origins.astype(np.float64), directions.astype(np.float64)
    a, b, c = (x.astype(np.float64) for x in (a, b, c))
    e1, e2 = b - a, c - a
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = o - a
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1)
        v = np.einsum("ij,ij->i", d, q) * inv
        t = np.einsum("ij,ij->i", e2, q) * inv
    tol = 1e-6
    ok = (u >= -tol) & (v >= -tol) & (u + v <= 1 + tol) & np.isfinite(t)
    return np.where(ok, t, np.nan)


def compare_with_embree(positions, triangles, origins, directions, t, tri, rel_tol=1e-5):
    """Counts of agreeing rays, genuine ties (different triangle, same t in float64) and mismatches."""
    ref_t, ref_tri = EmbreeReference(positions, triangles).closest(origins, directions)
    hit, ref_hit = tri >= 0, ref_tri >= 0
    same_hit = hit == ref_hit
    both = hit & ref_hit
    same_tri = both & (tri == ref_tri)
    t_ok = np.zeros(len(t), bool)
    t_ok[both] = np.abs(t[both] - ref_t[both]) <= rel_tol * np.maximum(np.abs(ref_t[both]), 1e-30)
    differ = np.flatnonzero(both & (tri != ref_tri))
    ties = np.zeros(len(t), bool)
    if len(differ):
        ours = ray_triangle_t_f64(origins[differ], directions[differ], *(positions[triangles[tri[differ], k]] for k in range(3)))
        theirs = ray_triangle_t_f64(origins[differ], directions[differ],
                                    *(positions[triangles[ref_tri[differ], k]] for k in range(3)))
        ties[differ] = np.isfinite(ours) & np.isfinite(theirs) & (np.abs(ours - theirs) <= rel_tol * np.abs(theirs))
    # Embree is not watertight: a miss of Embree's that we hit is acceptable when float64 confirms our hit.
    only_ours = np.flatnonzero(hit & ~ref_hit)
    confirmed = np.zeros(len(t), bool)
    if len(only_ours):
        t64 = ray_triangle_t_f64(origins[only_ours], directions[only_ours],
                                 *(positions[triangles[tri[only_ours], k]] for k in range(3)))
        confirmed[only_ours] = np.abs(t64 - t[only_ours]) <= rel_tol * np.abs(t64)
    agree = (same_hit & ~both) | (same_tri & t_ok)
    mismatches = ~(agree | ties | confirmed)
    return {"rays": len(t), "agree": int(agree.sum()), "ties": int(ties.sum()),
            "embree_leaks": int(confirmed.sum()), "mismatches": int(mismatches.sum()),
            "hits": int(hit.sum()), "mismatch_index": np.flatnonzero(mismatches)[:10]}
