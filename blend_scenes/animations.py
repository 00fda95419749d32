"""The generated test animations of ``native/scene/animations.py`` as .blend scenes, reproducibly: each
mesh is made at its frame-0 pose and driven by a Mesh Cache modifier reading a PC2 point cache written
beside the .blend (Blender's own format for baked vertex animation), so Blender evaluates the same vertex
positions as the generator, with constant connectivity.

    .venv/bin/python blend_scenes/animations.py [--out out/blend_scenes] [--names explosion,arm_sweep]
"""

from __future__ import annotations

import argparse
import struct
import sys
from pathlib import Path

import bpy
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from blend_scenes.materials import aimed_camera, constant_world  # noqa: E402
from native.scene.animations import GENERATED, MeshAnimation  # noqa: E402


def write_pc2(path: Path, animation: MeshAnimation) -> None:
    """PC2: "POINTCACHE2\\0", version 1, point count, start frame, sample rate, sample count, then float32
    xyz per point per sample."""
    first = animation.positions(0)
    with open(path, "wb") as f:
        f.write(b"POINTCACHE2\0" + struct.pack("<iiffi", 1, len(first), 1.0, 1.0, animation.frames))
        for frame in range(animation.frames):
            f.write(np.ascontiguousarray(animation.positions(frame), dtype="<f4").tobytes())


def baked_object(animation: MeshAnimation, folder: Path, scene):
    """The mesh at its frame-0 pose in ``scene``, moved by a Mesh Cache modifier reading its PC2 cache, written
    into ``folder`` (frames 1..N = generator frames 0..N-1)."""
    rest = animation.positions(0)
    mesh = bpy.data.meshes.new(animation.name)
    mesh.from_pydata(rest.tolist(), [], animation.triangles.tolist())
    obj = bpy.data.objects.new(animation.name, mesh)
    scene.collection.objects.link(obj)
    folder.mkdir(parents=True, exist_ok=True)
    cache = folder / f"{animation.name}.pc2"
    write_pc2(cache, animation)
    modifier = obj.modifiers.new("baked motion", "MESH_CACHE")
    modifier.cache_format, modifier.filepath = "PC2", str(cache)
    modifier.frame_start, modifier.forward_axis, modifier.up_axis = 1.0, "POS_Y", "POS_Z"
    return obj


def build(animation: MeshAnimation, folder: Path):
    """An empty file holding the animated mesh (frames 1..N = generator frames 0..N-1), a camera and a sun."""
    from mathutils import Vector

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    baked_object(animation, folder, scene)
    every = np.concatenate([animation.positions(f) for f in range(0, animation.frames, max(1, animation.frames // 8))])
    lo, hi = every.min(axis=0), every.max(axis=0)
    centre, size = Vector(((lo + hi) / 2).tolist()), float(np.linalg.norm(hi - lo))
    aimed_camera(scene, centre + Vector((0.3 * size, -1.1 * size, 0.5 * size)), centre)
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.rotation_euler = (0.6, 0.2, 0.8)
    scene.collection.objects.link(sun)
    constant_world(scene, (0.3, 0.3, 0.35))
    scene.frame_start, scene.frame_end = 1, animation.frames
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 320, 240, 100
    return scene


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "blend_scenes")
    parser.add_argument("--names", default=",".join(GENERATED))
    parser.add_argument("--frames", type=int, default=100)
    args = parser.parse_args(argv)
    for name in args.names.split(","):
        build(GENERATED[name](args.frames), args.out)
        path = args.out / f"{name}.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(path))
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:] if "--" not in sys.argv else sys.argv[sys.argv.index("--") + 1:]))
