"""Lantern's settings, like Cycles' ``scene.cycles``: a property group at ``scene.lantern``."""

import bpy


class LanternSceneSettings(bpy.types.PropertyGroup):
    samples: bpy.props.IntProperty(name="Samples", description="Samples per pixel for final renders",
                                   default=64, min=1, max=1 << 20)
    preview_samples: bpy.props.IntProperty(name="Viewport Samples",
                                           description="Samples per pixel in the rendered viewport (0: unlimited)",
                                           default=256, min=0, max=1 << 20)
    max_bounces: bpy.props.IntProperty(name="Max Bounces", description="Bounces of a path; 0 is direct light only",
                                       default=8, min=0, max=1024)
    device: bpy.props.EnumProperty(name="Device", description="Where Lantern renders",
                                   items=[("AUTO", "Automatic", "The GPU when Warp sees one, else the CPU"),
                                          ("GPU", "GPU", "CUDA through Warp"),
                                          ("CPU", "CPU", "Warp's CPU backend")], default="AUTO")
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
