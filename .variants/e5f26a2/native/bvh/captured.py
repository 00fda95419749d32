"""Rebuilds of one mesh whose vertex and triangle counts stay, as one captured graph: the first rebuild
records the whole build (triangle boxes to the last refit) once, later ones copy the new positions in and
replay it.

Why: a build is a dozen launches, allocations and fills, each some microseconds of Python and driver time
before the GPU sees it, and HLBVH2's kernels on a million triangles take about as long as issuing them.
A replayed graph is one launch; its allocations are the graph's own and keep their addresses (Warp
instantiates with auto-free-on-launch), so each replay rewrites the same arrays.

Only builders that neither read back nor copy from host memory while building can be recorded (a
read-back during a capture would see memory nothing has written yet; a copy from a host buffer is replayed
from that buffer's address, long after it was freed): ``CAPTURABLE_BUILDERS``, held to both by
``tests/native/bvh/test_builders.py::test_one_primitive_leaf_builds_read_nothing_back``. Session 6's
replays built valid but wrong trees (SAH 1836.6 against 60.8) while the centroid bounds still started from
two one-element arrays copied from the host, which a replay re-reads from freed memory; they are device
fills since session 7, and session 8's H100 replayed right trees (GPU test, `bench_rebuild`). The first build is also run directly
before it is recorded, so that Warp's sort and scan size their cached scratch outside the graph.

A recorded HLBVH2 builds its top levels by the level loop (``grid_sah.grid_sah_hierarchy`` sees the
capture): its rounds nest in the graph as a conditional loop, so a replay runs them over every SM without
the host. Grid SAH is not recorded: final renders build each mesh once, and its level loop reads its
overflow check back for meshes of more than 2^16 references.

On the CPU a build runs directly: the CPU backend records launches and fills but runs Warp's radix sort and
scan at once (a test found replays there unsorted), and it has no launch overhead to save.
"""

from __future__ import annotations

import warp as wp

from .builders import build_triangle_bvh
from .layout import Bvh2

CAPTURABLE_BUILDERS = ("lbvh", "hlbvh2")


class CapturedTriangleBuild:
    """``build_triangle_bvh(positions, triangles, builder)`` for one mesh, recorded on its first call and
    replayed after. The tree it returns lives in the graph's arrays: the next ``build`` overwrites it."""

    def __init__(self, triangles: wp.array, vertex_count: int, builder: str, **options):
        """``options``: the builder's keyword options (``build_triangle_bvh``'s), recorded with it."""
        if builder not in CAPTURABLE_BUILDERS:
            raise ValueError(f"builder '{builder}' reads back while it builds and cannot be captured; "
                             f"capturable: {CAPTURABLE_BUILDERS}")
        if int(triangles.shape[0]) < 2:
            raise ValueError("a captured build needs at least two triangles (one is built on the host)")
        self.builder = builder
        self.options = options
        self.device = triangles.device
        self.triangles = triangles  # read by every replay: held here
        self.positions = wp.empty(vertex_count, dtype=wp.vec3, device=self.device)
        self._graph = None
        self._tree: Bvh2 | None = None
        self.builds = 0  # calls of ``build``, on any device
        self.replays = 0  # of them, graph replays (CUDA)

    def build(self, positions: wp.array) -> Bvh2:
        if positions.shape != self.positions.shape:
            raise ValueError(f"captured build: {positions.shape[0]} vertices, recorded for "
                             f"{self.positions.shape[0]}")
        self.builds += 1
        if self.device.is_cpu:
            return build_triangle_bvh(positions, self.triangles, self.builder, **self.options)
        wp.copy(self.positions, positions)
        if self._graph is None:
            # first directly: Warp's sort and scan size their cached scratch outside the graph
            build_triangle_bvh(self.positions, self.triangles, self.builder, **self.options)
            with wp.ScopedCapture(self.device) as capture:
                self._tree = build_triangle_bvh(self.positions, self.triangles, self.builder, **self.options)
            self._graph = capture.graph
        wp.capture_launch(self._graph)
        self.replays += 1
        t = self._tree
        # a fresh object each time: callers may drop or replace its arrays (the pool drops the boxes)
        return Bvh2(t.bounds, t.children, t.prim_order, t.node_parent, t.root_box, t.builder, t.prim_count)

    @property
    def held_bytes(self) -> int:
        """Device bytes this build holds besides the tree's topology (children and parents, which the mesh
        using the tree counts): its copies of the positions and triangles, and the boxes and leaf order the
        graph rewrites. The graph's own temporaries come on top and are not known to Warp's Python side."""
        arrays = [self.positions, self.triangles]
        if self._tree is not None:
            arrays += [self._tree.bounds, self._tree.prim_order, self._tree.root_box]
        return sum(a.capacity for a in arrays if a is not None)

    def release(self) -> None:
        self._graph = self._tree = None
