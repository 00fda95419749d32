"""The device-side geometry of one scene, kept from frame to frame: per-mesh vertex and triangle
buffers, per-mesh BVHs (bottom level), the top-level BVH over instances, and per-triangle shading data (what
it keeps per mesh, ``MeshSlot``, and reports per frame, ``FrameStats``, are in ``mesh_slot.py``).

This module owns every geometry buffer. Meshes live concatenated in pool arrays; each ``MeshSlot``
holds views into them, so a refit writes straight into what the tracer reads. Per frame, each mesh's
``ChangeKind`` decides the work (Cycles' ``device_update_bvh`` in spirit):
  unchanged → nothing (``rigid`` when only its instances moved: the top level serves it); shading → the
  per-triangle shading arrays again, no BVH work; positions → upload + refit, then the cost model of
  ``update_policy`` picks refit, restructure (rotations of the refit tree, ``bvh/rotations.py``), a local
  rebuild of its exploded subtrees (``bvh/local_rebuild.py``), a rebuild over the mesh's triangle clusters
  (``bvh/clusters.py``, computed the first time and kept while the topology holds) or a full rebuild,
  whichever costs least in update plus expected trace time; topology/added → rebuild. A mesh fully rebuilt
  again and again (same vertex and triangle counts) replays a captured build from its second such rebuild on
  (``CAPTURE_REBUILDS``).
The top level is rebuilt every frame: it is small next to the meshes.
"""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager

import numpy as np
import warp as wp

from ..bvh import Bvh2, build_bvh, build_triangle_bvh, refit_bottom_up, triangle_bounds
from ..bvh.builders import check_builder
from ..bvh.captured import CAPTURABLE_BUILDERS, CapturedTriangleBuild
from ..bvh.clusters import DeviceClusters, build_cluster_bvh, cluster_triangles, topology_signature
from ..bvh.local_rebuild import (MIN_SUBTREE_PRIMS, find_exploded, rebuild_subtrees, refresh_references,
                                 subtree_references, value_of_excess)
from ..bvh.rotations import rotate_tree
from ..bvh.scratch import release_scratch, scratch_bytes
from ..bvh.triangle_split import reference_boxes
from ..bvh.refit import queue_sah_total, sah_cost_on_device, sah_from_total, tree_depth
from ..bvh import wide
from ..bvh.wide import collapse_to_wide, refresh_wide
from ..errors import SceneError
from ..scene import ChangeKind, MeshArrays, SceneArrays
from ..trace import SceneGeometry
from ..trace.traverse import STACK_SIZE
from .geometry_kernels import affine_inverse, compute_instance_bounds, gather_leaf_vertices, half_area
from .mesh_slot import FrameStats, MeshSlot, NoTree, root_excess
from .ray_share import camera_coverage
from .shading_upload import ShadingUpload
from .update_policy import (FORECAST_MARGIN, MAX_PROBE_FRAMES, PROBE_FRAMES, LocalForecast, MeshDecision,
                            UpdateCosts, choose)


# A mesh whose refits keep degrading rebuilds with the same counts every few frames: from its second such
# rebuild on, the build is one captured graph replayed (``bvh/captured.py``) instead of a dozen launches and
# allocations issued from Python. H100, session 8: dragon lbvh 1.09 -> 0.38 ms, hlbvh2 3.99 -> 2.29; grid12m
# 6.32 -> 3.57 and 10.50 -> 7.47. The graph keeps the build's temporaries for the next replay, so only meshes
# that have rebuilt so once already get one. (New positions are uploaded from pageable memory: a page-locked
# staging copy measured no faster, H100 session 8: refit frames 3.33 / 3.13 ms pinned, 3.00 / 3.09 pageable.)


class GeometryPool:
    """All geometry of one scene on one device. ``update`` applies a frame; ``view`` is what kernels read."""

    def __init__(self, device: wp.Device, builder: str = "hlbvh2", profile_stages: bool = False):
        """``profile_stages``: synchronise around each stage of an update and add its wall time to
        ``stage_seconds`` (for benchmarks: the synchronisations cost what they measure, a little)."""
        self.device = device
        self.stage_seconds: dict[str, float] | None = defaultdict(float) if profile_stages else None
        check_builder(builder)
        self.builder = builder
        self.slots: dict[str, MeshSlot] = {}
        self.order: list[str] = []
        self.geometry: SceneGeometry | None = None
        self._pool: dict[str, wp.array] = {}
        self._offsets: dict[str, wp.array] = {}
        self._tlas: Bvh2 | None = None
        self._instances: dict[str, wp.array] = {}
        self._shading = ShadingUpload(device)
        self._instance_key: tuple | None = None  # (packed mesh order, instance meshes, transforms) of the top level
        self._instance_boxes: tuple | None = None  # instance world boxes (lo, hi) the top level is built over
        self.costs = UpdateCosts.for_device(device.is_cuda, builder)  # the update policy's model
        # For benchmarks and tests: every deformed mesh takes this mode ("refit", "clusters", "rebuild")
        # whatever the model says (the decision still logs the model's numbers). None: the model decides.
        self.forced_mode: str | None = None
        self._instance_signature: tuple | None = None  # last frame's (mesh keys, instance meshes, transforms)
        # Meshes whose trees are the paged layer's (the renderer chooses them: render/paged_layer.py); their
        # slots keep vertices and triangles for shading, and the top level leaves their instances out.
        self.paged_keys: set[str] = set()
        self._resident_instances = 0
        self.spawn_offsets: dict[str, float] = {}  # mesh key -> SceneGeometry.mesh_spawn_offset (paged meshes)

    # -- per mesh --------------------------------------------------------------------------------
    def _build_slot(self, mesh: MeshArrays) -> MeshSlot:
        positions = wp.array(mesh.positions, dtype=wp.vec3, device=self.device)
        triangles = wp.array(mesh.triangles.astype(np.int32), dtype=wp.vec3i, device=self.device)
        tree = build_triangle_bvh(positions, triangles.view(wp.int32), self.builder)
        slot = self._slot_for_tree(mesh, positions, triangles, tree)
        slot.sah_full = slot.sah_after_build
        return slot

    def _paged_slot(self, mesh: MeshArrays) -> MeshSlot:
        positions = wp.array(mesh.positions, dtype=wp.vec3, device=self.device)
        triangles = wp.array(mesh.triangles.astype(np.int32), dtype=wp.vec3i, device=self.device)
        none = NoTree(self.device)
        return MeshSlot(mesh.key, len(mesh.positions), mesh.triangle_count, none, none, positions, triangles,
                        wp.zeros(0, dtype=wp.vec4, device=self.device), 0.0, mesh.corner_normals is not None,
                        paged=True)

    def _cluster_slot(self, slot: MeshSlot, mesh: MeshArrays) -> MeshSlot:
        """A deformed mesh rebuilt over its triangle clusters (clustered first, at this frame's pose, when
        it has none for its topology), over the positions its refit uploaded."""
        clusters = slot.clusters
        if clusters is None or clusters.signature != topology_signature(mesh.triangles):
            clusters = DeviceClusters(cluster_triangles(mesh.positions, mesh.triangles, device=self.device),
                                      self.device)
        lo, hi = triangle_bounds(slot.positions, slot.triangles.view(wp.int32))
        tree = build_cluster_bvh(lo, hi, clusters)
        rebuilt = self._slot_for_tree(mesh, slot.positions, slot.triangles, tree)
        rebuilt.clusters, rebuilt.sah_full, rebuilt.captured = clusters, slot.sah_full, slot.captured
        rebuilt.rebuilds, rebuilt.share = slot.rebuilds, slot.share
        rebuilt.frames_since_full, rebuilt.probe_interval = slot.frames_since_full + 1, slot.probe_interval
        rebuilt.cluster_ratio = rebuilt.sah_after_build / max(slot.sah_full, 1e-30)
        return rebuilt

    def _rebuild_slot(self, slot: MeshSlot, mesh: MeshArrays) -> MeshSlot:
        """A degraded refit mesh built again over the positions its refit uploaded (same counts): directly
        the first time, then by replaying its captured build."""
        capture = self.builder in CAPTURABLE_BUILDERS and slot.triangle_count >= 2 and slot.rebuilds >= 1
        if capture and slot.captured is None:
            # Its own copy of the triangles: the pool's array is replaced by the next repack, and the graph
            # reads the address it was recorded with.
            slot.captured = CapturedTriangleBuild(wp.clone(slot.triangles.view(wp.int32)), slot.vertex_count,
                                                  self.builder)
        if capture:
            tree = slot.captured.build(slot.positions)
        else:
            tree = build_triangle_bvh(slot.positions, slot.triangles.view(wp.int32), self.builder)
        rebuilt = self._slot_for_tree(mesh, slot.positions, slot.triangles, tree)
        rebuilt.rebuilds, rebuilt.captured = slot.rebuilds + 1, slot.captured
        rebuilt.clusters, rebuilt.cluster_ratio, rebuilt.share = slot.clusters, slot.cluster_ratio, slot.share
        rebuilt.sah_full = rebuilt.sah_after_build
        rebuilt.probe_interval = slot.probe_interval
        if slot.probed_refit_sah is not None:  # a probe: did a fresh tree beat the refit one?
            gained = rebuilt.sah_full < slot.probed_refit_sah * (1.0 - FORECAST_MARGIN)
            rebuilt.probe_interval = PROBE_FRAMES if gained else min(2 * slot.probe_interval, MAX_PROBE_FRAMES)
        return rebuilt

    def _improved_slot(self, slot: MeshSlot, mesh: MeshArrays, mode: str) -> MeshSlot:
        """A refit tree improved in place, its nodes and leaves reused: rotated (``restructure``) or with its
        exploded subtrees rebuilt (``local``); every node keeps the quality it was built with, except those
        rebuilt."""
        tree, reference = slot.bvh, slot.reference
        if mode == "restructure":
            with self._stage("restructure: rotations"):
                rotate_tree(tree, reference=reference)
        else:
            lo, hi = slot.frame_boxes
            split = tree.split_references
            with self._stage("local: rebuild and splice"):
                segment = rebuild_subtrees(tree, slot.exploded, lo, hi, self.builder,
                                           None if split is None else split.leaf_references)
                refresh_references(tree, reference, segment)
        with self._stage(f"{mode}: wide collapse, leaves, SAH"):
            improved = self._slot_for_tree(mesh, slot.positions, slot.triangles, tree, reference)
        for name in ("clusters", "sah_full", "captured", "rebuilds", "share", "probe_interval", "cluster_ratio",
                     "rotation_gain", "root_reference"):
            setattr(improved, name, getattr(slot, name))
        improved.frames_since_full = slot.frames_since_full + 1
        # A full build at this pose would be at least as good as the improved tree: the forecast follows it down.
        improved.sah_full = min(slot.sah_full, improved.sah_after_build)
        if mode == "restructure" and slot.sah_now > 0:
            improved.rotation_gain = max(0.0, 1.0 - improved.sah_after_build / slot.sah_now)
        return improved

    def _slot_for_tree(self, mesh: MeshArrays, positions: wp.array, triangles: wp.array, tree: Bvh2,
                       reference: wp.array | None = None) -> MeshSlot:
        """A slot over ``tree`` (its binary boxes present): the wide copy, leaf triangles, SAH, and each node's
        quality as built (``reference``: the one a restructured tree keeps instead)."""
        leaf_vertices = wp.empty(3 * int(tree.prim_order.shape[0]), dtype=wp.vec4, device=self.device)
        wide_tree = collapse_to_wide(tree)
        pushes = wide.WIDTH - 1  # the children not visited first
        slot = MeshSlot(mesh.key, len(mesh.positions), mesh.triangle_count, tree, wide_tree, positions, triangles,
                        leaf_vertices, sah_cost_on_device(tree), mesh.corner_normals is not None)
        slot.sah_now = slot.sah_after_build
        _gather_leaf_vertices(slot)
        slot.depth = pushes * slot.wide.depth  # stack entries a ray can push in this mesh
        if reference is None:  # a fresh tree: its own quality is the reference (one read-back of the root's)
            slot.reference = subtree_references(tree)
            slot.root_reference = tuple(float(x) for x in slot.reference[0:2].numpy())
        else:
            slot.reference = reference
        # The tracer reads the wide copy of the boxes: the binary ones (48 B per node) are rebuilt only
        # while a refit needs them.
        tree.bounds = None
        return slot

    @contextmanager
    def _stage(self, name: str):
        """Times the enclosed work as stage ``name`` when profiling (device synchronised on both sides)."""
        if self.stage_seconds is None:
            yield
            return
        wp.synchronize_device(self.device)
        start = time.perf_counter()
        yield
        wp.synchronize_device(self.device)
        self.stage_seconds[name] += time.perf_counter() - start

    def _refit_slot(self, slot: MeshSlot, mesh: MeshArrays, sah_totals: wp.array, index: int) -> None:
        """Upload new positions and refit; the refit tree's SAH sum and leaf surface are queued into
        ``sah_totals[0 or 1, index]`` for ``_decide`` to read back with every other refit mesh's at once."""
        with self._stage("refit: upload positions"):
            slot.positions.assign(mesh.positions)
        split = slot.bvh.split_references
        with self._stage("refit: triangle boxes"):
            if split is None:
                lo, hi = triangle_bounds(slot.positions, slot.triangles.view(wp.int32))
            else:  # the moved triangles cut into the pieces the build made (bvh/triangle_split.py)
                lo, hi = reference_boxes(slot.positions, slot.triangles.view(wp.int32), split)
        with self._stage("refit: binary tree"):
            slot.bvh.bounds = wp.empty((3 * slot.bvh.node_count, 4), dtype=float, device=self.device)
            refit_bottom_up(slot.bvh, lo, hi, leaf_order=None if split is None else split.leaf_references)
        with self._stage("refit: wide boxes"):
            refresh_wide(slot.bvh, slot.wide)
        with self._stage("refit: leaf triangles"):
            _gather_leaf_vertices(slot)
        with self._stage("refit: SAH sum"):
            queue_sah_total(slot.bvh, sah_totals[0], index, sah_totals[1])
        slot.frame_boxes = (lo, hi)  # (the binary boxes too: restructure and local rebuild start from them)

    def _decide(self, refit: list[tuple[MeshArrays, MeshSlot, int]], sah_totals: wp.array,
                scene: SceneArrays) -> list[MeshDecision]:
        """The update policy's choice for every refit mesh: one read-back of every refit mesh's SAH sum and of
        the pool's root boxes per frame, not two per mesh (each a synchronisation on a GPU)."""
        if not refit:
            return []
        s = scene.settings
        pixel_samples = s.width * s.height * s.samples
        with self._stage("refit: SAH check (read back)"):
            totals = sah_totals.numpy()
            boxes = self._pool["root_boxes"].numpy().reshape(-1, 2, 3).astype(np.float64)
        row = {k: i for i, k in enumerate(self.order)}  # the packed order the root boxes are in
        area = half_area  # (half areas: only their ratio is used)
        scene_area = area(boxes[:, 0].min(axis=0), boxes[:, 1].max(axis=0))
        decisions = []
        for mesh, slot, index in refit:
            box = boxes[row[mesh.key]]
            slot.sah_now = sah_from_total(totals[0, index], box, slot.bvh.prim_count)
            slot.root_excess = root_excess(slot.root_reference, totals[0, index], totals[1, index])
            geometric = min(1.0, area(box[0], box[1]) / scene_area) if scene_area > 0 else 1.0
            slot.share = max(geometric, camera_coverage(scene, index, box))  # (render/ray_share.py)
            decision = choose(mesh.key, slot.triangle_count, slot.sah_now, slot.sah_full, slot.cluster_ratio,
                              slot.clusters is not None, slot.share, pixel_samples, self.costs,
                              slot.rotation_gain, slot.sah_after_build,
                              self._local_forecast(slot, box, pixel_samples))
            stale = slot.frames_since_full >= slot.probe_interval
            # A probe may cost at most the frame's trace time of the refit tree: a 1M-triangle grid-SAH build
            # (3 s on this CPU) to refresh the forecast of a 0.25 s frame is not worth it.
            affordable = self.costs.seconds("rebuild", slot.triangle_count) <= decision.seconds["refit"]
            if decision.mode != "rebuild" and self.forced_mode is None and stale and affordable:
                decision.mode, decision.probe = "rebuild", True
                slot.probed_refit_sah = slot.sah_now
            decision.mode = self.forced_mode or decision.mode
            if decision.mode == "local" and slot.exploded is None:
                decision.mode = "refit"  # (forced, but no subtree exploded: nothing to rebuild)
            decisions.append(decision)
        return decisions

    def _local_forecast(self, slot: MeshSlot, root_box: np.ndarray, pixel_samples: int) -> LocalForecast | None:
        """The subtrees of a refit tree whose local rebuild pays for itself this frame (``bvh/local_rebuild``'s
        knapsack, with the policy's trace and build constants), kept on the slot for the rebuild."""
        slot.exploded = None
        if slot.triangle_count < 4 * MIN_SUBTREE_PRIMS:
            return None
        forced = self.forced_mode == "local"  # (benchmarks, tests: any subtree with an excess at all)
        seconds_per_sah = 1.0 if forced else self.costs.trace_per_sah * pixel_samples * slot.share
        per_prim = 0.0 if forced else self.costs.per_triangle["rebuild"]
        # The whole tree's excess, from the refit's own sums, bounds what the subtrees' can be worth (parts
        # that improved aside): below one subtree's launches, no search.
        if not forced and slot.root_excess * value_of_excess(seconds_per_sah, root_box) < self.costs.fixed.get(
                "subtree", 0.0):
            return None
        with self._stage("local: find exploded subtrees"):
            slot.exploded = find_exploded(slot.bvh, slot.reference, value_of_excess(seconds_per_sah, root_box),
                                          per_prim, 0.0 if forced else self.costs.fixed.get("subtree", 0.0))
        if len(slot.exploded.roots) == 0:
            return None
        return LocalForecast(slot.exploded.sah_saving(root_box), slot.exploded.primitives, len(slot.exploded.roots))

    def _timed_mode(self, mode: str, triangles: int, work):
        """Run one mesh's update ``work`` and feed its wall time to the cost model."""
        wp.synchronize_device(self.device)
        start = time.perf_counter()
        result = work()
        wp.synchronize_device(self.device)
        self.costs.observe_update(mode, triangles, time.perf_counter() - start)
        return result

    def weighted_sah(self) -> float:
        """The scene's sum over meshes of share x SAH: what the trace time is fitted against."""
        return sum(s.share * s.sah_now for s in self.slots.values())

    def observe_render(self, seconds: float, pixel_samples: int) -> None:
        self.costs.observe_render(seconds, pixel_samples, self.weighted_sah())

    # -- per frame -------------------------------------------------------------------------------
    def update(self, scene: SceneArrays) -> FrameStats:
        stats = FrameStats()
        start = time.perf_counter()
        keys = [m.key for m in scene.meshes]
        for key in list(self.slots):
            if key not in keys:
                del self.slots[key]
                stats.removed.append(key)
        repack = bool(stats.removed) or keys != self.order
        sah_totals = wp.zeros((2, max(len(scene.meshes), 1)), dtype=wp.float64, device=self.device)
        refit: list[tuple[MeshArrays, MeshSlot, int]] = []
        moved = self._instances_moved(scene)
        for index, mesh in enumerate(scene.meshes):
            slot = self.slots.get(mesh.key)
            changed_shape = slot is not None and (slot.vertex_count != len(mesh.positions)
                                                  or slot.triangle_count != mesh.triangle_count)
            if mesh.key in self.paged_keys:
                if slot is None or not slot.paged or mesh.change != ChangeKind.UNCHANGED or changed_shape:
                    self.slots[mesh.key] = self._paged_slot(mesh)
                    repack = True
                stats.paged.append(mesh.key)
                continue
            if slot is None or slot.paged or mesh.change in (ChangeKind.TOPOLOGY, ChangeKind.ADDED) or changed_shape:
                self.slots[mesh.key] = self._build_slot(mesh)
                stats.built.append(mesh.key)
                repack = True
            elif mesh.change == ChangeKind.POSITIONS:
                self._timed_mode("refit", slot.triangle_count,
                                 lambda: self._refit_slot(slot, mesh, sah_totals, index))
                refit.append((mesh, slot, index))
            else:
                (stats.rigid if mesh.key in moved else stats.unchanged).append(mesh.key)
        stats.decisions = self._decide(refit, sah_totals, scene)
        for (mesh, slot, index), decision in zip(refit, stats.decisions):
            if decision.mode == "rebuild":
                self.slots[mesh.key] = self._timed_mode("rebuild", slot.triangle_count,
                                                        lambda: self._rebuild_slot(slot, mesh))
                stats.built.append(mesh.key)
                repack = True
            elif decision.mode in ("restructure", "local"):
                work = lambda: self._improved_slot(slot, mesh, decision.mode)
                # (a local rebuild's time is the builder's, already measured by full rebuilds: not observed)
                self.slots[mesh.key] = self._timed_mode("restructure", slot.triangle_count, work) \
                    if decision.mode == "restructure" else work()
                (stats.restructured if decision.mode == "restructure" else stats.local).append(mesh.key)
                repack = True
            elif decision.mode == "clusters":
                first_time = slot.clusters is None
                work = lambda: self._cluster_slot(slot, mesh)
                self.slots[mesh.key] = work() if first_time else self._timed_mode("clusters", slot.triangle_count,
                                                                                  work)
                stats.clustered.append(mesh.key)
                repack = True
            else:
                slot.frames_since_full += 1
                stats.refit.append(mesh.key)
            slot.bvh.bounds, slot.frame_boxes, slot.exploded = None, None, None  # (this frame's, done with)
        if repack:
            self.order = keys
            with self._stage("pack"):
                self._pack()
        if not self.order or len(scene.instance_mesh) == 0:
            # Nothing to intersect: the tracer is skipped and every pixel sees the world.
            self._instances, self._tlas, self.geometry = {}, None, None
            self._shading.clear()
        else:
            with self._stage("shading upload"):
                meshes = {m.key: m for m in scene.meshes}
                self._shading.update([meshes[k] for k in self.order], repack)
            with self._stage("instances and top level"):
                self._update_instances(scene, repack)
        wp.synchronize_device(self.device)
        stats.bvh_seconds = time.perf_counter() - start
        stats.triangles = scene.triangle_count
        stats.instances = len(scene.instance_mesh)
        return stats

    def _instances_moved(self, scene: SceneArrays) -> set[str]:
        """Keys of the meshes whose instance transforms differ from last frame's: one comparison of the
        instance arrays, per-mesh work only for the instances that changed."""
        keys = [m.key for m in scene.meshes]
        mesh_of = np.asarray(scene.instance_mesh)
        transforms = np.asarray(scene.instance_to_world, np.float32)
        last, self._instance_signature = self._instance_signature, (keys, mesh_of.copy(), transforms.copy())
        if last is None:
            return set()
        last_keys, last_mesh_of, last_transforms = last
        if last_keys != keys or not np.array_equal(last_mesh_of, mesh_of):
            return set(keys) & set(last_keys)  # instances added, removed or re-pointed: all of them moved
        changed = np.flatnonzero((last_transforms != transforms).reshape(len(transforms), -1).any(axis=1))
        return {keys[int(i)] for i in np.unique(mesh_of[changed])}

    def _pack(self) -> None:
        """Concatenate every mesh's buffers into pool arrays and point the slots at views of them."""
        slots = [self.slots[k] for k in self.order]
        if not slots:
            self._pool, self._offsets = {}, {}
            return
        parts = {
            "positions": [s.positions for s in slots], "triangles": [s.triangles for s in slots],
            "wide_nodes": [s.wide.nodes for s in slots],
            "prim_order": [s.bvh.prim_order for s in slots],
            "leaf_vertices": [s.leaf_vertices for s in slots],
        }
        pool: dict[str, wp.array] = {}
        offsets: dict[str, list[int]] = {}
        for name, arrays in parts.items():
            sizes = [int(a.shape[0]) for a in arrays]
            offsets[name] = [int(x) for x in np.concatenate([[0], np.cumsum(sizes)[:-1]])]
            pool[name] = wp.empty(max(sum(sizes), 1), dtype=arrays[0].dtype, device=self.device)
            for a, off, size in zip(arrays, offsets[name], sizes):
                wp.copy(pool[name], a, dest_offset=off, count=size)
        def view(name: str, i: int, own: wp.array) -> wp.array:
            """Slot i's part of pool array ``name`` (an empty array stays its own: a paged mesh's trees)."""
            first, size = offsets[name][i], int(own.shape[0])
            return pool[name][first:first + size] if size else own

        for i, s in enumerate(slots):
            s.positions = view("positions", i, s.positions)
            s.triangles = view("triangles", i, s.triangles)
            s.wide.nodes = view("wide_nodes", i, s.wide.nodes)
            s.bvh.prim_order = view("prim_order", i, s.bvh.prim_order)
            s.leaf_vertices = view("leaf_vertices", i, s.leaf_vertices)
        # Each mesh's root box lives in one pool array too (two vec3 a mesh, in order): refits write it in
        # place, and the top level reads every mesh's box from there, with no read-back per mesh per frame.
        root_boxes = wp.empty(2 * len(slots), dtype=wp.vec3, device=self.device)
        for i, s in enumerate(slots):
            wp.copy(root_boxes, s.bvh.root_box, dest_offset=2 * i, count=2)
            s.bvh.root_box = root_boxes[2 * i:2 * i + 2]
        pool["root_boxes"] = root_boxes
        self._pool = pool
        self._offsets = {
            "node": wp.array(np.array([o // self.node_rows for o in offsets["wide_nodes"]], np.int32), dtype=int,
                             device=self.device),
            "prim": wp.array(np.array(offsets["prim_order"], np.int32), dtype=int, device=self.device),
            "triangle": wp.array(np.array(offsets["triangles"], np.int32), dtype=int, device=self.device),
            "vertex": wp.array(np.array(offsets["positions"], np.int32), dtype=int, device=self.device),
        }

    def _update_instances(self, scene: SceneArrays, repacked: bool) -> None:
        """The instance arrays and the top level over them. A frame whose instances are the last frame's (same
        meshes in the same packed order, same transforms) only refits the top level to its meshes' new root
        boxes: no uploads, no build, no depth read-back (on the H100 this stage was 1.59 ms of a one-instance
        refit frame of the dragon, session 8)."""
        same = (not repacked and self.geometry is not None and self._instance_key is not None
                and self._instance_key[0] == tuple(self.order)
                and np.array_equal(self._instance_key[1], scene.instance_mesh)
                and np.array_equal(self._instance_key[2], scene.instance_to_world)
                and self._instance_key[3] == frozenset(self.paged_keys))
        if same:
            lo, hi = self._instance_boxes
            wp.launch(compute_instance_bounds, dim=len(scene.instance_mesh), device=self.device,
                      inputs=[self._pool["root_boxes"].reshape((len(self.order), 2)), self._instances["mesh"],
                              self._instances["to_world"], lo, hi])
            if self._tlas.node_count > 0 and self._resident_instances:
                refit_bottom_up(self._tlas, lo, hi)
            return
        self._instance_key = (tuple(self.order), np.array(scene.instance_mesh, copy=True),
                              np.array(scene.instance_to_world, copy=True), frozenset(self.paged_keys))
        n = len(scene.instance_mesh)
        index = {k: i for i, k in enumerate(self.order)}
        remap = np.array([index[m.key] for m in scene.meshes], np.int32)
        to_world = np.zeros((n, 4, 4), np.float32)
        to_world[:, 3, 3] = 1.0
        to_world[:, :3, :] = scene.instance_to_world
        world_to_object = affine_inverse(to_world)
        d = self.device
        self._instances = {
            "mesh": wp.array(remap[scene.instance_mesh], dtype=int, device=d),
            "to_world": wp.array(to_world, dtype=wp.mat44, device=d),
            "world_to_object": wp.array(world_to_object, dtype=wp.mat44, device=d),
        }
        lo = wp.empty(n, dtype=wp.vec3, device=d)
        hi = wp.empty(n, dtype=wp.vec3, device=d)
        wp.launch(compute_instance_bounds, dim=n, device=d,
                  inputs=[self._pool["root_boxes"].reshape((len(self.order), 2)), self._instances["mesh"],
                          self._instances["to_world"], lo, hi])
        self._instance_boxes = (lo, hi)
        self._tlas = self._top_level(scene, lo, hi)
        self._check_stack_depth()
        g = SceneGeometry()
        g.blas_nodes = self._pool["wide_nodes"]
        g.blas_prim_order = self._pool["prim_order"]
        g.leaf_vertices = self._pool["leaf_vertices"]
        g.positions = self._pool["positions"]
        g.triangles = self._pool["triangles"]
        g.mesh_node_base = self._offsets["node"]
        g.mesh_prim_base = self._offsets["prim"]
        g.mesh_triangle_base = self._offsets["triangle"]
        g.mesh_vertex_base = self._offsets["vertex"]
        g.tlas_bounds = self._tlas.bounds.view(wp.vec4)
        g.tlas_children = self._tlas.children.view(wp.vec2i)
        g.tlas_prim_order = self._tlas.prim_order
        g.instance_mesh = self._instances["mesh"]
        g.world_to_object = self._instances["world_to_object"]
        g.mesh_spawn_offset = self._spawn_offset_array()
        self.geometry = g

    def _top_level(self, scene: SceneArrays, lo: wp.array, hi: wp.array) -> Bvh2:
        """The top level over the instances of resident meshes (traversal enters one instance a leaf); its
        leaves name instances by their index in the scene, so its refits read the full instance boxes. With
        every instance paged, one leaf far beyond any ray's reach stands in."""
        paged_mesh = np.array([m.key in self.paged_keys for m in scene.meshes], bool)
        resident = np.flatnonzero(~paged_mesh[np.asarray(scene.instance_mesh)]).astype(np.int32)
        self._resident_instances = len(resident)
        if len(resident) == len(scene.instance_mesh):
            return build_bvh(lo, hi, "lbvh")
        if len(resident) == 0:
            far = wp.array(np.full((1, 3), 3.0e37, np.float32), dtype=wp.vec3, device=self.device)
            tree = build_bvh(far, far, "lbvh")
            tree.prim_order.assign(np.zeros(1, np.int32))
            return tree
        tree = build_bvh(wp.array(lo.numpy()[resident], dtype=wp.vec3, device=self.device),
                         wp.array(hi.numpy()[resident], dtype=wp.vec3, device=self.device), "lbvh")
        tree.prim_order.assign(resident[tree.prim_order.numpy()])
        return tree

    def _check_stack_depth(self) -> None:
        """Both levels share one traversal stack of STACK_SIZE entries: refuse a scene that could overflow it
        (traversal would silently skip nodes) instead of rendering it wrong."""
        deepest = max(self.slots[k].depth for k in self.order)
        depth = tree_depth(self._tlas) + deepest
        if depth >= STACK_SIZE:
            key = max(self.order, key=lambda k: self.slots[k].depth)
            raise SceneError("scene", f"BVH stack need {depth} (mesh '{key}': {deepest}) exceeds the traversal stack "
                                      f"of {STACK_SIZE}; try another BVH builder such as grid_sah")

    @property
    def node_rows(self) -> int:
        """vec4 rows of one of the tracer's mesh-tree nodes."""
        return wide.NODE_ROWS

    @property
    def instance_to_world(self) -> wp.array:
        return self._instances["to_world"]

    @property
    def nbytes(self) -> int:
        arrays = [*self._pool.values(), *self._offsets.values(), *self._instances.values(), *self.shading.values()]
        trees = sum(s.bvh.children.capacity + s.bvh.node_parent.capacity + s.wide.sources.capacity
                    + (s.bvh.split_references.nbytes if s.bvh.split_references is not None else 0)
                    for s in self.slots.values())  # (root boxes: in the pool arrays)
        captured = sum(s.captured.held_bytes for s in self.slots.values() if s.captured is not None)
        return (sum(a.capacity for a in arrays) + trees + (self._tlas.nbytes if self._tlas else 0) + captured
                + scratch_bytes(self.device))  # (and the builders' kept temporaries: bvh/scratch.py)

    @property
    def shading(self) -> dict[str, wp.array]:
        """The shading arrays by name (``ShadingUpload``): per-triangle materials, corner attributes, their bases."""
        return self._shading.arrays

    def set_spawn_offsets(self, offsets: dict[str, float]) -> None:
        """Per mesh key, how far rays leaving it start off its surface beyond the float offset (paged meshes on
        quantized pages: ``PagedLayer.spawn_offset``); every other mesh 0."""
        if offsets == self.spawn_offsets or self.geometry is None:
            self.spawn_offsets = dict(offsets)
            return
        self.spawn_offsets = dict(offsets)
        self.geometry.mesh_spawn_offset = self._spawn_offset_array()

    def _spawn_offset_array(self) -> wp.array:
        return wp.array(np.array([self.spawn_offsets.get(k, 0.0) for k in self.order], np.float32), dtype=float,
                        device=self.device)

    def release(self) -> None:
        """Drop every device buffer this pool owns."""
        for slot in self.slots.values():
            if slot.captured is not None:
                slot.captured.release()
        self.slots.clear()
        self.order = []
        self._pool, self._offsets, self._instances = {}, {}, {}
        self._shading.clear()
        self._tlas = None
        self._instance_boxes = self._instance_key = None
        self.geometry = None
        release_scratch(self.device)  # the builders' kept temporaries (bvh/scratch.py)


def _gather_leaf_vertices(slot: MeshSlot) -> None:
    """Copy each leaf slot's triangle corners into leaf order, so traversal reads them with three aligned
    16-byte loads and no index indirection (Aila and Laine 2009 keep triangles in leaf order too)."""
    wp.launch(gather_leaf_vertices, dim=int(slot.bvh.prim_order.shape[0]), device=slot.positions.device,
              inputs=[slot.bvh.prim_order, slot.triangles, slot.positions, slot.leaf_vertices])
