"""Scene model: the arrays the core renders, their invariants, save/load and camera math."""

from .arrays import (TEXTURABLE_INPUTS, AreaShape, Camera, CameraType, ChangeKind, Closure, ClosureKind, Light,
                     LightType, Material, MeshArrays, RenderSettings, SceneArrays, SensorFit, Texture, TextureInput,
                     WorldMap, mesh_problem)
from .camera import ScreenWindow, screen_window
from .io import load_scene, save_scene

__all__ = ["TEXTURABLE_INPUTS", "AreaShape", "Camera", "CameraType", "ChangeKind", "Closure", "ClosureKind", "Light",
           "LightType", "Material", "MeshArrays", "RenderSettings", "SceneArrays", "SensorFit", "Texture",
           "TextureInput", "WorldMap", "mesh_problem", "ScreenWindow", "screen_window", "load_scene", "save_scene"]
