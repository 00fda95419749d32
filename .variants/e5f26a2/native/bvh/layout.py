"""The flat binary BVH every builder emits and every traversal reads.

Node layout (after Aila & Laine 2009, "Understanding the Efficiency of Ray Traversal on GPUs"): an
internal node stores its two children's boxes, so one 48-byte fetch tests both children.
``bounds`` is float32 [3*I, 4], per internal node i:

    bounds[3i+0] = (L.lo.x, L.hi.x, L.lo.y, L.hi.y)
    bounds[3i+1] = (R.lo.x, R.hi.x, R.lo.y, R.hi.y)
    bounds[3i+2] = (L.lo.z, L.hi.z, R.lo.z, R.hi.z)

``children`` int32 [I, 2]: a child c >= 0 is internal node c; c < 0 is a leaf whose ``~c`` packs
``first << LEAF_COUNT_BITS | (count - 1)``, a range of ``prim_order`` (leaf slot → primitive id).
Node 0 is the root; a one-primitive tree's root holds that primitive's leaf in both slots. Indices are local to the tree, so trees concatenate by memcpy.

For updates every tree keeps ``node_parent`` [I], each ``parent*2 + side`` (-1 at the root and at nodes no
ray reaches), which with the child slots is all the bottom-up refit needs: it starts from the slots that hold
leaves, so no per-leaf parent links are stored. Builders emit one primitive per leaf (the tracer's wide collapse
merges them where the SAH says so, ``wide_sah``); a builder may leave unreachable nodes in the arrays, and
metrics walk from the root.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

LEAF_COUNT_BITS = 4
MAX_LEAF_PRIMS = 1 << LEAF_COUNT_BITS
LEAF_COUNT_MASK = MAX_LEAF_PRIMS - 1
NO_PARENT = -1

# SAH constants used by every quality figure (tinybvh's convention): cost of one node visit and of one
# primitive test, relative to each other.
SAH_TRAVERSAL_COST = 1.0
SAH_INTERSECTION_COST = 1.0


def check_build_inputs(builder: str, prim_count: int) -> None:
    """Every builder's entry check, naming the builder and the bad value."""
    if prim_count < 1:
        raise ValueError(f"{builder} needs at least one primitive")


def struct_arrays(struct, exclude=()) -> list:
    """The array fields of a Warp struct instance, in declaration order."""
    return [getattr(struct, name) for name in struct.cls.__annotations__ if name not in exclude]


def buffer_bytes(*items) -> int:
    """Bytes of arrays and of the array fields of Warp structs (the builders' memory reports)."""
    return sum(buffer_bytes(*struct_arrays(a)) if hasattr(a, "cls") else a.capacity for a in items)


@wp.func
def half_area(lo: wp.vec3, hi: wp.vec3) -> float:
    """Half the surface area of a box (the SAH's measure; an inverted box counts as empty)."""
    d = wp.max(hi - lo, wp.vec3(0.0))
    return d[0] * d[1] + d[1] * d[2] + d[2] * d[0]


@wp.func
def encode_leaf(first: int, count: int) -> int:
    return ~((first << LEAF_COUNT_BITS) | (count - 1))


@wp.func
def leaf_first(child: int) -> int:
    return (~child) >> LEAF_COUNT_BITS


@wp.func
def leaf_count(child: int) -> int:
    return ((~child) & LEAF_COUNT_MASK) + 1


@dataclass
class Bvh2:
    """One BVH on one device. Owns its arrays; ``release`` frees them."""

    bounds: wp.array | None  # float32 [3*I, 4]; None where an owner keeps the boxes elsewhere between refits
    children: wp.array  # int32 [I, 2]
    prim_order: wp.array  # int32 [P]
    node_parent: wp.array  # int32 [I]
    root_box: wp.array  # float32 [2, 3]: lo, hi of the whole tree
    builder: str
    prim_count: int
    # Trees over split triangles (``triangle_split.SplitReferences``): how to cut the triangles again at a
    # refit, so refit leaves keep their pieces' boxes. None for trees over whole primitives.
    split_references: object | None = None

    @property
    def node_count(self) -> int:
        return int(self.children.shape[0])

    @property
    def nbytes(self) -> int:
        held = sum(a.capacity for a in (self.bounds, self.children, self.prim_order, self.node_parent,
                                         self.root_box) if a is not None)
        return held + (self.split_references.nbytes if self.split_references is not None else 0)

    def release(self) -> None:
        for name in ("bounds", "children", "prim_order", "node_parent", "root_box"):
            setattr(self, name, None)

    def to_host(self) -> "HostBvh2":
        return HostBvh2(self.bounds.numpy().reshape(-1, 3, 4), self.children.numpy(), self.prim_order.numpy(),
                        self.root_box.numpy())


@dataclass
class HostBvh2:
    """A BVH copied to numpy, for tests and quality metrics in float64."""

    bounds: np.ndarray  # [I, 3, 4]
    children: np.ndarray  # [I, 2]
    prim_order: np.ndarray
    root_box: np.ndarray

    def child_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """lo, hi float64 [I, 2, 3] of each node's two children (garbage for unreachable nodes)."""
        with np.errstate(invalid="ignore"):
            b = self.bounds.astype(np.float64)
        lo = np.stack([np.stack([b[:, 0, 0], b[:, 0, 2], b[:, 2, 0]], -1),
                       np.stack([b[:, 1, 0], b[:, 1, 2], b[:, 2, 2]], -1)], 1)
        hi = np.stack([np.stack([b[:, 0, 1], b[:, 0, 3], b[:, 2, 1]], -1),
                       np.stack([b[:, 1, 1], b[:, 1, 3], b[:, 2, 3]], -1)], 1)
        return lo, hi

    def leaves(self) -> list[tuple[int, int, int, int]]:
        """(parent, side, first, count) of every reachable leaf slot, in node order."""
        out = []
        for node in sorted(reachable_nodes(self)):
            for side, c in enumerate(self.children[node]):
                if c < 0:
                    code = ~int(c)
                    out.append((node, side, code >> LEAF_COUNT_BITS, (code & LEAF_COUNT_MASK) + 1))
        return out


def surface_area(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    d = np.maximum(hi - lo, 0.0)
    return 2.0 * (d[..., 0] * d[..., 1] + d[..., 1] * d[..., 2] + d[..., 2] * d[..., 0])


def reachable_nodes(tree: HostBvh2) -> np.ndarray:
    """Indices of the internal nodes reachable from the root, level by level."""
    found, frontier = [], np.array([0])
    while len(frontier):
        found.append(frontier)
        kids = tree.children[frontier].reshape(-1)
        frontier = np.unique(kids[kids >= 0])
    return np.concatenate(found)


def sah_cost(tree: HostBvh2) -> float:
    """SAH cost in float64 with SAH_TRAVERSAL_COST and SAH_INTERSECTION_COST, relative to the root's area."""
    nodes = reachable_nodes(tree)
    lo, hi = tree.child_boxes()
    lo, hi = lo[nodes], hi[nodes]
    area = surface_area(lo, hi)
    children = tree.children[nodes]
    internal = children >= 0
    code = ~np.where(internal, 0, children)
    counts = (code & LEAF_COUNT_MASK) + 1
    weights = np.where(internal, SAH_TRAVERSAL_COST, SAH_INTERSECTION_COST * counts)
    root_area = surface_area(tree.root_box[0].astype(np.float64), tree.root_box[1].astype(np.float64))
    if root_area <= 0.0:
        return float(SAH_TRAVERSAL_COST + SAH_INTERSECTION_COST * len(tree.prim_order))
    return float(SAH_TRAVERSAL_COST + (area * weights).sum() / root_area)
