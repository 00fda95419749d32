"""The generated animations as .blend scenes (blend_scenes/animations.py): Blender evaluates the generator's
positions through the Mesh Cache modifier, and Lantern's F12 frames go through the update policy (a decision
with its numbers each deformed frame, the mode in the per-frame line)."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from blend_scenes.animations import build  # noqa: E402
from native.scene.animations import explosion  # noqa: E402

from .conftest import final_session, use_lantern  # noqa: E402


def evaluated_positions(obj) -> np.ndarray:
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mesh = obj.evaluated_get(depsgraph).to_mesh()
    out = np.empty(3 * len(mesh.vertices), np.float32)
    mesh.vertices.foreach_get("co", out)
    obj.evaluated_get(depsgraph).to_mesh_clear()
    return out.reshape(-1, 3)


def test_explosion_blend_plays_the_generator_and_the_policy_decides_each_frame(lantern_addon, tmp_path, capfd):
    anim = explosion(frames=6, rings=12, segments=24, pieces=30)
    scene = build(anim, tmp_path)
    use_lantern(scene, 32, 24, 1)
    obj = bpy.data.objects[anim.name]
    modes = []
    for frame in range(1, 7):
        scene.frame_set(frame)
        assert np.allclose(evaluated_positions(obj), anim.positions(frame - 1), atol=1e-5), frame
        bpy.ops.render.render()
        stats = final_session(scene).renderer.last_stats
        if frame > 1:
            (decision,) = stats.decisions
            modes.append(decision.mode)
    out = capfd.readouterr().out
    assert out.count("Lantern BVH policy") == 5 and "refit" in out and "meshes," in out
    assert len(modes) == 5
    lantern_addon.session.release_all_sessions()
