"""What the geometry pool keeps per mesh between frames (``MeshSlot``: its buffers, trees, and the update
policy's state) and what one update did (``FrameStats``: the per-frame line's and render stats' counts)."""

from __future__ import annotations

from dataclasses import dataclass, field

import warp as wp

from ..bvh import Bvh2
from ..bvh.captured import CapturedTriangleBuild
from ..bvh.clusters import DeviceClusters
from ..bvh.local_rebuild import ExplodedSubtrees
from ..bvh.wide import WideBvh4
from .update_policy import CLUSTER_SAH_RATIO, PROBE_FRAMES, ROTATION_GAIN, MeshDecision


@dataclass
class MeshSlot:
    key: str
    vertex_count: int
    triangle_count: int
    bvh: Bvh2
    wide: WideBvh4  # what the tracer walks; collapsed from bvh, boxes refreshed after each refit
    positions: wp.array  # vec3 [V], view into the pool once packed
    triangles: wp.array  # vec3i [T]
    leaf_vertices: wp.array  # vec4 [3 * leaf slots]: each slot's triangle corners, in leaf order
    sah_after_build: float  # SAH of the tree the slot holds, when it was built
    has_normals: bool
    depth: int = 0
    rebuilds: int = 0  # rebuilt for a degraded refit, same counts, since the mesh's last topology change
    captured: CapturedTriangleBuild | None = None  # its replayed build (CAPTURE_REBUILDS), from the second on
    sah_full: float = 0.0  # SAH right after the mesh's last full build: the policy's forecast for another
    clusters: DeviceClusters | None = None  # the topology's triangle clusters, once the mesh first deformed
    cluster_ratio: float = CLUSTER_SAH_RATIO  # its last cluster tree's SAH over sah_full
    share: float = 1.0  # part of the scene's rays expected to enter the mesh (update_policy), last estimate
    sah_now: float = 0.0  # SAH of its tree as of this frame (refit trees move)
    frames_since_full: int = 0  # deformed frames since its last full build (update_policy's probes)
    probe_interval: int = PROBE_FRAMES
    probed_refit_sah: float | None = None  # the refit SAH a probe rebuild is measured against
    # Each node's subtree cost and leaf surface when its subtree was last built (bvh/local_rebuild.py): what a
    # local rebuild's forecast measures the refit tree against.
    reference: wp.array | None = None
    root_reference: tuple[float, float] = (0.0, 0.0)  # the root's pair of it, on the host
    rotation_gain: float = ROTATION_GAIN  # fraction of SAH its rotation sweeps removed (update_policy)
    # Within one update, between the refit and the mode it leads to: this frame's primitive boxes and the
    # subtrees a local rebuild would take (the binary boxes are kept meanwhile too).
    frame_boxes: tuple | None = None
    exploded: ExplodedSubtrees | None = None
    root_excess: float = 0.0  # the refit tree's excess at its root (bvh/local_rebuild.py), this frame
    paged: bool = False  # its tree lives in the paged layer (render/paged_layer.py): ``bvh`` and ``wide`` are NoTree


class NoTree:
    """A paged mesh's trees in the pool: empty, so packing, memory counts and the stack check pass over them;
    the top level leaves the mesh's instances out (its tree is the paged layer's)."""

    def __init__(self, device):
        empty = lambda dtype: wp.zeros(0, dtype=dtype, device=device)
        self.prim_order, self.children, self.node_parent, self.sources = (empty(int), empty(wp.vec2i), empty(int),
                                                                          empty(int))
        self.nodes = empty(wp.vec4)
        self.root_box = wp.zeros(2, dtype=wp.vec3, device=device)
        self.split_references = self.bounds = None
        self.depth = 0


@dataclass
class FrameStats:
    """What one update did, for the per-frame log line and tests."""

    built: list[str] = field(default_factory=list)
    refit: list[str] = field(default_factory=list)
    clustered: list[str] = field(default_factory=list)  # rebuilt over their triangle clusters
    restructured: list[str] = field(default_factory=list)  # refit, then rotated
    local: list[str] = field(default_factory=list)  # refit, then their exploded subtrees rebuilt
    rigid: list[str] = field(default_factory=list)  # unchanged meshes whose instances moved (top level only)
    unchanged: list[str] = field(default_factory=list)
    paged: list[str] = field(default_factory=list)  # static meshes traced through the GPU cache
    decisions: list[MeshDecision] = field(default_factory=list)  # the policy's choice for each deformed mesh

    def modes(self) -> str:
        """How many meshes each update mode served, for the per-frame line and render stats."""
        counts = [(len(self.built), "built"), (len(self.clustered), "clustered"), (len(self.local), "local"),
                  (len(self.restructured), "restructured"), (len(self.refit), "refit"), (len(self.rigid), "rigid"),
                  (len(self.unchanged), "unchanged"), (len(self.paged), "paged")]
        return " / ".join(f"{n} {name}" for n, name in counts)
    removed: list[str] = field(default_factory=list)
    bvh_seconds: float = 0.0
    triangles: int = 0
    instances: int = 0


def root_excess(root_reference: tuple[float, float], cost: float, leaf_surface: float) -> float:
    """``local_rebuild``'s excess of a whole tree from its refit sums (0 without a reference)."""
    k_ref, leaves_ref = root_reference
    return cost - k_ref * leaf_surface / leaves_ref if k_ref > 0 and leaves_ref > 0 else 0.0
