"""The GPU cache budget split between the meshes' trees and the texture tiles.

Everything resident when both fit, and the textures whenever they take little of the budget (a sixteenth). Else the trees stay resident when they fit beside a texture cache of its
minimum size, and the textures stream in what the trees leave: a tree that does not fit is paged, which costs
every ray, where an absent tile costs only the shading points that read it. When neither fits, each gets the
budget's share its size asks (the same fraction of each resident), the texture cache at least its minimum.
"""

from __future__ import annotations

from ..errors import BudgetError
from ..ooc.texture_cache import MIN_TEXTURE_SLOTS
from ..scene import SceneArrays
from .paged_layer import tree_bytes

SMALL_TEXTURE_SHARE = 16  # textures within this part of the budget stay resident whatever the trees need


def scene_tree_bytes(scene: SceneArrays) -> int:
    """What the trees of the meshes the scene's instances use take resident (``paged_layer.tree_bytes``)."""
    used = set(int(i) for i in scene.instance_mesh)
    return sum(tree_bytes(m.triangle_count) for i, m in enumerate(scene.meshes) if i in used)


def split_budget(budget: int | None, trees: int, textures: int, tile_bytes: int) -> tuple[int | None, int | None]:
    """(the trees' budget, the texture cache's) out of ``budget`` (None: no budget, nothing streams), for
    ``textures`` bytes of tiles of ``tile_bytes``."""
    if budget is None:
        return None, None
    if trees + textures <= budget or textures <= budget // SMALL_TEXTURE_SHARE:
        return budget - textures, textures
    least = min(MIN_TEXTURE_SLOTS * tile_bytes, textures)
    if least > budget:
        raise BudgetError(f"the GPU cache budget of {budget / 2**20:.1f} MiB cannot hold a texture cache of "
                          f"{MIN_TEXTURE_SLOTS} tiles of {tile_bytes // 1024} KiB: raise it to at least "
                          f"{least / 2**20:.1f} MiB")
    if trees + least <= budget:
        return trees, budget - trees
    share = max(least, int(budget * textures / (textures + trees)))
    return budget - share, share
