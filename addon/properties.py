"""Lantern's settings, like Cycles' ``scene.cycles``: a property group at ``scene.lantern``."""

import bpy


# The core's mesh builders by name (native/bvh/builders.py), fastest build first.
BVH_BUILDER_ITEMS = [
    ("HLBVH2", "Fast Build", "HLBVH2: SAH over Morton clusters, radix trees below them (dragon, 871K triangles: "
                             "a few ms on a GPU)"),
    # The final renders' default: on meshes of small well-shaped triangles it builds grid SAH's own tree, and
    # on rotated archviz-like rooms its trees take 15-22% fewer steps per ray (BENCHMARKS.md).
    ("GRID_SAH", "Best Rays",
     "Grid-binned SAH with big slanted triangles split into tighter pieces (at most 1.3 references a "
     "triangle on average; well-shaped small triangles stay whole)"),
]
BVH_BUILDER_NAMES = {"HLBVH2": "hlbvh2", "GRID_SAH": "grid_sah"}


class LanternSceneSettings(bpy.types.PropertyGroup):
    samples: bpy.props.IntProperty(name="Samples", description="Samples per pixel for final renders",
                                   default=64, min=1, max=1 << 20)
    preview_samples: bpy.props.IntProperty(name="Viewport Samples",
                                           description="Samples per pixel in the rendered viewport (0: unlimited)",
                                           default=256, min=0, max=1 << 20)
    max_bounces: bpy.props.IntProperty(name="Max Bounces", description="Bounces of a path; 0 is direct light only",
                                       default=8, min=0, max=1024)
    # Per-kind limits and clamps with Cycles' meanings and defaults (Light Paths panel).
    diffuse_bounces: bpy.props.IntProperty(name="Diffuse", description="Diffuse reflections a path may make",
                                           default=4, min=0, max=1024)
    glossy_bounces: bpy.props.IntProperty(name="Glossy", description="Glossy reflections a path may make",
                                          default=4, min=0, max=1024)
    transmission_bounces: bpy.props.IntProperty(name="Transmission", description="Refractions a path may make",
                                                default=12, min=0, max=1024)
    transparent_bounces: bpy.props.IntProperty(name="Transparent",
                                               description="Transparent surfaces a path (or shadow ray) passes",
                                               default=8, min=0, max=1024)
    clamp_direct: bpy.props.FloatProperty(name="Clamp Direct",
                                          description="Largest channel of a sample's direct light (0: off)",
                                          default=0.0, min=0.0)
    clamp_indirect: bpy.props.FloatProperty(name="Clamp Indirect",
                                            description="Largest channel of a sample's indirect light (0: off)",
                                            default=10.0, min=0.0)
    device: bpy.props.EnumProperty(name="Device", description="Where Lantern renders",
                                   items=[("AUTO", "Automatic", "The GPU when Warp sees one, else the CPU"),
                                          ("GPU", "GPU", "CUDA through Warp"),
                                          ("CPU", "CPU", "Warp's CPU backend")], default="AUTO")
    bvh_builder: bpy.props.EnumProperty(
        name="BVH", description="How final renders build a mesh's BVH when it cannot be refit in place",
        items=BVH_BUILDER_ITEMS, default="GRID_SAH")
    viewport_bvh_builder: bpy.props.EnumProperty(
        name="Viewport BVH", description="How the rendered viewport builds a mesh's BVH when it cannot be refit "
                                         "in place (while scrubbing an animation, every such frame)",
        items=BVH_BUILDER_ITEMS, default="HLBVH2")
    bvh_update: bpy.props.EnumProperty(
        name="BVH Update", description="How a deforming mesh's BVH follows it from frame to frame",
        items=[("AUTO", "Automatic", "Per mesh and frame, the cheapest of keeping, rotating, locally or fully "
                                     "rebuilding its tree, update plus expected render time (the policy's numbers "
                                     "are printed per frame)"),
               ("REFIT", "Refit", "Keep every tree and move its boxes: the fastest update, slower rays as the "
                                  "mesh leaves its first pose"),
               ("REBUILD", "Rebuild", "Rebuild every deformed mesh's tree every frame, as Cycles does")],
        default="AUTO")
    gpu_cache_budget: bpy.props.FloatProperty(
        name="GPU Cache Budget", description="Device memory for the meshes' BVHs and the textures, in MB (0: the GPU's "
                                             "free memory). Textures and static meshes' BVHs that do not fit are "
                                             "paged through caches of what is left, so a scene larger than the GPU "
                                             "still renders",
        default=0.0, min=0.0, soft_max=1 << 17, unit="NONE")
    seed: bpy.props.IntProperty(name="Seed", description="Seed of the random numbers", default=0)
    filter_width: bpy.props.FloatProperty(name="Filter Width", description="Blackman-Harris pixel filter width",
                                          default=1.5, min=0.01, max=10.0, subtype="PIXEL")

    @classmethod
    def register(cls):
        bpy.types.Scene.lantern = bpy.props.PointerProperty(type=cls)

    @classmethod
    def unregister(cls):
        del bpy.types.Scene.lantern


DEVICE_NAMES = {"AUTO": "auto", "GPU": "cuda", "CPU": "cpu"}
BVH_UPDATE_MODES = {"AUTO": None, "REFIT": "refit", "REBUILD": "rebuild"}  # GeometryPool.forced_mode
